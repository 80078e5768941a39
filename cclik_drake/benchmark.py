"""The evaluation benchmark: every clip x method x task set, in parallel (``cclik-drake bench``).

Reproduces the paper's comparisons on real clips (penetration per method, RMS deviation
of the task trajectories for 8 and 4 descriptors, Figs 10-11) and benchmarks the
constrained CLIK against Drake's own differential IK (method ``drake_diffik``). Each run
is one :func:`cclik_drake.runner.run_scenario` in a worker process; its numbers are
:func:`cclik_drake.metrics.run_metrics` plus the controller's fallback count. A cost
study times the controller step against the number of checked pairs (obstacle spheres
added) and of task descriptors.

``results.json`` is rewritten atomically after every finished run, so an interrupted
benchmark keeps what it finished and ``resume=True`` skips it. ``REPORT.md`` and the
figures are written at the end (also after an interruption).
"""

from __future__ import annotations

import concurrent.futures
import fnmatch
import json
import logging
import math
import multiprocessing
import os
import platform
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cclik_drake.atomic_io import atomic_output_path, atomic_write_text, json_safe
from cclik_drake.exceptions import ConfigError
from cclik_drake.metrics import CHATTER_SPEED

__all__ = [
    "BENCH_METHODS",
    "BENCH_TASK_SETS",
    "COST_PAIR_OBSTACLES",
    "COST_TASK_SETS",
    "BenchOptions",
    "BenchResult",
    "discover_clips",
    "run_benchmark",
    "write_report",
]

_log = logging.getLogger(__name__)

BENCH_METHODS: tuple[str, ...] = ("clik", "gradient_projection", "weighting",
                                  "virtual_surface", "hybrid", "constrained_qp",
                                  "drake_diffik")
"""Methods of the benchmark, in table order (those this version has: :func:`bench_methods`)."""

BARE_METHOD = "drake_bare"
"""Method label of Drake's bare loop (:mod:`cclik_drake.drake_bare_loop`) in results.json."""

SERVO_METHODS: tuple[str, ...] = ("constrained_qp", "hybrid")
"""Methods run with the simulated servos (``--servo``): the default step and the paper's."""

SPEED_METHODS: tuple[str, ...] = ("constrained_qp", "hybrid")
"""Methods held to the speed targets, and timed in the retarget study."""

RETARGET_CLIP_SECONDS = 20.0
"""Length of the clip slice of the retarget study [s] (``retarget CLIP --end 20``)."""

BENCH_TASK_SETS: tuple[int, ...] = (8, 4)

#: Hand-written analysis of the targets in the output folder, linked from REPORT.md.
ANALYSIS_FILE = "ANALYSIS.md"
"""Task sets: over-constrained (8 descriptors) and under-constrained (4)."""

COST_PAIR_OBSTACLES: tuple[int, ...] = (0, 2, 4, 8, 16)
"""Obstacle spheres added for the step-time-vs-pairs study."""

COST_TASK_SETS: tuple[tuple[str, ...], ...] = (
    ("left_wrist", "right_wrist"),
    ("waist", "neck", "left_wrist", "right_wrist"),
    ("waist", "neck", "left_elbow", "right_elbow", "left_wrist", "right_wrist"),
    ("waist", "neck", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
     "left_wrist", "right_wrist"),
)
"""Descriptor sets (2, 4, 6, 8) of the step-time-vs-tasks study."""

COST_METHODS: tuple[str, ...] = ("clik", "hybrid", "constrained_qp", "drake_diffik")
"""Methods timed in the cost study (those among the benchmark's methods)."""

RESULTS_FORMAT = "cclik_drake.bench/1"
_RESULTS_NAME = "results.json"
_REPORT_NAME = "REPORT.md"
# Job fields copied into its result record.
_RESULT_KEYS = ("kind", "key", "clip", "method", "tasks", "duration", "duration_cap")
# Pairs closer than this are "near" (the influence distance of the weighting) [m].
_NEAR_DISTANCE_M = 0.15
_COST_SLICE_S = 3.0  # clip slice of every cost-study run [s]
_COST_SLICE_START_S = 2.0
_DPI = 100
_DRAKE_DIFFIK = "drake_diffik"


