"""Grading the benchmark's targets: each MET / NOT MET with its numbers."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from cclik_drake.bench.common import (
    _DRAKE_DIFFIK,
    BENCH_TASK_SETS,
    SPEED_METHODS,
    _cm,
    _index,
    _ok,
    _pooled_rms,
)
from cclik_drake.core.methods.config import DEFAULT_METHOD

_log = logging.getLogger("cclik_drake.benchmark")


# ------------------------------------------------------------------ report

def _targets(data: Mapping[str, Any]) -> list[str]:
    runs = _ok(data["runs"])
    idx = _index(runs)
    clips = sorted({r["clip"] for r in runs})
    lines = []

    hybrid = [idx.get((c, "hybrid", t)) for c in clips for t in BENCH_TASK_SETS]
    hybrid = [r for r in hybrid if r is not None]
    if hybrid:
        bad = [f"{r['clip']} ({r['tasks']})" for r in hybrid
               if r["metrics"]["penetrating_frames"] > 0]
        expected = len(clips) * len(BENCH_TASK_SETS)
        met = not bad and len(hybrid) == expected
        detail = ("zero penetrating frames in all " f"{len(hybrid)} runs" if not bad else
                  "penetration in " + ", ".join(bad))
        if len(hybrid) < expected:
            detail += f" (only {len(hybrid)} of {expected} clip x task-set runs finished)"
        lines.append(f"1. **hybrid at defaults, zero penetration on every clip and both task "
                     f"sets: {'MET' if met else 'NOT MET'}** — {detail}.")
    four = [r for r in runs if int(r["tasks"]) == 4]

    def pooled(method: str) -> float | None:
        return _pooled_rms([r for r in four if r["method"] == method])

    rms4 = {m: pooled(m) for m in ("hybrid", "weighting", "virtual_surface", "drake_diffik")}
    if all(rms4[m] is not None for m in ("hybrid", "weighting", "virtual_surface")):
        wins = {m: sum(1 for c in clips
                       if (c, m, 4) in idx and (c, "virtual_surface", 4) in idx
                       and idx[(c, m, 4)]["metrics"]["rms_deviation_m"]
                       < idx[(c, "virtual_surface", 4)]["metrics"]["rms_deviation_m"])
                for m in ("hybrid", "weighting")}
        met = all(rms4[m] < rms4["virtual_surface"] for m in ("hybrid", "weighting"))
        lines.append(
            f"2. **4 tasks: hybrid and weighting RMS below virtual_surface's: "
            f"{'MET' if met else 'NOT MET'}** (pooled over clips) — hybrid "
            f"{_cm(rms4['hybrid'])} cm, weighting {_cm(rms4['weighting'])} cm, "
            f"virtual_surface {_cm(rms4['virtual_surface'])} cm; per clip, hybrid is lower on "
            f"{wins['hybrid']} of {len(clips)} clips, weighting on {wins['weighting']}.")
    if all(rms4[m] is not None for m in ("hybrid", "weighting", "drake_diffik")):
        pen = {m: sum(r["metrics"]["penetrating_frames"] for r in four if r["method"] == m)
               for m in ("hybrid", "weighting", "drake_diffik")}
        verdicts = []
        for m in ("hybrid", "weighting"):
            equal = pen[m] == pen["drake_diffik"]
            no_worse = rms4[m] <= rms4["drake_diffik"]
            verdicts.append(
                f"{m} {_cm(rms4[m])} cm with {pen[m]} penetrating frames vs drake_diffik "
                f"{_cm(rms4['drake_diffik'])} cm with {pen['drake_diffik']} — "
                + ("no worse" if no_worse else "worse")
                + ("" if equal else " (penetration differs, so not an equal-penetration "
                                    "comparison)"))
        met = all(rms4[m] <= rms4["drake_diffik"] and pen[m] <= pen["drake_diffik"]
                  for m in ("hybrid", "weighting"))
        lines.append(f"3. **4 tasks: hybrid and weighting no worse than drake_diffik at equal "
                     f"penetration: {'MET' if met else 'NOT MET'}** — " + "; ".join(verdicts)
                     + ".")
    return lines


# Issue-12 targets: the default step against Drake's differential IK.
TARGET_MIN_CLEARANCE_M = 0.005
"""Smallest signed distance of any checked pair the default method may reach [m]."""
TARGET_RMS_WIN_SHARE = 0.75
"""Share of clip x task-set runs whose RMS must be at most drake_diffik's [-]."""
TARGET_STEP_MEDIAN_S = 150e-6
"""Median controller step [s] ..."""
TARGET_BARE_RATIO = 0.8
"""... and at most this times Drake's bare ``Eval`` median in the same batch [-]."""
TARGET_STEP_P99_S = 400e-6
"""99th-percentile controller step [s]."""
TARGET_RTF_IN_PROCESS = 20.0
"""``retarget`` in-process, reading the clip to saving RUN.npz: times real time [-]."""
TARGET_RTF_SHELL = 10.0
"""``retarget`` from the shell on a 20 s clip, wall clock: times real time [-]."""


