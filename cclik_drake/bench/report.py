"""The benchmark's ``REPORT.md``: tables, figures and the graded targets."""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cclik_drake.atomic_io import atomic_write_text
from cclik_drake.bench.common import (
    _COST_SLICE_S,
    _COST_SLICE_START_S,
    _DRAKE_DIFFIK,
    _NEAR_DISTANCE_M,
    _REPORT_NAME,
    ANALYSIS_FILE,
    BENCH_TASK_SETS,
    COST_PAIR_OBSTACLES,
    SPEED_METHODS,
    _cm,
    _index,
    _methods_in,
    _ms,
    _ok,
    _pooled_rms,
    _table,
)
from cclik_drake.bench.figures import (
    _cost_series,
    _growth_sentence,
    _plot_cost_growth,
    _plot_rms_figures,
)
from cclik_drake.bench.targets import (
    _bare_index,
    _issue12_targets,
    _pooled_chatter,
    _pooled_qddot,
    _targets,
    _us,
)
from cclik_drake.core.methods.config import DEFAULT_METHOD
from cclik_drake.metrics import CHATTER_SPEED
from cclik_drake.robot_report import robot_sections

_log = logging.getLogger("cclik_drake.benchmark")


# ------------------------------------------------------------------ report

def _load_line(runs: Sequence[dict[str, Any]], cpus: int | None) -> str:
    loads = [r["load_average"] for r in runs if r.get("load_average") is not None]
    if not loads:
        return "- machine load: not recorded"
    median, peak = float(np.median(loads)), float(max(loads))
    line = (f"- 1-minute load average at the end of each run: median {median:.1f}, max "
            f"{peak:.1f} on {cpus} CPUs")
    if cpus and peak > cpus + 0.5:
        line += (" — other processes competed for the CPUs during part of the benchmark, "
                 "so step times (especially p99) are inflated; accuracy numbers are "
                 "deterministic and unaffected")
    return line


def _diffik_recipe(data: Mapping[str, Any]) -> str:
    cfg = data.get("defaults", {}).get("drake_diffik")
    if not cfg:
        return ""
    gains = data.get("defaults", {}).get("method", {}).get("clik", {}).get("gains")
    return (f": command `{cfg['command']}` (V_d = ẋ_r + K e, K = {gains} 1/s), "
            f"LeastSquaresCost weight {cfg['cartesian_qp_weight']:g} with position-only "
            f"masks, JointCenteringCost gain {cfg['posture_gain']:g} 1/s towards the "
            f"`{cfg['nominal_posture']}` posture, JointVelocityLimitConstraint (margins "
            f"{cfg['joint_limit_min_margin']:g}/{cfg['joint_limit_influence_margin']:g}), "
            f"CollisionConstraint with safety distance {100 * cfg['safety_distance']:g} cm "
            f"and influence distance {100 * cfg['influence_distance']:g} cm through a "
            "SceneGraphCollisionChecker on the same checked pairs")


def _servo_section(data: Mapping[str, Any], clips: Sequence[str]) -> list[str]:
    """Penetration of the simulated robot (the servo runs), next to the commanded pose."""
    runs = _ok(data["runs"], "servo")
    if not runs:
        return []
    methods = [m for m in dict.fromkeys(r["method"] for r in runs)]
    idx = _index(runs)
    rows = []
    for clip in clips:
        for tasks in BENCH_TASK_SETS:
            cells = []
            for method in methods:
                r = idx.get((clip, method, tasks))
                measured = r["metrics"].get("measured") if r else None
                if measured is None:
                    cells.append("–")
                    continue
                cells.append(f"{measured['penetrating_frames']} "
                             f"({measured['penetrating_percent']:.1f}%), "
                             f"{_cm(measured['min_distance_m'])}")
            if any(c != "–" for c in cells):
                rows.append([f"`{clip}`", str(tasks)] + cells)
    return (["Simulated robot (servo plant tracking the commanded pose, `--servo`), same "
             "measures on its measured pose:", ""]
            + _table(["clip", "tasks"] + methods, rows) + [""])


