"""The benchmark's jobs and the worker processes that run them (retargeting runs, the
bare Drake loop, shell ``retarget`` timings, start-up probes, the cost study)."""

from __future__ import annotations

import logging
import math
import os
import signal
import sys
import time
import traceback
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cclik_drake.bench.common import (
    _COST_SLICE_S,
    _COST_SLICE_START_S,
    _DRAKE_DIFFIK,
    _NEAR_DISTANCE_M,
    _RESULT_KEYS,
    BARE_METHOD,
    COST_METHODS,
    COST_PAIR_OBSTACLES,
    COST_TASK_SETS,
    RETARGET_CLIP_SECONDS,
    SPEED_METHODS,
    BenchOptions,
    _run_key,
    default_method,
)

_log = logging.getLogger("cclik_drake.benchmark")


# ------------------------------------------------------------------ workers

def _init_worker() -> None:
    """Worker-process start: Ctrl-C ends a worker at once (the parent keeps the results)."""
    signal.signal(signal.SIGINT, lambda signum, frame: os._exit(130))


def _quiet_worker() -> None:
    """Worker-process logging: warnings of ours, errors only from Drake."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    # Drake's "QP failed" warnings of drake_diffik are counted in fallback_steps instead.
    logging.getLogger("drake").setLevel(logging.ERROR)


def _controller_counters(run) -> np.ndarray:
    """Final ``counters`` output of the controller of a finished ScenarioRun."""
    clik = run.handles.controller
    context = clik.GetMyContextFromRoot(run.simulator.get_context())
    return np.asarray(clik.GetOutputPort("counters").Eval(context), dtype=float)


def _scenario(job: Mapping[str, Any]):
    from cclik_drake.core.methods import select_method
    from cclik_drake.model import Obstacle
    from cclik_drake.scenario import Scenario, apply_setting

    scenario = Scenario()
    scenario.motion = job["clip_path"]
    scenario.clik.method = select_method(scenario.clik.method, job["method"])
    if job.get("task_names"):
        scenario.clik.task_names = list(job["task_names"])
    else:
        scenario.clik.num_tasks = int(job["tasks"])
    if job.get("start") is not None:
        scenario.reference.start = float(job["start"])
    if job.get("duration") is not None:
        scenario.duration = float(job["duration"])
    scenario.servo.enabled = bool(job.get("servo", False))
    scenario.obstacles = [Obstacle(**o) for o in job.get("obstacles", [])]
    for setting in job.get("settings", ()):
        apply_setting(scenario, setting)
    return scenario


def _reference(scenario):
    """The scenario's task-descriptor references (as :func:`run_scenario` makes them)."""
    from cclik_drake.model import load_robot_model
    from cclik_drake.runner import make_scenario_reference
    from cclik_drake.scenario import resolve_robot_model

    _, robot = load_robot_model(model_path=resolve_robot_model(scenario),
                                obstacles=scenario.obstacles)
    return make_scenario_reference(scenario, robot)