def _verdict(met: bool) -> str:
    return "MET" if met else "NOT MET"


def _us(x: float | None) -> str:
    return "–" if x is None else f"{1e6 * x:.0f} µs"


def _pooled_qddot(runs: Sequence[dict[str, Any]]) -> float | None:
    """RMS joint acceleration over all second differences of several runs [rad/s²]."""
    num, den = 0.0, 0
    for run in runs:
        m = run["metrics"]
        weight = max(int(m["frames"] or 0) - 2, 0)
        if m.get("rms_qddot_rad_s2") is None or not weight:
            continue
        num += weight * m["rms_qddot_rad_s2"] ** 2
        den += weight
    return math.sqrt(num / den) if den else None


def _pooled_chatter(runs: Sequence[dict[str, Any]]) -> float | None:
    """Velocity sign flips per 1,000 joint-steps over several runs (None: no data)."""
    flips = sum(int(r["metrics"].get("velocity_flips") or 0) for r in runs)
    steps = sum(int(r["metrics"].get("velocity_joint_steps") or 0) for r in runs)
    return 1e3 * flips / steps if steps else None


def _bare_index(runs: Sequence[dict[str, Any]]) -> dict[tuple[str, int], dict[str, Any]]:
    return {(r["clip"], int(r["tasks"])): r for r in runs
            if r.get("kind") == "bare" and r.get("status") == "ok"}


