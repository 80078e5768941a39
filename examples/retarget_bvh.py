"""Retarget a BVH clip to the robot with the constrained CLIK and write RUN.npz.

Run: ``python examples/retarget_bvh.py [CLIP.bvh] --out run.npz --duration 3``
(default clip: the CMU 02_05 punch strike of the shared motions folder).
"""

from __future__ import annotations

import argparse
import sys

from cclik_drake.core.methods import DEFAULT_METHOD, METHOD_NAMES
from cclik_drake.paths import motions_dir
from cclik_drake.run_summary import format_summary, summarize
from cclik_drake.runner import run_scenario
from cclik_drake.scenario import Scenario


def main() -> int:
    default_clip = motions_dir() / "cmu" / "02_05_punch_strike.bvh"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bvh", nargs="?", default=str(default_clip),
                        help=f"BVH file (default {default_clip})")
    parser.add_argument("--out", default="RUN.npz", help="output RUN.npz")
    parser.add_argument("--method", choices=METHOD_NAMES, default=DEFAULT_METHOD)
    parser.add_argument("--tasks", type=int, choices=(4, 8), default=8)
    parser.add_argument("--duration", type=float, default=-1.0,
                        help="simulate at most this long [s] (default: the whole clip)")
    args = parser.parse_args()

    scenario = Scenario(motion=args.bvh, duration=args.duration)
    scenario.clik.method.name = args.method
    scenario.clik.num_tasks = args.tasks
    try:
        result = run_scenario(scenario)
    except Exception as exc:  # noqa: BLE001 - a demo script: show one line, not a traceback
        print(f"retarget_bvh: {exc}", file=sys.stderr)
        return 2
    result.record.save(args.out)
    print(format_summary(summarize(result.record)))
    print(f"wrote {args.out} ({result.wall_time_s:.1f} s wall time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