def _smoothness_section(runs: Sequence[dict[str, Any]], methods: Sequence[str],
                        clips: Sequence[str]) -> list[str]:
    """RMS joint acceleration and velocity chatter, pooled per task set and per run."""
    lines = ["## Smoothness", "",
             "RMS joint acceleration: second differences of the commanded `q` at the "
             "controller rate, over all joints (state units: rad/s², m/s² for the torso "
             "translations), pooled over the runs' samples. Velocity chatter: the share of "
             "joint-steps where the finite-difference q̇ changes sign with |q̇| > "
             f"{CHATTER_SPEED:g} rad/s on both sides, per 1,000 joint-steps (‰).", ""]
    rows = []
    for tasks in BENCH_TASK_SETS:
        for method in methods:
            rs = [r for r in runs if r["method"] == method and int(r["tasks"]) == tasks]
            if not rs:
                continue
            acc, chatter = _pooled_qddot(rs), _pooled_chatter(rs)
            flips = sum(int(r["metrics"].get("velocity_flips") or 0) for r in rs)
            steps = sum(int(r["metrics"].get("velocity_joint_steps") or 0) for r in rs)
            rows.append([str(tasks), method, "–" if acc is None else f"{acc:.1f}",
                         "–" if chatter is None else f"{chatter:.2f}", f"{flips} / {steps}"])
    lines += ["Pooled per task set:", ""]
    lines += _table(["tasks", "method", "RMS q̈ [rad/s²]", "chatter [‰]",
                     "flips / joint-steps"], rows) + [""]
    idx = _index(runs)
    rows = []
    for clip in clips:
        for tasks in BENCH_TASK_SETS:
            cells = []
            for method in methods:
                r = idx.get((clip, method, tasks))
                if r is None:
                    cells.append("–")
                    continue
                m = r["metrics"]
                chatter = m.get("velocity_chatter_per_1000")
                cells.append(f"{m['rms_qddot_rad_s2']:.1f}, "
                             + ("–" if chatter is None else f"{chatter:.2f}"))
            if any(c != "–" for c in cells):
                rows.append([f"`{clip}`", str(tasks)] + cells)
    lines += ["Per run: RMS q̈ [rad/s²], chatter [‰]:", ""]
    lines += _table(["clip", "tasks"] + list(methods), rows) + [""]
    return lines


def _bare_section(data: Mapping[str, Any], runs: Sequence[dict[str, Any]],
                  clips: Sequence[str]) -> list[str]:
    """Step times per clip and task set next to Drake's bare loop of the same batch."""
    bare = _bare_index(data["runs"])
    if not bare:
        return []
    idx = _index(runs)
    default = data.get("default_method") or DEFAULT_METHOD
    shown = [m for m in dict.fromkeys((default, *SPEED_METHODS, _DRAKE_DIFFIK))
             if any(r["method"] == m for r in runs)]
    lines = ["## Step time against Drake's bare loop", "",
             "Per clip and task set, in one worker one after the other: Drake's "
             "`DifferentialInverseKinematicsSystem` stepped by hand (bare `Eval` median and "
             "p99; `Eval` plus the step's I/O: forward kinematics, the bus of desired "
             "velocities, fixing the inputs, integrating), and the median controller step "
             "of each method (the `drake_diffik` column is the same Drake system wrapped "
             "in this project's LeafSystem). The ratio is the default method's median step "
             "over the bare `Eval` median. |Δq| is the largest difference between the bare "
             "loop's and `drake_diffik`'s joint trajectories (they must agree).", ""]
    rows = []
    for clip in clips:
        for tasks in BENCH_TASK_SETS:
            b = bare.get((clip, tasks))
            if b is None:
                continue
            st = b["bare"]
            cells = [_us(st["eval_median_s"]), _us(st["eval_p99_s"]),
                     _us(st["step_median_s"])]
            for method in shown:
                r = idx.get((clip, method, tasks))
                cells.append(_us(r["metrics"]["step_time_median_s"]) if r else "–")
            r = idx.get((clip, default, tasks))
            ratio = (r["metrics"]["step_time_median_s"] / st["eval_median_s"]
                     if r and st["eval_median_s"] else None)
            cells.append("–" if ratio is None else f"{ratio:.2f}")
            diff = b.get("wrapped_q_difference")
            cells.append("–" if diff is None else f"{diff:.1e}")
            rows.append([f"`{clip}`", str(tasks)] + cells)
    lines += _table(["clip", "tasks", "bare Eval median", "bare Eval p99",
                     "bare Eval+I/O median"] + [f"{m} median" for m in shown]
                    + [f"{default} / bare Eval", "|Δq| [rad]"], rows) + [""]
    return lines