def _issue12_targets(data: Mapping[str, Any]) -> list[str]:
    """The targets of issue 12, each MET / NOT MET with its numbers."""
    runs = _ok(data["runs"])
    if not runs:
        return []
    idx = _index(runs)
    clips = [c for c in data.get("clips", []) if any(r["clip"] == c for r in runs)] or \
        sorted({r["clip"] for r in runs})
    task_sets = [int(t) for t in data.get("options", {}).get("tasks", BENCH_TASK_SETS)]
    default = data.get("default_method") or DEFAULT_METHOD
    mine = [r for r in runs if r["method"] == default]
    expected = len(clips) * len(task_sets)
    lines: list[str] = [f"Default method `{default}` (what `retarget`, `demo`, `stream` and "
                        "scenarios use when no method is named), at its defaults:", ""]
    if not mine:
        return lines + [f"- `{default}` was not run: no target can be graded.", ""]
    short = "" if len(mine) == expected else (f" (only {len(mine)} of {expected} clip x "
                                               "task-set runs finished)")
    complete = len(mine) == expected

    # 1. Penetration, commanded and simulated.
    commanded = [f"{r['clip']} ({r['tasks']})" for r in mine
                 if r["metrics"]["penetrating_frames"] > 0]
    servo_runs = {(r["clip"], int(r["tasks"])): r for r in _ok(data["runs"], "servo")
                  if r["method"] == default}
    simulated = [servo_runs[(r["clip"], int(r["tasks"]))]["metrics"].get("measured")
                 if (r["clip"], int(r["tasks"])) in servo_runs else None for r in mine]
    missing = sum(1 for m in simulated if m is None)
    sim_bad = [f"{r['clip']} ({r['tasks']})" for r, m in zip(mine, simulated, strict=True)
               if m is not None and m["penetrating_frames"] > 0]
    met = complete and not commanded and not sim_bad and not missing
    said = "0 in all runs" if not commanded else "penetration in " + ", ".join(commanded)
    if missing == len(mine):
        sim_said = "not simulated in any run"
    else:
        sim_said = ("0 in all simulated runs" if not sim_bad else
                    "penetration in " + ", ".join(sim_bad))
        if missing:
            sim_said += f", {missing} runs without servo simulation"
    detail = f"commanded: {said}; simulated (servos): {sim_said}"
    lines.append(f"1. **0 penetrating frames, commanded and simulated: {_verdict(met)}** — "
                 f"{detail}{short}.")

    # 2. Clearance.
    dmin = [r["metrics"]["min_distance_m"] for r in mine
            if r["metrics"]["min_distance_m"] is not None]
    sim_min = [m["min_distance_m"] for m in simulated
               if m is not None and m.get("min_distance_m") is not None]
    worst = min(mine, key=lambda r: math.inf if r["metrics"]["min_distance_m"] is None
                else r["metrics"]["min_distance_m"])
    met = complete and bool(dmin) and min(dmin) >= TARGET_MIN_CLEARANCE_M
    lines.append(f"2. **Minimum clearance ≥ {1e3 * TARGET_MIN_CLEARANCE_M:g} mm: "
                 f"{_verdict(met)}** — commanded {_cm(min(dmin) if dmin else None, 2)} cm "
                 f"(`{worst['clip']}`, {worst['tasks']} tasks, "
                 f"{worst['metrics']['min_distance_pair']}); simulated "
                 f"{_cm(min(sim_min), 2) if sim_min else '–'} cm{short}.")

    # 3. Joint limits and speeds.
    limit = [r["metrics"]["joint_limit_violations"] for r in mine]
    speed = [r["metrics"].get("joint_speed_violations") for r in mine]
    ratio = [r["metrics"].get("max_speed_ratio") for r in mine
             if r["metrics"].get("max_speed_ratio") is not None]
    met = (complete and None not in limit and None not in speed and sum(limit) == 0
           and sum(speed) == 0)
    lines.append(f"3. **0 joint-limit violations, joint speeds within limits: "
                 f"{_verdict(met)}** — frames beyond a limit "
                 f"{sum(x or 0 for x in limit)}, joint-steps above the speed limit "
                 f"{sum(x or 0 for x in speed)} (largest |q̇|/limit "
                 f"{max(ratio) if ratio else math.nan:.2f}){short}.")

    # 4. Tracking against drake_diffik.
    pooled_parts, wins, pairs, rms_met = [], 0, 0, complete
    for tasks in task_sets:
        a = _pooled_rms([r for r in mine if int(r["tasks"]) == tasks])
        b = _pooled_rms([r for r in runs if r["method"] == _DRAKE_DIFFIK
                         and int(r["tasks"]) == tasks])
        if a is None or b is None:
            rms_met = False
            pooled_parts.append(f"{tasks} tasks: no drake_diffik runs")
            continue
        rms_met &= a <= b
        pooled_parts.append(f"{tasks} tasks {_cm(a)} vs {_cm(b)} cm")
        for clip in clips:
            mr, dr = idx.get((clip, default, tasks)), idx.get((clip, _DRAKE_DIFFIK, tasks))
            if mr is None or dr is None:
                continue
            pairs += 1
            wins += int(mr["metrics"]["rms_deviation_m"] <= dr["metrics"]["rms_deviation_m"])
    share_met = pairs > 0 and wins >= TARGET_RMS_WIN_SHARE * pairs
    lines.append(f"4. **Pooled RMS at most drake_diffik's on each task set: "
                 f"{_verdict(rms_met)}** — " + "; ".join(pooled_parts)
                 + f". **At most drake_diffik's in ≥ 3 of 4 clip × task-set runs: "
                 f"{_verdict(share_met)}** — {wins} of {pairs}.")

    # 5. Smoothness against drake_diffik.
    parts, smooth_met = [], complete
    for tasks in task_sets:
        a_runs = [r for r in mine if int(r["tasks"]) == tasks]
        b_runs = [r for r in runs if r["method"] == _DRAKE_DIFFIK and int(r["tasks"]) == tasks]
        qa, qb = _pooled_qddot(a_runs), _pooled_qddot(b_runs)
        ca, cb = _pooled_chatter(a_runs), _pooled_chatter(b_runs)
        if None in (qa, qb, ca, cb):
            smooth_met = False
            parts.append(f"{tasks} tasks: no drake_diffik runs")
            continue
        smooth_met &= qa <= qb and ca <= cb
        parts.append(f"{tasks} tasks: RMS q̈ {qa:.1f} vs {qb:.1f} rad/s², chatter "
                     f"{ca:.2f} vs {cb:.2f} per 1,000 joint-steps")
    lines.append(f"5. **At least as smooth as drake_diffik, pooled per task set (RMS joint "
                 f"acceleration and velocity chatter): {_verdict(smooth_met)}** — "
                 + "; ".join(parts) + ".")

    # 6-7. Speed, for the default method and hybrid.
    lines += _speed_targets(data, runs, [m for m in dict.fromkeys((default, *SPEED_METHODS))])
    return lines + [""]


