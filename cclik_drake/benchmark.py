"""The evaluation benchmark: every clip x method x task set, in parallel (``cclik-drake bench``).

Reproduces the paper's comparisons on real clips (penetration per method, RMS deviation
of the task trajectories for 8 and 4 descriptors, Figs 10-11) and benchmarks the
constrained CLIK against Drake's own differential IK (method ``drake_diffik``). Each run
is one :func:`cclik_drake.runner.run_scenario` in a worker process; its numbers are
:func:`cclik_drake.metrics.run_metrics` plus the controller's fallback count. A cost
study times the controller step against the number of checked pairs (obstacle spheres
added) and of task descriptors.

``results.json`` is rewritten atomically after every finished batch (the runs of a clip
and task set, which a worker returns together), so an interrupted benchmark keeps what it
finished and ``resume=True`` skips it. ``REPORT.md`` and the figures are written at the
end (also after an interruption).

This module runs the benchmark and keeps ``results.json``; the jobs, the report and the
grading of its targets are in :mod:`cclik_drake.bench`.
"""

from __future__ import annotations

import concurrent.futures
import json
import logging
import multiprocessing
import os
import platform
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cclik_drake.atomic_io import atomic_write_text, json_safe
from cclik_drake.bench.common import (
    _RESULT_KEYS,
    _RESULTS_NAME,
    ANALYSIS_FILE,
    BARE_METHOD,
    BENCH_METHODS,
    BENCH_TASK_SETS,
    COST_METHODS,
    COST_PAIR_OBSTACLES,
    COST_TASK_SETS,
    RESULTS_FORMAT,
    RETARGET_CLIP_SECONDS,
    SERVO_METHODS,
    SPEED_METHODS,
    BenchOptions,
    BenchResult,
    bench_methods,
    default_method,
    discover_clips,
)
from cclik_drake.bench.jobs import (
    _cost_jobs,
    _init_worker,
    _main_jobs,
    _retarget_jobs,
    _run_batch,
)
from cclik_drake.bench.report import write_report
from cclik_drake.bench.targets import (
    TARGET_BARE_RATIO,
    TARGET_MIN_CLEARANCE_M,
    TARGET_RMS_WIN_SHARE,
    TARGET_RTF_IN_PROCESS,
    TARGET_RTF_SHELL,
    TARGET_STEP_MEDIAN_S,
    TARGET_STEP_P99_S,
)
from cclik_drake.exceptions import ConfigError

__all__ = [
    "ANALYSIS_FILE",
    "BARE_METHOD",
    "BENCH_METHODS",
    "BENCH_TASK_SETS",
    "COST_METHODS",
    "COST_PAIR_OBSTACLES",
    "COST_TASK_SETS",
    "RESULTS_FORMAT",
    "RETARGET_CLIP_SECONDS",
    "SERVO_METHODS",
    "SPEED_METHODS",
    "TARGET_BARE_RATIO",
    "TARGET_MIN_CLEARANCE_M",
    "TARGET_RMS_WIN_SHARE",
    "TARGET_RTF_IN_PROCESS",
    "TARGET_RTF_SHELL",
    "TARGET_STEP_MEDIAN_S",
    "TARGET_STEP_P99_S",
    "BenchOptions",
    "BenchResult",
    "bench_methods",
    "default_method",
    "discover_clips",
    "run_benchmark",
    "write_report",
]

_log = logging.getLogger("cclik_drake.benchmark")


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


def _write_results(path: Path, data: dict[str, Any],
                   cache: dict[int, tuple[dict, str]] | None = None) -> None:
    """``data`` as JSON into ``path``, atomically. With ``cache`` (id -> (run, its JSON)),
    each run of ``data["runs"]`` is serialised only the first time it is written: the
    file grows to about 0.6 MB, whose whole dump took the driver 55 ms at every write,
    CPU the timed workers then lost (the 4 ms steps of a preempted worker)."""
    if cache is None:
        text = json.dumps(json_safe(data), indent=1, allow_nan=False)
        atomic_write_text(path, text + "\n")
        return
    runs = data.get("runs", [])
    parts = []
    for run in runs:
        entry = cache.get(id(run))
        if entry is None or entry[0] is not run:
            entry = cache[id(run)] = (run, json.dumps(json_safe(run), indent=1,
                                                      allow_nan=False))
        parts.append(entry[1])
    live = {id(run) for run in runs}
    for key in [key for key in cache if key not in live]:
        del cache[key]
    head = json.dumps(json_safe({k: v for k, v in data.items() if k != "runs"}), indent=1,
                      allow_nan=False)[:-1].rstrip()
    separator = ",\n" if head != "{" else "\n"
    atomic_write_text(path, head + separator + ' "runs": [\n' + ",\n".join(parts)
                      + "\n ]\n}\n")


# ------------------------------------------------------------------ running

def _execute(batches: list[list[dict[str, Any]]], workers: int,
             on_done: Callable[[list[dict]], None], progress: bool) -> bool:
    """Run ``batches`` in a spawn-context process pool; ``on_done`` gets each finished
    batch's results (together: a worker returns them together).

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
            on_done(results)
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

    serialised: dict[int, tuple[dict, str]] = {}

    def on_done(results: list[dict[str, Any]]) -> None:
        keys = {result["key"] for result in results}
        data["runs"] = [r for r in data["runs"] if r["key"] not in keys] + list(results)
        _write_results(results_path, data, serialised)  # once per batch
        for result in results:
            if result["status"] != "ok":
                _log.warning("run %s failed: %s", result["key"], result.get("error", ""))

    interrupted = _execute(pending, options.workers, on_done, options.progress)
    data["interrupted"] = interrupted
    _write_results(results_path, data)
    report, figures = write_report(data, options.out)
    return BenchResult(results_path=results_path, report_path=report, figures=figures,
                       runs=list(data["runs"]), interrupted=interrupted)