def _retarget_section(data: Mapping[str, Any]) -> list[str]:
    """The retarget study and the start-up times."""
    studies = [r for r in data.get("runs", []) if r.get("kind") == "retarget"
               and r.get("status") == "ok"]
    startup = next((r for r in data.get("runs", []) if r.get("kind") == "startup"
                    and r.get("status") == "ok"), None)
    if not studies and startup is None:
        return []
    lines = ["## Retarget and start-up", ""]
    if studies:
        lines += [f"`{studies[0]['command']}` (per method), on `{studies[0]['clip']}`: "
                  "in-process (this worker, imports done) from reading the clip to saving "
                  "RUN.npz, and from the shell as a subprocess (wall clock, twice: the first "
                  "call includes any first-use cost).", ""]
        rows = [[f"`{r['method']}`", f"{r['simulated_s']:.1f}", f"{r['in_process_s']:.2f}",
                 f"{r['in_process_rtf']:.1f}",
                 " / ".join(f"{w:.2f}" for w in r["shell_s"]),
                 " / ".join(f"{x:.1f}" for x in r["shell_rtf"])] for r in studies]
        lines += _table(["method", "simulated [s]", "in-process [s]", "in-process × real time",
                         "shell [s]", "shell × real time"], rows) + [""]
    if startup is not None:
        t = startup["startup"]
        lines += [f"Start-up (median of 3 subprocesses): `python -c pass` "
                  f"{t['python_s']:.2f} s; `import cclik_drake.cli` {t['import_cli_s']:.2f} s; "
                  f"`import cclik_drake.cli.retarget, cclik_drake.runner` (what `retarget` "
                  f"imports) {t['import_retarget_s']:.2f} s; `cclik-drake --help` "
                  f"{t['help_s']:.2f} s. Import time by top-level package (`python -X "
                  "importtime`, own time summed): "
                  + ", ".join(f"{name} {seconds:.2f} s"
                              for name, seconds in startup.get("top_imports", [])) + ".", ""]
    return lines


def _online_section(out: Path) -> list[str]:
    """The online mode's latency (``online_latency.json`` in ``out``, if present)."""
    path = out / "online_latency.json"
    try:
        online = json.loads(path.read_text())
        e2e = online["end_to_end_latency_ms"]
        step = online["step_time_ms"]
        setup = online["setup"]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    return ["## Online mode (latency)", "",
            f"From `{online.get('command', 'python -m cclik_drake.online.latency_bench')}` "
            f"({online.get('date', '?')}; details in `online_latency.md`): "
            f"`{setup.get('method', '?')}` at {setup.get('controller_rate_hz', '?')} Hz on "
            f"loopback — end-to-end latency median {e2e['median']:.1f} ms, p99 "
            f"{e2e['p99']:.1f} ms; controller step median {step['median']:.2f} ms of a "
            f"{step.get('budget', 5.0)} ms budget; sustained real-time factor "
            f"{online['realtime_factor']:.3f}.", ""]