def _speed_targets(data: Mapping[str, Any], runs: Sequence[dict[str, Any]],
                   methods: Sequence[str]) -> list[str]:
    """Step-time targets against Drake's bare loop, and the retarget real-time factors."""
    bare = _bare_index(data["runs"])
    lines = []
    for method in methods:
        mine = [r for r in runs if r["method"] == method]
        if not mine:
            continue
        medians = [r["metrics"]["step_time_median_s"] for r in mine]
        p99 = [r["metrics"]["step_time_p99_s"] for r in mine]
        ratios = []
        for r in mine:
            b = bare.get((r["clip"], int(r["tasks"])))
            if b is not None and b["bare"]["eval_median_s"]:
                ratios.append(r["metrics"]["step_time_median_s"] / b["bare"]["eval_median_s"])
        fast = sum(1 for x in medians if x is not None and x <= TARGET_STEP_MEDIAN_S)
        tail = sum(1 for x in p99 if x is not None and x <= TARGET_STEP_P99_S)
        close = sum(1 for x in ratios if x <= TARGET_BARE_RATIO)
        evals = [b["bare"]["eval_median_s"] for b in bare.values()]
        lines.append(
            f"6. **`{method}` median step ≤ {_us(TARGET_STEP_MEDIAN_S)}: "
            f"{_verdict(fast == len(mine))}** — {fast} of {len(mine)} runs (median over "
            f"runs {_us(float(np.median(medians)))}, worst {_us(max(medians))}). "
            f"**≤ {TARGET_BARE_RATIO:g} × Drake's bare `Eval` median in the same batch: "
            f"{_verdict(bool(ratios) and close == len(ratios) == len(mine))}** — "
            + (f"{close} of {len(ratios)} runs, ratio median {float(np.median(ratios)):.2f}, "
               f"range {min(ratios):.2f}–{max(ratios):.2f} (bare `Eval` median "
               f"{_us(float(np.median(evals)))})" if ratios else "no bare-loop timing")
            + f". **p99 ≤ {_us(TARGET_STEP_P99_S)}: {_verdict(tail == len(mine))}** — "
            f"{tail} of {len(mine)} runs (worst {_us(max(p99))}).")
    studies = {r["method"]: r for r in data["runs"]
               if r.get("kind") == "retarget" and r.get("status") == "ok"}
    for method in methods:
        r = studies.get(method)
        if r is None:
            continue
        shell = min(r["shell_rtf"])
        lines.append(
            f"7. **`{method}`: `retarget` at 200 Hz ≥ {TARGET_RTF_IN_PROCESS:g}× real time "
            f"in-process (reading the clip to saving RUN.npz): "
            f"{_verdict(r['in_process_rtf'] >= TARGET_RTF_IN_PROCESS)}** — "
            f"{r['in_process_rtf']:.1f}× ({r['simulated_s']:.1f} s in "
            f"{r['in_process_s']:.2f} s). **≥ {TARGET_RTF_SHELL:g}× from the shell on a "
            f"{r['simulated_s']:.0f} s clip: {_verdict(shell >= TARGET_RTF_SHELL)}** — "
            f"{shell:.1f}× (first and second call {r['shell_s'][0]:.2f} s and "
            f"{r['shell_s'][1]:.2f} s; start-up and imports in "
            "[Retarget and start-up](#retarget-and-start-up)).")
    return lines