def _load_average() -> float | None:
    """The 1-minute load average (None where the OS does not report one)."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return None


def _failure(out: dict[str, Any], exc: BaseException, started: float) -> dict[str, Any]:
    lines = traceback.format_exception_only(type(exc), exc)
    message = " ".join(line.strip() for line in lines)[:500]
    out.update(status="failed", error=message, wall_time_s=time.perf_counter() - started)
    return out


def _run_job(job: dict[str, Any], shared: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one benchmark job in a worker; never raises (a failure is reported).

    ``shared`` carries what a later job of the same batch reuses: the references and
    initial pose of the ``drake_diffik`` run, for the bare loop's identical start.
    """
    _quiet_worker()
    if job["kind"] == "bare":
        return _run_bare(job, shared or {})
    if job["kind"] == "retarget":
        return _run_retarget(job)
    if job["kind"] == "startup":
        return _run_startup(job)
    out = {key: job[key] for key in _RESULT_KEYS}
    started = time.perf_counter()
    try:
        from cclik_drake.metrics import run_metrics
        from cclik_drake.runner import run_scenario

        scenario = _scenario(job)
        reference = None
        if shared is not None:
            # The methods of a batch share the clip's references (read and filtered once).
            key = (job["clip_path"], job.get("tasks"), job.get("start"),
                   tuple(job.get("task_names") or ()))
            if shared.get("reference_key") != key:
                shared["reference_key"], shared["reference"] = key, _reference(scenario)
            reference = shared["reference"]
        run = run_scenario(scenario, reference=reference)
        record = run.record
        counters = _controller_counters(run)
        d = record.pair_distance
        near = float(np.mean(np.sum(d < _NEAR_DISTANCE_M, axis=1))) if d.size else 0.0
        v_limit = np.asarray(run.handles.clik_robot.v_limit, dtype=float)
        out.update(status="ok", metrics=run_metrics(record, v_limit=v_limit),
                   fallback_steps=int(counters[2]), controller_steps=int(counters[0]),
                   num_pairs=int(record.pair_names.shape[0]), mean_near_pairs=near,
                   num_task_descriptors=int(record.task_names.shape[0]),
                   servo=bool(job.get("servo", False)),
                   wall_time_s=time.perf_counter() - started, load_average=_load_average())
        for key in ("obstacles_added", "task_names"):
            if key in job:
                out[key] = job[key] if key != "obstacles_added" else int(job[key])
        if shared is not None and job["method"] == _DRAKE_DIFFIK and job["kind"] == "main":
            shared["diffik"] = (run.handles.reference, record.q.copy())
    except Exception as exc:  # noqa: BLE001 - any failure is reported, never fatal
        return _failure(out, exc, started)
    return out


def _run_bare(job: dict[str, Any], shared: dict[str, Any]) -> dict[str, Any]:
    """Drake's bare loop on a clip (after its ``drake_diffik`` run, from the same start).

    When the batch ran ``drake_diffik`` on the same clip and task set, the bare loop
    starts from that run's settled pose on its references, and the largest difference
    of the two ``q`` trajectories is recorded (``wrapped_q_difference``; ~0).
    """
    out = {key: job[key] for key in _RESULT_KEYS}
    started = time.perf_counter()
    try:
        from cclik_drake.drake_bare_loop import run_bare_diffik_scenario

        reference, q_wrapped = shared.get("diffik", (None, None))
        scenario = _scenario({**job, "method": _DRAKE_DIFFIK, "servo": False})
        result = run_bare_diffik_scenario(
            scenario, reference=reference,
            q0=None if q_wrapped is None else q_wrapped[0])
        difference = None
        if q_wrapped is not None:
            m = min(q_wrapped.shape[0], result.q.shape[0])
            difference = float(np.max(np.abs(q_wrapped[:m] - result.q[:m])))
        out.update(status="ok", bare=result.summary(), wrapped_q_difference=difference,
                   wall_time_s=time.perf_counter() - started, load_average=_load_average())
    except Exception as exc:  # noqa: BLE001
        return _failure(out, exc, started)
    return out


def _cli_command() -> list[str]:
    """How to start ``cclik-drake`` from a shell: the venv's script, else ``python -m``."""
    script = Path(sys.executable).with_name("cclik-drake")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-m", "cclik_drake.cli"]


def _wall(argv: Sequence[str]) -> float:
    """Wall time of a subprocess [s]; raises RuntimeError naming it when it fails."""
    import subprocess

    started = time.perf_counter()
    done = subprocess.run(list(argv), capture_output=True, text=True, check=False)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["?"])[-1]
        raise RuntimeError(f"{' '.join(argv[-6:])} exited with {done.returncode}: {last}")
    return wall


