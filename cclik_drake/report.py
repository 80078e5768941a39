"""A Markdown + PNG report of one ``RUN.npz`` (``cclik-drake report``).

The report shows what the paper shows for a run: the minimum distance per frame, over
all checked pairs and for the closest pairs (Figs 5-7, penetration clamped at -2.5 cm),
the joint closest to a limit and every joint against its limits (Fig 4), the deviation
of each task descriptor over time, and a table of the headline numbers
(:func:`cclik_drake.metrics.run_metrics`). Every file is written atomically.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cclik_drake.atomic_io import atomic_output_path, atomic_write_text
from cclik_drake.formatting import cm, ms
from cclik_drake.metrics import pair_statistics, run_metrics
from cclik_drake.motion.cleanup import cleanup_notices
from cclik_drake.plots import (
    PRISMATIC_JOINTS,
    plot_joint_with_limits,
    plot_min_distance,
    plot_task_deviation,
)
from cclik_drake.run_record import RunRecord

__all__ = [
    "RunReport",
    "default_report_dir",
    "md_cell",
    "plot_all_joints",
    "write_run_report",
]

_log = logging.getLogger(__name__)

_REPORT_NAME = "REPORT.md"
_CLOSEST_PAIRS_SHOWN = 6


class RunReport(NamedTuple):
    """What :func:`write_run_report` wrote.

    Attributes:
        markdown: The Markdown file.
        figures: The PNG files, in the order they appear in the report.
        metrics: The numbers of the summary table (:func:`run_metrics`).
    """

    markdown: Path
    figures: list[Path]
    metrics: dict[str, Any]


def default_report_dir(run_path: str | os.PathLike[str]) -> Path:
    """``<folder of RUN.npz>/<stem>_report``."""
    path = Path(run_path)
    return path.parent / f"{path.stem}_report"


def plot_all_joints(record: RunRecord, out_png: str | os.PathLike[str]) -> Path:
    """Small multiples of every joint against time with its limits dashed (Fig 4, all).

    Args:
        record: The run.
        out_png: Output file.

    Returns:
        The written path.
    """
    names = record.joint_names.tolist()
    count = max(len(names), 1)
    cols = min(4, count)
    rows = math.ceil(count / cols)
    fig = Figure(figsize=(3.0 * cols, 1.9 * rows + 0.5), dpi=90, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True, squeeze=False)).ravel()
    for j, ax in enumerate(axes):
        if j >= len(names):
            ax.set_visible(False)
            continue
        prismatic = names[j] in PRISMATIC_JOINTS
        scale, unit = (1.0, "m") if prismatic else (180.0 / math.pi, "deg")
        ax.plot(record.t, scale * record.q[:, j], color="C0", linewidth=1.0)
        if record.q_measured is not None:
            ax.plot(record.t, scale * record.q_measured[:, j], ":", color="C1", linewidth=1.0)
        if record.q_lower is not None and record.q_upper is not None:
            for limit in (record.q_lower[j], record.q_upper[j]):
                if np.isfinite(limit):
                    ax.axhline(scale * limit, color="k", linestyle="--", linewidth=0.8)
        ax.set_title(f"{names[j]} [{unit}]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
    fig.suptitle("Joint positions and their limits (dashed)", fontsize=10)
    target = Path(out_png)
    with atomic_output_path(target, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    return target


def md_cell(text: str) -> str:
    """``text`` as inline code safe inside a Markdown table cell (pipes escaped)."""
    return "`" + str(text).replace("|", "\\|") + "`"


def _cm(value: float | None, digits: int = 2) -> str:
    return cm(value, digits, missing="n/a")


def _ms(value: float | None) -> str:
    return ms(value, missing="n/a")


def _markdown(record: RunRecord, source: str, metrics: dict[str, Any],
              pairs: list[dict[str, Any]], figures: dict[str, str]) -> str:
    m = metrics
    lines = [
        f"# Run report: {Path(record.motion_path).name} ({record.method})",
        "",
        f"- run file: `{source}`",
        f"- method: `{record.method}`; task descriptors ({len(record.task_names)}): "
        + ", ".join(record.task_names.tolist()),
        f"- motion: `{record.motion_path}`",
        f"- model: `{record.model_path}`",
        f"- {m['frames']} frames over {m['duration_s']:.2f} s; "
        f"{len(record.pair_names)} checked pairs",
    ]
    lines += [f"- {line}" for line in cleanup_notices(record.params)]
    lines += [
        "",
        "## Summary",
        "",
        "| metric | value |",
        "|---|---|",
        f"| frames with penetration (commanded pose) | {m['penetrating_frames']} "
        f"({m['penetrating_percent']:.1f} %) |",
        f"| minimum signed distance | {_cm(m['min_distance_m'])} cm "
        f"({md_cell(m['min_distance_pair'])} at t = "
        f"{(m['min_distance_time_s'] or math.nan):.2f} s) |",
    ]
    if m["measured"] is not None:
        lines.append(f"| frames with penetration (measured pose) | "
                     f"{m['measured']['penetrating_frames']} "
                     f"({m['measured']['penetrating_percent']:.1f} %), min "
                     f"{_cm(m['measured']['min_distance_m'])} cm |")
    violations = m["joint_limit_violations"]
    lines += [
        f"| RMS task deviation (all descriptors) | {_cm(m['rms_deviation_m'])} cm |",
        f"| largest deviation of a descriptor | {_cm(m['max_deviation_m'])} cm |",
        "| frames beyond a joint limit | "
        + ("not recorded" if violations is None else
           f"{violations} (max {m['max_limit_violation_rad']:.3g} rad)") + " |",
        f"| steps with a last-resort joint clamp | "
        f"{'n/a' if m['clamp_steps'] is None else m['clamp_steps']} |",
        f"| peak joint speed | {m['peak_qdot_rad_s']:.2f} rad/s "
        f"({md_cell(m['peak_qdot_joint'])}) |",
        f"| RMS joint acceleration (smoothness) | {m['rms_qddot_rad_s2']:.1f} rad/s² |",
        f"| controller step time, median / p99 | {_ms(m['step_time_median_s'])} / "
        f"{_ms(m['step_time_p99_s'])} ms |",
        "| real-time factor (simulated / controller time) | "
        + ("n/a" if m["real_time_factor"] is None else f"{m['real_time_factor']:.1f}") + " |",
        "",
        "### RMS deviation per descriptor",
        "",
        "| descriptor | RMS deviation [cm] |",
        "|---|---|",
    ]
    lines += [f"| {name} | {_cm(value)} |" for name, value in m["rms_deviation_by_task_m"].items()]
    lines += [
        "",
        f"### Closest pairs (of {len(record.pair_names)})",
        "",
        "| pair | min distance [cm] | at t [s] | frames penetrating |",
        "|---|---|---|---|",
    ]
    lines += [f"| {md_cell(p['pair'])} | {_cm(p['min_distance_m'])} | "
              f"{p['min_distance_time_s']:.2f} | {p['penetrating_frames']} |" for p in pairs]
    lines += ["", "## Figures", ""]
    captions = {
        "min_distance": "Minimum signed distance per frame, over all pairs and for the two "
                        "closest pairs (paper Figs 5-7; penetration clamped at -2.5 cm).",
        "joint_limits": "The joint that comes closest to a limit (paper Fig 4).",
        "all_joints": "Every joint against its limits.",
        "task_deviation": "Deviation |x - x_ref| of every task descriptor.",
    }
    for key, name in figures.items():
        lines += [f"![{key}]({name})", "", captions[key], ""]
    return "\n".join(lines)


def write_run_report(run_path: str | os.PathLike[str],
                     out_dir: str | os.PathLike[str] | None = None) -> RunReport:
    """Write ``REPORT.md`` and its figures for one ``RUN.npz``.

    Args:
        run_path: The ``RUN.npz`` file.
        out_dir: Output folder; default :func:`default_report_dir` (created if missing).

    Returns:
        The written files and the metrics.

    Raises:
        InputFileError: ``run_path`` is not a valid ``RUN.npz`` (from
            :meth:`RunRecord.load`).
    """
    record = RunRecord.load(run_path)
    out = Path(out_dir) if out_dir is not None else default_report_dir(run_path)
    out.mkdir(parents=True, exist_ok=True)
    metrics = run_metrics(record)
    pairs = pair_statistics(record, _CLOSEST_PAIRS_SHOWN)
    label = record.method or "run"
    figures: dict[str, Path] = {}
    figures["min_distance"] = plot_min_distance({label: record}, out / "min_distance.png")
    if record.q.shape[1] > 0:
        figures["joint_limits"] = plot_joint_with_limits({label: record}, None,
                                                         out / "joint_limits.png")
        figures["all_joints"] = plot_all_joints(record, out / "all_joints.png")
    figures["task_deviation"] = plot_task_deviation(record, out / "task_deviation.png")
    text = _markdown(record, str(run_path), metrics, pairs,
                     {key: path.name for key, path in figures.items()})
    markdown = out / _REPORT_NAME
    atomic_write_text(markdown, text + "\n")
    _log.info("wrote %s", markdown)
    return RunReport(markdown=markdown, figures=list(figures.values()), metrics=metrics)