def write_report(data: Mapping[str, Any], out: str | os.PathLike[str]
                 ) -> tuple[Path | None, list[Path]]:
    """Write ``REPORT.md`` and its figures from a results dict (``results.json``).

    Args:
        data: The results (as written to ``results.json``).
        out: Output folder.

    Returns:
        ``(report path, figure paths)``; the report is None when no run finished.
    """
    out = Path(out)
    runs = list(data.get("runs", []))
    main_ok = _ok(runs)
    failed = [r for r in runs if r.get("status") != "ok"]
    if not any(r.get("status") == "ok" for r in runs) and not failed:
        return None, []
    figures = _plot_rms_figures(data, out) if main_ok else []
    cost_png = _plot_cost_growth(data, out)
    if cost_png is not None:
        figures.append(cost_png)
    methods = _methods_in(data, main_ok)
    idx = _index(main_ok)
    clips = [c for c in data.get("clips", []) if any(r["clip"] == c for r in main_ok)]
    sw, machine, opts = data.get("software", {}), data.get("machine", {}), data.get("options", {})

    lines = ["# Benchmark: constrained CLIK on real clips, and Drake's differential IK", ""]
    lines += ["Command (run from the project root):", "", "```", data.get("command") or
              "cclik-drake bench", "```", ""]
    lines += [f"- software: drake {sw.get('drake')}, numpy {sw.get('numpy')}, python "
              f"{sw.get('python')}, cclik_drake {sw.get('cclik_drake')}",
              f"- machine: {machine.get('cpu_model', machine.get('processor', '?'))}, "
              f"{machine.get('cpu_count')} CPUs, {machine.get('platform')}",
              f"- clips ({len(data.get('clips', []))}) from `{opts.get('motions')}`: "
              + ", ".join(f"`{c}`" for c in data.get("clips", [])),
              f"- methods: {', '.join(opts.get('methods', []))}; task sets: "
              f"{', '.join(str(t) for t in opts.get('tasks', []))}; duration cap per clip: "
              + ("whole clip" if opts.get("duration") is None else f"{opts['duration']} s")
              + f"; {opts.get('workers')} worker processes",
              f"- {len(main_ok)} runs finished, {len(failed)} failed"
              + (" (interrupted: Ctrl-C)" if data.get("interrupted") else ""),
              _load_line(runs, machine.get("cpu_count")),
              ("- every method at its defaults" if not opts.get("settings") else
               "- every method at its defaults except `--set` "
               + ", ".join(f"`{x}`" for x in opts["settings"]))
              + "; `drake_diffik` is Drake's "
              "`DifferentialInverseKinematicsSystem` (see "
              "`cclik_drake/systems/drake_diffik.py` for its recipe and tuning)"
              + _diffik_recipe(data),
              "- penetration is judged on the commanded pose by the same signed distances "
              "for every method, RUN.npz's `pair_distance` (closed forms where the shapes "
              "allow, Drake's SceneGraph otherwise; `docs/constrained_qp.md`, \"Compiled "
              "kernels\") (and on the simulated robot for the methods run "
              "with servos: " + (", ".join(f"`{m}`" for m in opts.get("servo_methods", []))
                                 or "none") + "); RMS deviation is |x − x_ref| of the "
              "achieved descriptors, pooled over all frames of all clips (frame-weighted)",
              "- the methods of one clip and task set run one after the other in one worker, "
              "with Drake's bare loop (`cclik_drake/drake_bare_loop.py`: the same "
              "`DifferentialInverseKinematicsSystem`, inputs fixed, `Eval`, integrate, no "
              "per-step stdout silencing) right after `drake_diffik`; speed targets compare "
              "against the bare loop's `Eval`, and the wrapped `drake_diffik` step is shown "
              "next to it", ""]

    issue_lines = _issue12_targets(data)
    target_lines = _targets(data)
    if issue_lines or target_lines:
        lines += ["## Targets", ""] + issue_lines
        if target_lines:
            lines += ["The paper's comparisons (earlier targets):", ""] + target_lines + [""]
        if (out / ANALYSIS_FILE).is_file():
            lines += [f"Why the missed targets are missed, what was tried and what would close "
                      f"them: [{ANALYSIS_FILE}]({ANALYSIS_FILE}) (written by hand, not by this "
                      "command).", ""]

    if main_ok:
        lines += ["## Penetration", "",
                  "Frames with any negative signed distance (% of frames), and the minimum "
                  "signed distance [cm].", ""]
        rows = []
        for clip in clips:
            for tasks in BENCH_TASK_SETS:
                cells = []
                for method in methods:
                    r = idx.get((clip, method, tasks))
                    if r is None:
                        cells.append("–")
                        continue
                    m = r["metrics"]
                    cells.append(f"{m['penetrating_frames']} ({m['penetrating_percent']:.1f}%), "
                                 f"{_cm(m['min_distance_m'])}")
                if any(c != "–" for c in cells):
                    rows.append([f"`{clip}`", str(tasks)] + cells)
        lines += _table(["clip", "tasks"] + methods, rows) + [""]
        lines += _servo_section(data, clips)

        for tasks in BENCH_TASK_SETS:
            subset = [r for r in main_ok if int(r["tasks"]) == tasks]
            if not subset:
                continue
            label = "over-constrained" if tasks == 8 else "under-constrained"
            lines += [f"## RMS deviation, {tasks} task descriptors ({label}; Fig "
                      f"{10 if tasks == 8 else 11})", ""]
            if (out / f"rms_by_method_{tasks}.png").is_file():
                lines += [f"![RMS by method, {tasks} tasks](rms_by_method_{tasks}.png)", ""]
            rows = []
            for clip in clips:
                cells = [_cm(idx[(clip, m, tasks)]["metrics"]["rms_deviation_m"])
                         if (clip, m, tasks) in idx else "–" for m in methods]
                rows.append([f"`{clip}`"] + cells)
            rows.append(["**pooled**"] + [
                f"**{_cm(_pooled_rms([r for r in subset if r['method'] == m]))}**"
                for m in methods])
            lines += ["RMS deviation [cm] per clip:", ""]
            lines += _table(["clip"] + methods, rows) + [""]
            descriptors = list(subset[0]["metrics"]["rms_deviation_by_task_m"])
            rows = [[m] + [_cm(_pooled_rms([r for r in subset if r["method"] == m], d))
                           for d in descriptors] for m in methods]
            lines += ["Pooled RMS deviation [cm] per descriptor:", ""]
            lines += _table(["method"] + descriptors, rows) + [""]

        lines += ["## Joint limits, smoothness and timing", "",
                  "Per method over all clips and both task sets: frames beyond a joint limit "
                  "(sum), steps with a last-resort clamp (sum), fallback steps (sum; "
                  "virtual-surface joint-space fallback, or a failed QP for drake_diffik), "
                  "peak joint speed (max), joint-steps above a speed limit (sum), RMS joint "
                  "acceleration and velocity chatter (pooled, see Smoothness), controller "
                  "step time median and p99 (median over runs), real-time factor (median).", ""]
        rows = []
        for method in methods:
            rs = [r for r in main_ok if r["method"] == method]
            ms = [r["metrics"] for r in rs]
            acc = _pooled_qddot(rs)
            chatter = _pooled_chatter(rs)
            speed = [m.get("joint_speed_violations") for m in ms]
            rows.append([
                method,
                str(sum(m["joint_limit_violations"] or 0 for m in ms)),
                str(sum(m["clamp_steps"] or 0 for m in ms)),
                str(sum(r.get("fallback_steps", 0) for r in rs)),
                f"{max(m['peak_qdot_rad_s'] or 0.0 for m in ms):.2f}",
                "–" if None in speed else str(sum(speed)),
                "–" if acc is None else f"{acc:.1f}",
                "–" if chatter is None else f"{chatter:.2f}",
                _ms(float(np.median([m["step_time_median_s"] for m in ms]))),
                _ms(float(np.median([m["step_time_p99_s"] for m in ms]))),
                f"{float(np.median([m['real_time_factor'] or math.inf for m in ms])):.1f}",
            ])
        lines += _table(["method", "limit frames", "clamp steps", "fallbacks",
                         "peak q̇ [rad/s]", "speed-limit steps", "RMS q̈ [rad/s²]",
                         "chatter [‰]", "step median [ms]", "step p99 [ms]",
                         "real-time factor"], rows) + [""]
        lines += _smoothness_section(main_ok, methods, clips)
        lines += _bare_section(data, main_ok, clips)

    pairs = _cost_series(data, "cost_pairs", "num_pairs")
    tasks_series = _cost_series(data, "cost_tasks", "num_task_descriptors")
    if pairs or tasks_series:
        cost_runs = _ok(runs, "cost_pairs") + _ok(runs, "cost_tasks")
        clip = cost_runs[0]["clip"] if cost_runs else "?"
        lines += ["## Cost growth", "",
                  f"Median controller step time on a {_COST_SLICE_S:g} s slice of `{clip}` "
                  f"(from t = {_COST_SLICE_START_S:g} s), against the number of checked "
                  f"pairs (0–{max(COST_PAIR_OBSTACLES)} obstacle spheres of 5 cm around the "
                  "robot, 8 tasks) and against the number of task descriptors (2, 4, 6, 8; "
                  "no obstacles).", ""]
        if (out / "cost_growth.png").is_file():
            lines += ["![cost growth](cost_growth.png)", ""]
        for series, what, header in ((pairs, "checked pair", "pairs"),
                                     (tasks_series, "task descriptor", "descriptors")):
            xs = sorted({p[0] for points in series.values() for p in points})
            if not xs:
                continue
            rows = []
            for method, points in series.items():
                by_x = {p[0]: p for p in points}
                rows.append([method] + [_ms(by_x[x][1]) if x in by_x else "–" for x in xs])
            lines += [f"Median step time [ms] by number of {header}:", ""]
            lines += _table(["method"] + [str(x) for x in xs], rows) + [""]
            rows = []
            for method, points in series.items():
                by_x = {p[0]: p for p in points}
                rows.append([method] + [f"{by_x[x][3]:.1f}" if x in by_x and by_x[x][3]
                                        is not None else "–" for x in xs])
            lines += [f"Mean number of pairs closer than {100 * _NEAR_DISTANCE_M:.0f} cm per "
                      "frame (these get Jacobians and weights; it depends on the motion each "
                      "task set produces):", ""]
            lines += _table(["method"] + [str(x) for x in xs], rows) + [""]
            lines += [f"Against the number of {what}s: " + "; ".join(
                _growth_sentence(series, what)) + ".", ""]

    lines += _retarget_section(data)
    lines += _online_section(out)
    lines += robot_sections(out)
    if failed:
        lines += ["## Failed runs", ""]
        lines += [f"- `{r['key']}`: {r.get('error', '')}" for r in failed] + [""]
    report = out / _REPORT_NAME
    atomic_write_text(report, "\n".join(lines))
    return report, figures