def _run_retarget(job: dict[str, Any]) -> dict[str, Any]:
    """``retarget`` on a clip slice: in-process (read to RUN.npz) and from the shell.

    In-process: ``cclik-drake retarget`` called in this (already imported) process,
    wall clock from reading the clip to saving RUN.npz. Shell: the same command as a
    subprocess, twice (the first includes any first-use cost).
    """
    import contextlib
    import io
    import tempfile

    out = {key: job[key] for key in _RESULT_KEYS}
    started = time.perf_counter()
    try:
        import cclik_drake.cli.retarget  # noqa: F401 - imported before the clock starts
        import cclik_drake.runner  # noqa: F401
        from cclik_drake.cli import main
        from cclik_drake.run_record import RunRecord

        with tempfile.TemporaryDirectory(prefix="cclik_bench_") as folder:
            npz = Path(folder) / "RUN.npz"
            args = ["retarget", job["clip_path"], "--end", f"{job['end']:g}", "--method",
                    job["method"], "--no-progress"]
            quiet, errors = io.StringIO(), io.StringIO()
            before = time.perf_counter()
            with contextlib.redirect_stdout(quiet), contextlib.redirect_stderr(errors):
                code = main([*args, "--out", str(npz)])
            in_process = time.perf_counter() - before
            if code != 0:
                last = (errors.getvalue().strip().splitlines() or ["?"])[-1]
                raise RuntimeError(f"retarget exited with {code}: {last}")
            record = RunRecord.load(npz)
            simulated = float(record.t[-1] - record.t[0])
            shell = [_wall([*_cli_command(), *args, "--out", str(Path(folder) / f"s{i}.npz")])
                     for i in range(2)]
        out.update(status="ok", simulated_s=simulated, in_process_s=in_process,
                   in_process_rtf=simulated / in_process, shell_s=shell,
                   shell_rtf=[simulated / w for w in shell],
                   command=" ".join(["cclik-drake", *args, "--out", "X.npz"]),
                   wall_time_s=time.perf_counter() - started, load_average=_load_average())
    except Exception as exc:  # noqa: BLE001
        return _failure(out, exc, started)
    return out


def _run_startup(job: dict[str, Any]) -> dict[str, Any]:
    """Interpreter start-up and import times (median of 3 subprocesses each) [s]."""
    out = {key: job[key] for key in _RESULT_KEYS}
    started = time.perf_counter()
    try:
        python = [sys.executable]
        probes = {
            "python_s": [*python, "-c", "pass"],
            "import_cli_s": [*python, "-c", "import cclik_drake.cli"],
            "import_retarget_s": [*python, "-c",
                                  "import cclik_drake.cli.retarget, cclik_drake.runner"],
            "help_s": [*_cli_command(), "--help"],
        }
        times = {key: float(np.median([_wall(argv) for _ in range(3)]))
                 for key, argv in probes.items()}
        out.update(status="ok", startup=times, top_imports=_top_imports(),
                   wall_time_s=time.perf_counter() - started, load_average=_load_average())
    except Exception as exc:  # noqa: BLE001
        return _failure(out, exc, started)
    return out


def _top_imports(count: int = 6) -> list[list[Any]]:
    """Where ``retarget``'s import time goes: top-level packages by summed self time [s].

    From ``python -X importtime`` (stderr lines ``import time: self | cumulative | name``),
    every module's own time added to its top-level package.
    """
    import subprocess

    done = subprocess.run([sys.executable, "-X", "importtime", "-c",
                           "import cclik_drake.cli.retarget, cclik_drake.runner"],
                          capture_output=True, text=True, check=False)
    totals: dict[str, float] = {}
    for line in done.stderr.splitlines():
        parts = line.split("|")
        if len(parts) != 3 or not parts[0].startswith("import time:"):
            continue
        own = parts[0].removeprefix("import time:").strip()
        if not own.isdigit():
            continue  # the header
        top = parts[2].strip().split(".")[0]
        totals[top] = totals.get(top, 0.0) + 1e-6 * int(own)
    ranked = sorted(totals.items(), key=lambda kv: -kv[1])[:count]
    return [[name, seconds] for name, seconds in ranked]


