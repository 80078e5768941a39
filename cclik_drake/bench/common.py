"""Shared by the benchmark modules: constants, options and result, clip discovery and the
aggregation helpers of the results."""

from __future__ import annotations

import fnmatch
import logging
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cclik_drake.exceptions import ConfigError
from cclik_drake.formatting import cm, ms

_log = logging.getLogger("cclik_drake.benchmark")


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
# controller_config.DRAKE_DIFFIK (not imported here: that module imports pydrake), the
# baseline the bare loop and the speed targets compare with.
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
        from cclik_drake.controller_config import all_method_names

        names = all_method_names()
        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.methods is None:
            self.methods = bench_methods()
        unknown = [m for m in self.methods if m not in names]
        if unknown or not self.methods:
            raise ConfigError(f"unknown method(s) {unknown}; choose from "
                              f"{', '.join(names)}")
        unknown = [m for m in self.servo_methods if m not in BENCH_METHODS + names]
        if unknown:
            raise ConfigError(f"unknown --servo-methods {unknown}; choose from "
                              f"{', '.join(names)}")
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
    from cclik_drake.controller_config import all_method_names

    return tuple(m for m in BENCH_METHODS if m in all_method_names())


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
    return cm(x, digits)


def _ms(x: float | None) -> str:
    return ms(x)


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