@dataclass
class BenchOptions:
    """What :func:`run_benchmark` runs and where it writes."""

    # Folder of motion clips (.bvh and DeepMimic .txt; character files are skipped).
    motions: Path
    # Output folder (results.json, REPORT.md, PNG figures).
    out: Path
    # Worker processes.
    workers: int = 2
    # Methods (subset of BENCH_METHODS or any valid method name); None: bench_methods().
    methods: tuple[str, ...] | None = None
    # Task set sizes (8 and/or 4).
    tasks: tuple[int, ...] = BENCH_TASK_SETS
    # Glob on the clip's path relative to `motions` (or its file name); None: all.
    clips: str | None = None
    # Cap on the simulated time per clip [s]; None: the whole clip.
    duration: float | None = None
    # Skip runs already finished in an existing results.json (same duration cap).
    resume: bool = False
    # Run the step-time study (pairs and task descriptors).
    cost_growth: bool = True
    # Run the retarget study: in-process and shell wall clock of ``retarget`` on a 20 s
    # slice, and the interpreter start-up and import times.
    retarget_timing: bool = True
    # Time Drake's bare loop on every clip and task set (next to the methods' runs).
    bare_loop: bool = True
    # Methods whose runs also simulate the servos (those among ``methods``).
    servo_methods: tuple[str, ...] = SERVO_METHODS
    # Show a progress bar on stderr.
    progress: bool = True
    # The command line, recorded at the top of REPORT.md.
    command: str = ""
    # Scenario settings "dotted.path=value" applied to every run (``--set``; see
    # cclik_drake.scenario.apply_setting), e.g. for an ablation; empty: defaults.
    settings: tuple[str, ...] = ()

    def validate(self) -> None:
        """Raise ConfigError for impossible options."""
        from cclik_drake.controller_config import ALL_METHOD_NAMES

        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.methods is None:
            self.methods = bench_methods()
        unknown = [m for m in self.methods if m not in ALL_METHOD_NAMES]
        if unknown or not self.methods:
            raise ConfigError(f"unknown method(s) {unknown}; choose from "
                              f"{', '.join(ALL_METHOD_NAMES)}")
        unknown = [m for m in self.servo_methods if m not in BENCH_METHODS + ALL_METHOD_NAMES]
        if unknown:
            raise ConfigError(f"unknown --servo-methods {unknown}; choose from "
                              f"{', '.join(ALL_METHOD_NAMES)}")
        bad = [t for t in self.tasks if t not in BENCH_TASK_SETS]
        if bad or not self.tasks:
            raise ConfigError(f"--tasks must be among {BENCH_TASK_SETS}, got {list(self.tasks)}")
        if self.duration is not None and not (math.isfinite(self.duration)
                                              and self.duration > 0):
            raise ConfigError(f"--duration must be > 0 seconds, got {self.duration}")
        from cclik_drake.scenario import Scenario, apply_setting

        probe = Scenario()
        for setting in self.settings:
            apply_setting(probe, setting)
        probe.clik.validate()
        if not Path(self.motions).is_dir():
            raise ConfigError(f"motions folder not found: {self.motions} (pass --motions DIR "
                              "or set CCLIK_MOTIONS_DIR)")


@dataclass
class BenchResult:
    """What :func:`run_benchmark` did.

    Attributes:
        results_path: ``results.json``.
        report_path: ``REPORT.md`` (None if nothing finished).
        figures: PNG files written.
        runs: Every run record (finished, failed and resumed).
        interrupted: Whether Ctrl-C stopped the benchmark.
    """

    results_path: Path
    report_path: Path | None
    figures: list[Path] = field(default_factory=list)
    runs: list[dict[str, Any]] = field(default_factory=list)
    interrupted: bool = False

    @property
    def failed(self) -> list[dict[str, Any]]:
        """The runs that failed."""
        return [r for r in self.runs if r["status"] != "ok"]