def _run_batch(batch: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Run jobs one after the other in one worker (timings share the machine's state)."""
    shared: dict[str, Any] = {}
    return [_run_job(job, shared) for job in batch]


# ------------------------------------------------------------------ jobs

def _main_jobs(options: BenchOptions, clips: Sequence[Path]) -> list[list[dict[str, Any]]]:
    """One batch per clip and task set, run one after the other in one worker: every
    method, Drake's bare loop right after ``drake_diffik`` (or after the last method),
    then the servo-simulating runs (kind ``servo``; kept apart so the servo plant cannot
    disturb the timed runs)."""
    servo = set(options.servo_methods) | {default_method()}
    batches = []
    for clip in clips:
        relative = clip.relative_to(options.motions).as_posix()
        for tasks in options.tasks:
            common = {"clip": relative, "clip_path": str(clip), "tasks": tasks,
                      "duration": options.duration, "duration_cap": options.duration}
            batch = [{"kind": "main", "key": _run_key(relative, method, tasks),
                      "method": method, **common} for method in options.methods]
            if options.bare_loop:
                bare = {"kind": "bare", "key": _run_key(relative, BARE_METHOD, tasks),
                        "method": BARE_METHOD, **common}
                at = next((i + 1 for i, job in enumerate(batch)
                           if job["method"] == _DRAKE_DIFFIK), len(batch))
                batch.insert(at, bare)
            batch += [{"kind": "servo", "key": _run_key(relative, method, tasks) + "|servo",
                       "method": method, "servo": True, **common}
                      for method in options.methods if method in servo]
            batches.append(batch)
    return batches


def _retarget_jobs(options: BenchOptions, clips: Sequence[Path]) -> list[dict[str, Any]]:
    """The start-up probe and, per speed method, ``retarget`` on the longest clip's 20 s."""
    if not clips:
        return []
    longest = max(clips, key=_clip_duration)
    end = RETARGET_CLIP_SECONDS if options.duration is None else min(RETARGET_CLIP_SECONDS,
                                                                      options.duration)
    relative = longest.relative_to(options.motions).as_posix()
    common = {"clip": relative, "clip_path": str(longest), "tasks": 8, "duration": None,
              "duration_cap": options.duration, "end": end}
    methods = [m for m in dict.fromkeys((default_method(), *SPEED_METHODS))
               if m in options.methods]
    jobs = [{"kind": "startup", "key": "startup", "method": "-", **common}]
    jobs += [{"kind": "retarget", "key": f"retarget|{m}", "method": m, **common}
             for m in methods]
    return jobs


def _clip_duration(path: Path) -> float:
    """Duration of a clip [s] (0 when it cannot be read: it then fails in its own runs)."""
    from cclik_drake.motion.reading import read_motion

    try:
        return float(read_motion(path).duration)
    except Exception:  # noqa: BLE001 - a broken clip is reported by its benchmark runs
        return 0.0


def _sphere_ring(count: int) -> list[dict[str, Any]]:
    """``count`` small spheres on a ring around the robot (within the arms' reach)."""
    spheres = []
    for i in range(count):
        angle = 2.0 * math.pi * i / max(count, 1)
        radius = 0.55 if i % 2 == 0 else 0.7
        z = 1.15 if i % 2 == 0 else 0.85
        spheres.append({"name": f"cost_sphere_{i}", "shape": "sphere", "size": [0.05],
                        "position": [radius * math.cos(angle), radius * math.sin(angle), z],
                        "rpy": [0.0, 0.0, 0.0]})
    return spheres


def _cost_clip(clips: Sequence[Path], motions: Path) -> tuple[str, str]:
    """The clip of the cost study: the boxing clip if present (the paper's), else the first."""
    for clip in clips:
        if "punch_strike" in clip.name:
            return clip.relative_to(motions).as_posix(), str(clip)
    if clips:
        return clips[0].relative_to(motions).as_posix(), str(clips[0])
    return "default", "default"


def _cost_jobs(options: BenchOptions, clips: Sequence[Path]) -> list[dict[str, Any]]:
    relative, path = _cost_clip(clips, options.motions)
    duration = _COST_SLICE_S if options.duration is None else min(_COST_SLICE_S,
                                                                   options.duration)
    jobs = []
    for method in (m for m in COST_METHODS if m in options.methods):
        for count in COST_PAIR_OBSTACLES:
            jobs.append({"kind": "cost_pairs", "key": f"cost_pairs|{method}|{count}",
                         "clip": relative, "clip_path": path, "method": method, "tasks": 8,
                         "duration": duration, "duration_cap": options.duration,
                         "start": _COST_SLICE_START_S,
                         "obstacles": _sphere_ring(count), "obstacles_added": count})
        for names in COST_TASK_SETS:
            jobs.append({"kind": "cost_tasks", "key": f"cost_tasks|{method}|{len(names)}",
                         "clip": relative, "clip_path": path, "method": method,
                         "tasks": len(names), "task_names": list(names),
                         "duration": duration, "duration_cap": options.duration,
                         "start": _COST_SLICE_START_S})
    return jobs
