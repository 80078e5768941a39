"""A box in front of the robot that the punching arm must avoid (environment pairs, eq 14).

The embedded default motion starts with a left jab and a right cross that reach through
the box; each obstacle adds robot-vs-world pairs to the checked collision pairs, so the
same weighting / virtual surface that prevents self-collisions stops the fists at the
box. Plain CLIK (no constraints) punches through it.

Run: ``python examples/add_obstacle.py --duration 2.5 [--meshcat]``
"""

from __future__ import annotations

import argparse

import numpy as np

from cclik_drake.model import Obstacle
from cclik_drake.runner import run_scenario
from cclik_drake.scenario import Scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.5, help="simulated time [s]")
    parser.add_argument("--meshcat", action="store_true", help="show the hybrid run")
    args = parser.parse_args()

    # A punching pad 40 cm in front of the torso at shoulder height [m].
    pad = Obstacle(name="pad", shape="box", size=[0.1, 0.3, 0.3],
                   position=[0.45, 0.05, 1.03], rpy=[0.0, 0.0, 0.0])
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        print(f"Meshcat: {meshcat.web_url()}")
    for method in ("clik", "hybrid"):
        scenario = Scenario(duration=args.duration, obstacles=[pad])
        scenario.clik.method.name = method
        scenario.visualization.meshcat = meshcat is not None and method == "hybrid"
        record = run_scenario(scenario, meshcat=meshcat, realtime_rate=1.0 if
                              scenario.visualization.meshcat else 0.0).record
        to_pad = np.array(["|world/" in name for name in record.pair_names])
        d = record.pair_distance[:, to_pad]  # (N, pairs with the pad) [m]
        frame, pair = np.unravel_index(np.argmin(d), d.shape)
        print(f"{method:>7}: closest approach to the pad {100 * d.min():6.2f} cm "
              f"({record.pair_names[to_pad][pair]} at t = {record.t[frame]:.2f} s)")


if __name__ == "__main__":
    main()