# ------------------------------------------------------------------ discovery

def bench_methods() -> tuple[str, ...]:
    """:data:`BENCH_METHODS` that this version of the package has, in table order."""
    from cclik_drake.controller_config import ALL_METHOD_NAMES

    return tuple(m for m in BENCH_METHODS if m in ALL_METHOD_NAMES)


def default_method() -> str:
    """The method ``retarget``, ``demo`` and scenarios use when none is named."""
    from cclik_drake.scenario import Scenario

    return Scenario().clik.method.name


def _is_character_file(path: Path) -> bool:
    return "character" in path.stem.lower()


def discover_clips(motions: str | os.PathLike[str], pattern: str | None = None) -> list[Path]:
    """The clips of a folder: ``*.bvh`` and DeepMimic ``*.txt``, recursively, sorted.

    Args:
        motions: Folder to search.
        pattern: Optional glob matched against the path relative to ``motions`` and
            against the file name (``"cmu/*"``, ``"*punch*"``).

    Returns:
        Clip paths (DeepMimic character files excluded).
    """
    root = Path(motions)
    clips = []
    for path in sorted(root.rglob("*")):
        if not path.is_file() or path.suffix.lower() not in (".bvh", ".txt"):
            continue
        if path.suffix.lower() == ".txt" and _is_character_file(path):
            continue
        relative = path.relative_to(root).as_posix()
        if pattern and not (fnmatch.fnmatch(relative, pattern)
                            or fnmatch.fnmatch(path.name, pattern)):
            continue
        clips.append(path)
    return clips


def _run_key(clip: str, method: str, tasks: int) -> str:
    return f"{clip}|{method}|{tasks}"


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
    from cclik_drake.model import Obstacle
    from cclik_drake.scenario import Scenario, apply_setting

    scenario = Scenario()
    scenario.motion = job["clip_path"]
    scenario.clik.method.name = job["method"]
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
    from cclik_drake.model import load_robot_model, resolve_model_path
    from cclik_drake.runner import make_scenario_reference

    _, robot = load_robot_model(model_path=resolve_model_path(scenario.model),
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


# ------------------------------------------------------------------ results file

def _software_versions() -> dict[str, str]:
    import matplotlib
    import pydrake

    try:
        from importlib.metadata import version

        drake = version("drake")
    except Exception:  # noqa: BLE001 - a source build has no distribution metadata
        drake = getattr(pydrake, "__version__", "unknown")
    try:
        from importlib.metadata import version as _version

        ours = _version("cclik_drake")
    except Exception:  # noqa: BLE001
        ours = "unknown"
    return {"drake": drake, "numpy": np.__version__, "python": platform.python_version(),
            "matplotlib": matplotlib.__version__, "cclik_drake": ours}


def _default_configs() -> dict[str, Any]:
    """The controller defaults every run used (methods are run at their defaults)."""
    import dataclasses

    from cclik_drake.controller_config import ConstrainedClikConfig

    return dataclasses.asdict(ConstrainedClikConfig())


def _machine_info() -> dict[str, Any]:
    info: dict[str, Any] = {"platform": platform.platform(), "machine": platform.machine(),
                            "processor": platform.processor(), "cpu_count": os.cpu_count()}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return info


def _load_results(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: cannot resume from an unreadable results file ({exc})") \
            from None
    if not isinstance(data, dict) or data.get("format") != RESULTS_FORMAT:
        raise ConfigError(f"{path}: not a {RESULTS_FORMAT} results file; cannot resume")
    return data


def _write_results(path: Path, data: dict[str, Any]) -> None:
    text = json.dumps(json_safe(data), indent=1, allow_nan=False)
    atomic_write_text(path, text + "\n")


# ------------------------------------------------------------------ running

def _execute(batches: list[list[dict[str, Any]]], workers: int,
             on_done: Callable[[dict], None], progress: bool) -> bool:
    """Run ``batches`` in a spawn-context process pool; ``on_done`` gets each result.

    The jobs of a batch run one after the other in one worker process.

    Returns:
        True if interrupted by Ctrl-C.
    """
    from tqdm import tqdm

    if not batches:
        return False
    bar = tqdm(total=sum(len(b) for b in batches), unit="run", desc="bench", disable=not progress,
               dynamic_ncols=True, file=sys.stderr)
    context = multiprocessing.get_context("spawn")
    executor = concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                                      initializer=_init_worker)
    futures = {executor.submit(_run_batch, batch): batch for batch in batches}
    interrupted = False
    previous_term = None
    if threading.current_thread() is threading.main_thread():
        # A plain `kill` is handled like Ctrl-C: finished runs kept, workers stopped.
        previous_term = signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
    try:
        for future in concurrent.futures.as_completed(futures):
            batch = futures[future]
            try:
                results = future.result()
            except Exception as exc:  # noqa: BLE001 - e.g. a worker process died
                results = []
                for job in batch:
                    result = {key: job[key] for key in _RESULT_KEYS}
                    result.update(status="failed",
                                  error=f"{type(exc).__name__}: {exc}"[:500])
                    results.append(result)
            for result in results:
                on_done(result)
            bar.set_postfix_str(f"{Path(batch[0]['clip']).name} {batch[0]['tasks']}"[:40])
            bar.update(len(batch))
    except KeyboardInterrupt:
        interrupted = True
        _stop_workers(executor)
    finally:
        if previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)
        bar.close()
        executor.shutdown(wait=True, cancel_futures=not interrupted)
    return interrupted


