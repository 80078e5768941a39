"""Retarget one clip with every CLIK method and plot them side by side (paper Figs 5-11).

Run: ``python examples/compare_methods.py [MOTION] --out-dir compare --duration 6``
(default motion: the embedded synthetic one; any BVH / DeepMimic / AMC file works).
"""

from __future__ import annotations

import argparse

from cclik_drake.core.methods import METHOD_NAMES
from cclik_drake.plots import write_run_plots
from cclik_drake.run_summary import summarize
from cclik_drake.runner import run_scenario
from cclik_drake.scenario import Scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("motion", nargs="?", default="default",
                        help="motion file or 'default' (embedded synthetic motion)")
    parser.add_argument("--tasks", type=int, choices=(4, 8), default=8)
    parser.add_argument("--duration", type=float, default=-1.0,
                        help="simulate at most this long [s] (default: the whole clip)")
    parser.add_argument("--out-dir", default="compare_methods", help="folder for the plots")
    args = parser.parse_args()

    records = {}
    print(f"{'method':<20} {'RMS dev [cm]':>12} {'min dist [cm]':>13} {'penetrating':>11}")
    for method in METHOD_NAMES:
        scenario = Scenario(motion=args.motion, duration=args.duration)
        scenario.clik.method.name = method
        scenario.clik.num_tasks = args.tasks
        records[method] = record = run_scenario(scenario).record
        s = summarize(record)
        print(f"{method:<20} {100 * s.rms_deviation:>12.2f} {100 * s.min_distance:>13.2f} "
              f"{s.penetrating_percent:>10.1f}%")
    for path in write_run_plots(records, args.out_dir):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
