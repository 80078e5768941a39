"""Per-robot sections of the benchmark report (issue 14, "bring your own humanoid").

``cclik-drake bench --robot NAME --out benchmarks/robots/NAME`` writes a results file per
robot; :func:`robot_sections` reads every ``<out>/robots/*/results.json`` and renders one
section per robot with its targets, each MET / NOT MET with its numbers:

1. 0 penetrating frames over the robot's checked pairs, on the commanded pose (every run
   of the default method) and on the simulated robot (its servo runs);
2. 0 frames beyond a joint limit (commanded, every run of the default method);
3. the RMS deviation next to ``drake_diffik`` on the same robot (reported, no threshold);
4. the controller step time, with the number of checked pairs (reported);

and whether every clip x task set finished. The main ``REPORT.md`` includes them, so a
re-run of the bench (or ``bench --report-only``) reproduces them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cclik_drake.core.methods.config import DEFAULT_METHOD

__all__ = ["ROBOTS_FOLDER", "robot_section", "robot_sections"]

ROBOTS_FOLDER = "robots"
"""Subfolder of the benchmark output holding one results folder per robot."""

_DIFFIK = "drake_diffik"


def _ok(runs: Sequence[Mapping[str, Any]], kind: str) -> list[Mapping[str, Any]]:
    return [r for r in runs if r.get("kind") == kind and r.get("status") == "ok"]


def _robot_name(data: Mapping[str, Any], folder: Path) -> str:
    """The ``--robot`` of a results file (its ``robot=`` setting), else the folder name."""
    settings = data.get("options", {}).get("settings", []) or []
    names = [s.split("=", 1)[1] for s in settings if s.startswith("robot=")]
    return names[-1] if names else folder.name


def _pooled_rms(runs: Sequence[Mapping[str, Any]]) -> float | None:
    """Frame-weighted RMS deviation over several runs [m]."""
    num = sum(r["metrics"]["frames"] * r["metrics"]["rms_deviation_m"] ** 2 for r in runs)
    den = sum(r["metrics"]["frames"] for r in runs)
    return math.sqrt(num / den) if den else None


def _cm(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.2f} cm"


def _ms(x: float | None) -> str:
    return "–" if x is None else f"{1e3 * x:.2f} ms"


def _verdict(met: bool) -> str:
    return "MET" if met else "NOT MET"


def _worst(runs: Sequence[Mapping[str, Any]], measured: bool) -> str:
    """Smallest clearance over runs, with its clip, task set and pair."""
    best: tuple[float, Mapping[str, Any], str] | None = None
    for r in runs:
        m = r["metrics"]["measured"] if measured else r["metrics"]
        if m is None or m.get("min_distance_m") is None:
            continue
        if best is None or m["min_distance_m"] < best[0]:
            best = (m["min_distance_m"], r, m.get("min_distance_pair") or "?")
    if best is None:
        return "–"
    d, r, pair = best
    return f"{_cm(d)} (`{r['clip']}`, {r['tasks']} tasks, {pair})"


def _step_line(runs: Sequence[Mapping[str, Any]], method: str) -> str:
    mine = [r for r in runs if r["method"] == method]
    if not mine:
        return f"`{method}`: no runs"
    medians = [r["metrics"]["step_time_median_s"] for r in mine]
    p99 = [r["metrics"]["step_time_p99_s"] for r in mine]
    return (f"`{method}` median step {_ms(float(np.median(medians)))} (median over "
            f"{len(mine)} runs; range {_ms(min(medians))}–{_ms(max(medians))}), p99 "
            f"{_ms(float(np.median(p99)))} (worst {_ms(max(p99))})")


def robot_section(data: Mapping[str, Any], folder: Path, link: str) -> list[str]:
    """The Markdown section of one robot's results (``results.json`` as a dict).

    Args:
        data: The robot's results.
        folder: Its folder (for the robot's name when the results name none).
        link: Relative link to the robot's own REPORT.md (full tables).
    """
    runs = list(data.get("runs", []))
    name = _robot_name(data, folder)
    default = data.get("default_method", DEFAULT_METHOD)
    clips = list(data.get("clips", []))
    tasks = [int(t) for t in data.get("options", {}).get("tasks", [8, 4])]
    main = [r for r in _ok(runs, "main") if r["method"] == default]
    servo = [r for r in _ok(runs, "servo") if r["method"] == default]
    diffik = [r for r in _ok(runs, "main") if r["method"] == _DIFFIK]
    failed = [r for r in runs if r.get("status") != "ok"]
    expected = len(clips) * len(tasks)
    cap = data.get("options", {}).get("duration")
    lines = [f"### `{name}`", "",
             f"`{data.get('command') or 'cclik-drake bench --robot ' + name}` "
             f"({data.get('created', '?')}); full tables in [{link}]({link}).", "",
             f"- {len(clips)} clips x task sets {', '.join(map(str, tasks))}; "
             + ("whole clips" if cap is None else f"duration cap {cap} s")
             + f"; `{default}` runs {len(main)} of {expected} finished, servo runs "
             f"{len(servo)} of {expected}, `{_DIFFIK}` runs {len(diffik)} of {expected}; "
             f"{len(failed)} failed run(s)"
             + (" (interrupted)" if data.get("interrupted") else "")]
    if not main:
        return lines + ["", f"No finished `{default}` run.", ""]
    pairs = sorted({int(r["num_pairs"]) for r in main})
    near = float(np.mean([r["mean_near_pairs"] for r in main]))
    lines.append(f"- checked pairs: {', '.join(map(str, pairs))} (discovered; on average "
                 f"{near:.1f} per frame closer than 15 cm, which get Jacobians)")
    loads = [r["load_average"] for r in runs if r.get("load_average") is not None]
    if loads:
        lines.append(f"- 1-minute load average at the end of each run: median "
                     f"{float(np.median(loads)):.1f}, max {max(loads):.1f} on "
                     f"{data.get('machine', {}).get('cpu_count', '?')} CPUs (step times "
                     "are wall times; the accuracy numbers do not depend on the load)")
    lines.append("")
    complete = len(main) == len(servo) == expected

    commanded = sum(r["metrics"]["penetrating_frames"] for r in main)
    measured = [r for r in servo if r["metrics"].get("measured") is not None]
    simulated = sum(r["metrics"]["measured"]["penetrating_frames"] for r in measured)
    met = commanded == 0 and simulated == 0 and complete and len(measured) == len(servo)
    lines.append(
        f"1. **0 penetrating frames, commanded and simulated: {_verdict(met)}** — "
        f"commanded {commanded} frames over {len(main)} runs (closest "
        f"{_worst(main, False)}); simulated {simulated} frames over {len(measured)} servo "
        f"runs (closest {_worst(measured, True)}). `{_DIFFIK}`: "
        f"{sum(r['metrics']['penetrating_frames'] for r in diffik)} frames (closest "
        f"{_worst(diffik, False)}).")

    commanded_runs = main + servo
    limit = sum(r["metrics"]["joint_limit_violations"] or 0 for r in commanded_runs)
    worst = max((r["metrics"]["max_limit_violation_rad"] or 0.0) for r in commanded_runs)
    speed = sum(r["metrics"].get("joint_speed_violations") or 0 for r in commanded_runs)
    lines.append(
        f"2. **0 joint-limit violations: {_verdict(limit == 0 and complete)}** — {limit} "
        f"frames beyond a limit over {len(commanded_runs)} runs (largest excess "
        f"{worst:.2g} rad); joint-steps above a speed limit {speed}. `{_DIFFIK}`: "
        f"{sum(r['metrics']['joint_limit_violations'] or 0 for r in diffik)} frames.")

    parts = []
    for t in tasks:
        mine = [r for r in main if int(r["tasks"]) == t]
        theirs = {r["clip"]: r for r in diffik if int(r["tasks"]) == t}
        wins = sum(1 for r in mine if r["clip"] in theirs and r["metrics"]["rms_deviation_m"]
                   <= theirs[r["clip"]]["metrics"]["rms_deviation_m"])
        parts.append(f"{t} tasks {_cm(_pooled_rms(mine))} vs "
                     f"{_cm(_pooled_rms(list(theirs.values())))}, at most `{_DIFFIK}`'s on "
                     f"{wins} of {len(mine)} clips")
    lines.append(f"3. **RMS deviation (pooled over frames), `{default}` vs `{_DIFFIK}` on "
                 f"the same robot: reported** — " + "; ".join(parts) + ".")
    lines.append(f"4. **Step time: reported** — {_step_line(main, default)}; "
                 f"{_step_line(diffik, _DIFFIK)}; {max(pairs)} pairs checked.")
    lines.append("")
    return lines


def robot_sections(out: str | Path) -> list[str]:
    """The per-robot part of ``out``/REPORT.md: one section per
    ``out/robots/*/results.json`` (none: nothing)."""
    out = Path(out)
    sections: list[str] = []
    for path in sorted((out / ROBOTS_FOLDER).glob("*/results.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            sections += [f"### `{path.parent.name}`", "", f"`{path}` is unreadable.", ""]
            continue
        link = path.parent.relative_to(out).joinpath("REPORT.md").as_posix()
        sections += robot_section(data, path.parent, link)
    if not sections:
        return []
    return (["## Other robots (issue 14)", "",
             f"The default method on each robot benchmarked in `{ROBOTS_FOLDER}/` "
             f"(`cclik-drake bench --robot NAME --methods constrained_qp,drake_diffik --out "
             f"benchmarks/{ROBOTS_FOLDER}/NAME`), over every clip and both task sets, at "
             "default parameters; penetration is judged over the robot's discovered pairs. "
             "See docs/robots.md.", ""] + sections)