def _raise_keyboard_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _stop_workers(executor: concurrent.futures.ProcessPoolExecutor) -> None:
    """Terminate this executor's worker processes (after Ctrl-C).

    Python < 3.14 has no public way to stop running workers (3.14 adds
    ``terminate_workers``), so the executor's own process table is used. Futures are not
    cancelled: with dead workers the pool marks them broken itself (cancelling them first
    trips a CPython 3.11 bug in the pool's management thread).
    """
    terminate = getattr(executor, "terminate_workers", None)
    if terminate is not None:
        terminate()
        return
    for process in list((getattr(executor, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()


def run_benchmark(options: BenchOptions) -> BenchResult:
    """Run the benchmark and write ``results.json``, ``REPORT.md`` and the figures.

    Args:
        options: What to run (validated here).

    Returns:
        What was written; failed runs are in ``result.failed``.

    Raises:
        ConfigError: Invalid options, no clip found, or an unreadable results file to
            resume from.
    """
    options.motions = Path(options.motions)
    options.out = Path(options.out)
    options.validate()
    clips = discover_clips(options.motions, options.clips)
    if not clips:
        what = f" matching {options.clips!r}" if options.clips else ""
        raise ConfigError(f"no .bvh or DeepMimic .txt clips{what} in {options.motions}")
    options.out.mkdir(parents=True, exist_ok=True)
    results_path = options.out / _RESULTS_NAME

    previous = _load_results(results_path) if options.resume else None
    done: dict[str, dict[str, Any]] = {}
    if previous is not None:
        cap = previous.get("options", {}).get("duration")
        settings = list(previous.get("options", {}).get("settings", []))
        if settings != list(options.settings):
            raise ConfigError(f"{results_path} was written with --set {settings or '(none)'}; "
                              "resume with the same settings or choose another --out")
        if cap != options.duration:
            raise ConfigError(f"{results_path} was written with --duration "
                              f"{'(none)' if cap is None else cap}; resume with the same "
                              "duration cap or choose another --out")
        for run in previous.get("runs", []):
            if run.get("status") == "ok" and run.get("duration_cap") == options.duration:
                done[run["key"]] = run

    data: dict[str, Any] = {
        "format": RESULTS_FORMAT,
        "command": options.command,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "software": _software_versions(),
        "machine": _machine_info(),
        "options": {"motions": str(options.motions), "workers": options.workers,
                    "methods": list(options.methods), "tasks": list(options.tasks),
                    "clips": options.clips, "duration": options.duration,
                    "cost_growth": options.cost_growth, "settings": list(options.settings),
                    "retarget_timing": options.retarget_timing,
                    "bare_loop": options.bare_loop,
                    "servo_methods": [m for m in options.methods
                                      if m in set(options.servo_methods) | {default_method()}]},
        "default_method": default_method(),
        "clips": [clip.relative_to(options.motions).as_posix() for clip in clips],
        "defaults": _default_configs(),
        "runs": list(done.values()),
    }
    batches = _main_jobs(options, clips)
    if options.cost_growth:
        batches += [[job] for job in _cost_jobs(options, clips)]
    if options.retarget_timing:
        batches += [[job] for job in _retarget_jobs(options, clips)]
    for job in (job for batch in batches for job in batch):
        job["settings"] = list(options.settings)
    pending = [[job for job in batch if job["key"] not in done] for batch in batches]
    pending = [batch for batch in pending if batch]
    total = sum(len(batch) for batch in batches)
    skipped = total - sum(len(batch) for batch in pending)
    if skipped:
        _log.info("resume: %d of %d runs already in %s", skipped, total, results_path)
    _write_results(results_path, data)

    def on_done(result: dict[str, Any]) -> None:
        data["runs"] = [r for r in data["runs"] if r["key"] != result["key"]] + [result]
        _write_results(results_path, data)
        if result["status"] != "ok":
            _log.warning("run %s failed: %s", result["key"], result.get("error", ""))

    interrupted = _execute(pending, options.workers, on_done, options.progress)
    data["interrupted"] = interrupted
    _write_results(results_path, data)
    report, figures = write_report(data, options.out)
    return BenchResult(results_path=results_path, report_path=report, figures=figures,
                       runs=list(data["runs"]), interrupted=interrupted)


# ------------------------------------------------------------------ aggregation

def _ok(runs: Iterable[dict[str, Any]], kind: str = "main") -> list[dict[str, Any]]:
    return [r for r in runs if r.get("kind") == kind and r.get("status") == "ok"]


def _pooled_rms(runs: Sequence[dict[str, Any]], task: str | None = None) -> float | None:
    """RMS over all frames of several runs: sqrt(sum N_i rms_i^2 / sum N_i) [m]."""
    num, den = 0.0, 0
    for run in runs:
        m = run["metrics"]
        value = m["rms_deviation_m"] if task is None else m["rms_deviation_by_task_m"].get(task)
        if value is None:
            continue
        num += m["frames"] * value ** 2
        den += m["frames"]
    return math.sqrt(num / den) if den else None


def _cm(x: float | None, digits: int = 2) -> str:
    return "–" if x is None else f"{100.0 * x:.{digits}f}"


def _ms(x: float | None) -> str:
    return "–" if x is None else f"{1e3 * x:.3f}"


def _methods_in(data: Mapping[str, Any], runs: Sequence[dict[str, Any]]) -> list[str]:
    order = list(data.get("options", {}).get("methods", BENCH_METHODS))
    extra = sorted({r["method"] for r in runs} - set(order))
    return [m for m in order + extra if any(r["method"] == m for r in runs)]


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def _index(runs: Sequence[dict[str, Any]]) -> dict[tuple[str, str, int], dict[str, Any]]:
    return {(r["clip"], r["method"], int(r["tasks"])): r for r in runs}


# ------------------------------------------------------------------ figures

def _new_figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    with atomic_output_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=_DPI)
    return path


def _plot_rms_figures(data: Mapping[str, Any], out: Path) -> list[Path]:
    from cclik_drake.plots import plot_rms_by_method

    runs = _ok(data["runs"])
    written = []
    titles = {8: "8 task descriptors (over-constrained), all clips pooled",
              4: "4 task descriptors (under-constrained), all clips pooled"}
    for tasks in BENCH_TASK_SETS:
        subset = [r for r in runs if int(r["tasks"]) == tasks]
        rms = {}
        for method in _methods_in(data, subset):
            value = _pooled_rms([r for r in subset if r["method"] == method])
            if value is not None:
                rms[method] = value
        if rms:
            written.append(plot_rms_by_method(rms, out / f"rms_by_method_{tasks}.png",
                                              f"RMS deviation from the reference: "
                                              f"{titles[tasks]}"))
    return written


def _cost_series(data: Mapping[str, Any], kind: str, x_key: str) -> dict[str, list[tuple]]:
    """Method -> sorted (x, step median [s], step p99 [s], mean near pairs) of a study."""
    series: dict[str, list[tuple]] = {}
    for run in _ok(data["runs"], kind):
        m = run["metrics"]
        series.setdefault(run["method"], []).append(
            (run[x_key], m["step_time_median_s"], m["step_time_p99_s"],
             run.get("mean_near_pairs")))
    return {k: sorted(v) for k, v in series.items()}


def _plot_cost_growth(data: Mapping[str, Any], out: Path) -> Path | None:
    pairs = _cost_series(data, "cost_pairs", "num_pairs")
    tasks = _cost_series(data, "cost_tasks", "num_task_descriptors")
    if not pairs and not tasks:
        return None
    fig = _new_figure(10.0, 3.8)
    axes = fig.subplots(1, 2)
    for ax, series, label in ((axes[0], pairs, "checked collision pairs"),
                              (axes[1], tasks, "task descriptors")):
        for color, (method, points) in zip(("C0", "C3", "C2", "C1"), series.items(),
                                           strict=False):
            x = [p[0] for p in points]
            ax.plot(x, [1e3 * p[1] for p in points], "o-", color=color, label=method)
        ax.set_xlabel(label)
        ax.set_ylabel("median controller step time [ms]")
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Cost growth of one controller step")
    return _save(fig, out / "cost_growth.png")


def _growth_sentence(series: Mapping[str, list[tuple]], what: str) -> list[str]:
    """Per method: the linear fit of the median step time, and how well it fits."""
    lines = []
    for method, points in series.items():
        x = np.array([p[0] for p in points], dtype=float)
        y = np.array([p[1] for p in points], dtype=float)
        if x.size < 2 or np.ptp(x) == 0:
            continue
        slope, intercept = np.polyfit(x, y, 1)
        residual = y - (slope * x + intercept)
        total = float(np.sum((y - y.mean()) ** 2))
        r2 = 1.0 - float(np.sum(residual ** 2)) / total if total > 0 else 1.0
        ratio = y[-1] / y[0] if y[0] > 0 else math.nan
        lines.append(f"`{method}` {1e3 * y[0]:.3f} → {1e3 * y[-1]:.3f} ms "
                     f"(×{ratio:.2f} for ×{x[-1] / x[0]:.1f} {what}s), "
                     f"{_order_words(slope, intercept, r2, x)}")
    return lines


def _order_words(slope: float, intercept: float, r2: float, x: np.ndarray) -> str:
    """Describe a linear fit ``t = intercept + slope * x`` [s] in words."""
    share = slope * x.max() / (intercept + slope * x.max()) if slope > 0 else 0.0
    if r2 < 0.6 or slope <= 0 or share < 0.1:
        return (f"no clear growth (fit slope {1e6 * slope:.1f} µs, R² = {r2:.2f}): the "
                "fixed per-step cost dominates and the motion-dependent cost varies more")
    return (f"linear growth, {1e6 * slope:.1f} µs each on top of {1e3 * intercept:.3f} ms "
            f"(R² = {r2:.2f}; O(n))")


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
    default = data.get("default_method") or "constrained_qp"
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
    default = data.get("default_method") or "constrained_qp"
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
              "- penetration is judged on the commanded pose by the same SceneGraph signed "
              "distances for every method (and on the simulated robot for the methods run "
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
    if failed:
        lines += ["## Failed runs", ""]
        lines += [f"- `{r['key']}`: {r.get('error', '')}" for r in failed] + [""]
    report = out / _REPORT_NAME
    atomic_write_text(report, "\n".join(lines))
    return report, figures
