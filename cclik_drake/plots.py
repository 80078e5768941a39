"""Paper-style plots of ``RUN.npz`` records (minimum distance, joint limits, deviation, RMS).

The figures imitate the paper's: minimum distance between collision segments per frame
with penetration clamped at -2.5 cm (Figs 5-7), a joint angle against its limits
(Fig 4), and the RMS deviation of the task trajectories per method (Figs 10-11).

Figures are built as :class:`matplotlib.figure.Figure` objects with the Agg canvas, never
through ``pyplot``, so no global state is touched and no display is needed. Every file
is written atomically (temporary file, then rename).
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from cclik_drake.exceptions import ConfigError
from cclik_drake.formatting import new_figure, save_png
from cclik_drake.run_record import RunRecord
from cclik_drake.run_summary import summarize

__all__ = [
    "MIN_DISTANCE_OVERALL",
    "PRISMATIC_JOINTS",
    "plot_joint_with_limits",
    "plot_min_distance",
    "plot_rms_by_method",
    "plot_task_deviation",
    "write_run_plots",
]

_log = logging.getLogger(__name__)

PRISMATIC_JOINTS = ("torso_x", "torso_y", "torso_z")
"""Joints of the model measured in metres (all others in radians)."""

MIN_DISTANCE_OVERALL = "all pairs"
"""Pseudo pair name in :func:`plot_min_distance`: the minimum over every checked pair."""

_DPI = 120
_CM = 100.0  # metres -> centimetres for axis labels


def _new_figure(width: float, height: float) -> Figure:
    return new_figure(width, height, _DPI)


def _save(fig: Figure, out_png: str | os.PathLike[str]) -> Path:
    """Write ``fig`` to ``out_png`` atomically and return the path."""
    target = save_png(fig, out_png, _DPI)
    _log.info("wrote %s", target)
    return target


def _colors(n: int) -> list[str]:
    cycle = ["C0", "C3", "C2", "C1", "C4", "C5", "C6", "C7", "C8", "C9"]
    return [cycle[i % len(cycle)] for i in range(n)]


def _as_records(records: Mapping[str, RunRecord] | RunRecord) -> dict[str, RunRecord]:
    if isinstance(records, RunRecord):
        return {records.method or "run": records}
    out = dict(records)
    if not out:
        raise ConfigError("no run records to plot")
    return out


def _pair_series(record: RunRecord, pair: str, measured: bool) -> np.ndarray | None:
    """Per-frame distance [m] of one pair (or of the overall minimum), or None if absent."""
    d = record.pair_distance_measured if measured else record.pair_distance
    if d is None or d.shape[1] == 0:
        return None
    if pair == MIN_DISTANCE_OVERALL:
        return np.min(d, axis=1)
    hits = np.flatnonzero(record.pair_names == pair)
    if hits.size == 0:
        return None
    return d[:, hits[0]]


def closest_pairs(records: Mapping[str, RunRecord], count: int = 2) -> list[str]:
    """The ``count`` pairs with the smallest signed distance over all records and frames.

    Args:
        records: Label -> run.
        count: How many pairs to return.

    Returns:
        Pair names, closest first (fewer if fewer pairs were checked).
    """
    best: dict[str, float] = {}
    for record in records.values():
        if record.pair_distance.shape[1] == 0:
            continue
        mins = np.min(record.pair_distance, axis=0)
        for name, value in zip(record.pair_names.tolist(), mins.tolist(), strict=True):
            best[name] = min(best.get(name, math.inf), value)
    return [name for name, _ in sorted(best.items(), key=lambda kv: kv[1])[:count]]


def plot_min_distance(
    records: Mapping[str, RunRecord] | RunRecord,
    out_png: str | os.PathLike[str],
    *,
    pairs: Sequence[str] | None = None,
    clamp: float = -0.025,
) -> Path:
    """Plot the signed distance per frame of chosen pairs, several runs overlaid (Figs 5-7).

    One panel per pair; each panel overlays every run (solid: commanded pose, dotted:
    measured pose of servo runs). Penetration below ``clamp`` is clamped, as in the
    paper; the zero line is dashed.

    Args:
        records: Label -> run (e.g. ``{"clik (no constraints)": a, "hybrid": b}``).
        out_png: Output file.
        pairs: Pair names to show; :data:`MIN_DISTANCE_OVERALL` selects the minimum over
            all pairs. Default: the overall minimum plus the two closest pairs.
        clamp: Lowest distance shown [m]; deeper penetration is drawn at this value.

    Returns:
        The written path.

    Raises:
        ConfigError: A requested pair is checked in none of the runs.
    """
    runs = _as_records(records)
    known = sorted({name for r in runs.values() for name in r.pair_names.tolist()})
    if pairs is None:
        chosen = [MIN_DISTANCE_OVERALL, *closest_pairs(runs, 2)]
    else:
        chosen = list(pairs)
        for pair in chosen:
            if pair != MIN_DISTANCE_OVERALL and pair not in known:
                shown = ", ".join(known[:10]) + (" ..." if len(known) > 10 else "")
                raise ConfigError(f"pair {pair!r} is not checked in any run; valid: "
                                  f"{MIN_DISTANCE_OVERALL!r}, {shown}")
    if not chosen:
        chosen = [MIN_DISTANCE_OVERALL]
    fig = _new_figure(9.0, 2.6 * len(chosen) + 0.6)
    axes = fig.subplots(len(chosen), 1, sharex=True, squeeze=False)[:, 0]
    colors = _colors(len(runs))
    for ax, pair in zip(axes, chosen, strict=True):
        plotted = False
        for color, (label, record) in zip(colors, runs.items(), strict=True):
            for measured, style in ((False, "-"), (True, ":")):
                d = _pair_series(record, pair, measured)
                if d is None:
                    continue
                name = f"{label} (measured)" if measured else label
                shown = np.where(np.isfinite(d), np.maximum(d, clamp), np.nan)
                ax.plot(record.t, _CM * shown, style, color=color,
                        linewidth=1.2, label=name)
                plotted = True
        ax.axhline(0.0, color="k", linestyle="--", linewidth=0.9)
        ax.axhline(_CM * clamp, color="0.6", linestyle=":", linewidth=0.8)
        ax.set_ylabel("distance [cm]")
        title = "minimum over all pairs" if pair == MIN_DISTANCE_OVERALL else pair
        ax.set_title(title, fontsize=9)
        ax.grid(True, alpha=0.3)
        if plotted:
            ax.legend(fontsize=7, loc="upper right")
        else:
            ax.text(0.5, 0.5, "no pairs checked", ha="center", va="center",
                    transform=ax.transAxes)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"Minimum signed distance (penetration clamped at {_CM * clamp:.1f} cm)")
    return _save(fig, out_png)


def closest_to_limit_joint(records: Mapping[str, RunRecord]) -> str:
    """Name of the joint that comes closest to (or goes furthest beyond) one of its limits.

    Joints without finite limits are skipped; when no record carries limits, the joint
    with the largest range of motion is returned.

    Raises:
        ConfigError: The records have no joints.
    """
    best_name, best_margin = "", math.inf
    widest_name, widest = "", -math.inf
    for record in records.values():
        names = record.joint_names.tolist()
        if record.q.shape[1] == 0:
            continue
        span = np.ptp(record.q, axis=0)
        k = int(np.argmax(span))
        if span[k] > widest:
            widest_name, widest = names[k], float(span[k])
        if record.q_lower is None or record.q_upper is None:
            continue
        margin = np.minimum(record.q - record.q_lower, record.q_upper - record.q).min(axis=0)
        margin = np.where(np.isfinite(record.q_lower) & np.isfinite(record.q_upper),
                          margin, np.inf)
        k = int(np.argmin(margin))
        if margin[k] < best_margin:
            best_name, best_margin = names[k], float(margin[k])
    if best_name:
        return best_name
    if widest_name:
        return widest_name
    raise ConfigError("the records have no joints to plot")


def plot_joint_with_limits(
    records: Mapping[str, RunRecord] | RunRecord,
    joint_name: str | None,
    out_png: str | os.PathLike[str],
) -> Path:
    """Plot one joint's angle against time with its limits dashed, one panel per run (Fig 4).

    Args:
        records: Label -> run.
        joint_name: Joint to show; ``None`` picks the one closest to a limit
            (:func:`closest_to_limit_joint`).
        out_png: Output file.

    Returns:
        The written path.

    Raises:
        ConfigError: ``joint_name`` is in none of the runs.
    """
    runs = _as_records(records)
    if joint_name is None:
        joint_name = closest_to_limit_joint(runs)
    present = {label: r for label, r in runs.items() if joint_name in r.joint_names.tolist()}
    if not present:
        valid = sorted({n for r in runs.values() for n in r.joint_names.tolist()})
        raise ConfigError(f"joint {joint_name!r} is in none of the runs; valid: "
                          + ", ".join(valid))
    # Prismatic joints in metres, revolute ones in degrees.
    scale, unit = (1.0, "m") if joint_name in PRISMATIC_JOINTS else (180.0 / math.pi, "deg")
    fig = _new_figure(4.2 * len(present) + 0.6, 3.6)
    axes = fig.subplots(1, len(present), sharey=True, squeeze=False)[0]
    for ax, color, (label, record) in zip(axes, _colors(len(present)), present.items(),
                                          strict=True):
        j = record.joint_names.tolist().index(joint_name)
        ax.plot(record.t, scale * record.q[:, j], "-", color=color, label="commanded")
        if record.q_measured is not None:
            ax.plot(record.t, scale * record.q_measured[:, j], ":", color=color,
                    label="measured")
        if record.q_lower is not None and record.q_upper is not None:
            for limit in (record.q_lower[j], record.q_upper[j]):
                if np.isfinite(limit):  # unbounded joints (torso_x/y/yaw) have none to draw
                    ax.axhline(scale * limit, color="k", linestyle="--", linewidth=0.9)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[0].set_ylabel(f"{joint_name} [{unit}]")
    fig.suptitle(f"Joint {joint_name} and its limits (dashed)")
    return _save(fig, out_png)


def plot_task_deviation(record: RunRecord, out_png: str | os.PathLike[str]) -> Path:
    """Plot the deviation ``|x - x_ref|`` of every task descriptor against time.

    Args:
        record: The run.
        out_png: Output file.

    Returns:
        The written path.
    """
    dev = np.linalg.norm(record.x - record.x_ref, axis=-1)  # (N, nt) [m]
    fig = _new_figure(9.0, 4.0)
    ax = fig.subplots()
    for k, (name, color) in enumerate(zip(record.task_names.tolist(),
                                          _colors(dev.shape[1]), strict=True)):
        ax.plot(record.t, _CM * dev[:, k], color=color, linewidth=1.1, label=name)
    if dev.shape[1] == 0:
        ax.text(0.5, 0.5, "no task descriptors", ha="center", va="center",
                transform=ax.transAxes)
    else:
        ax.legend(fontsize=7, ncol=4, loc="upper right")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("deviation |x - x_ref| [cm]")
    ax.set_title(f"Task deviation ({record.method})")
    ax.grid(True, alpha=0.3)
    return _save(fig, out_png)


def plot_rms_by_method(
    rms: Mapping[str, float],
    out_png: str | os.PathLike[str],
    title: str = "RMS deviation of task trajectories",
) -> Path:
    """Bar chart of the RMS task deviation per method (Figs 10-11).

    Args:
        rms: Method label -> RMS deviation [m].
        out_png: Output file.
        title: Figure title (e.g. ``"8 task descriptors (over-constrained)"``).

    Returns:
        The written path.

    Raises:
        ConfigError: ``rms`` is empty.
    """
    if not rms:
        raise ConfigError("no RMS values to plot")
    labels = list(rms)
    values = np.array([float(rms[k]) for k in labels]) * _CM
    fig = _new_figure(max(6.0, 1.3 * len(labels) + 1.5), 3.8)
    ax = fig.subplots()
    bars = ax.bar(np.arange(len(labels)), values, color=_colors(len(labels)), width=0.6)
    ax.bar_label(bars, labels=[f"{v:.2f}" for v in values], fontsize=8, padding=2)
    ax.set_xticks(np.arange(len(labels)), labels, rotation=15 if len(labels) > 3 else 0,
                  fontsize=8)
    ax.set_ylabel("RMS deviation [cm]")
    ax.set_title(title, fontsize=10)
    finite = values[np.isfinite(values)]
    ax.set_ylim(0.0, 1.15 * float(finite.max()) if finite.size and finite.max() > 0 else 1.0)
    ax.grid(True, axis="y", alpha=0.3)
    return _save(fig, out_png)


def _slug(label: str) -> str:
    slug = re.sub(r"[^A-Za-z0-9]+", "_", label).strip("_").lower()
    return slug or "run"


def write_run_plots(
    records: Mapping[str, RunRecord] | RunRecord,
    out_dir: str | os.PathLike[str],
) -> list[Path]:
    """Write every plot for one or several runs into ``out_dir``.

    Files: ``min_distance.png``, ``joint_limits.png``, ``task_deviation_<label>.png`` per
    run and ``rms_by_method.png``.

    Args:
        records: Label -> run, or a single run.
        out_dir: Output folder (created if missing).

    Returns:
        The written paths.
    """
    runs = _as_records(records)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [plot_min_distance(runs, out / "min_distance.png")]
    if any(r.q.shape[1] > 0 for r in runs.values()):
        written.append(plot_joint_with_limits(runs, None, out / "joint_limits.png"))
    used: set[str] = set()
    for label, record in runs.items():
        slug = _slug(label)
        while slug in used:
            slug += "_"
        used.add(slug)
        written.append(plot_task_deviation(record, out / f"task_deviation_{slug}.png"))
    ntasks = {r.task_names.shape[0] for r in runs.values()}
    suffix = f" ({ntasks.pop()} task descriptors)" if len(ntasks) == 1 else ""
    rms = {label: summarize(r).rms_deviation for label, r in runs.items()}
    written.append(plot_rms_by_method(rms, out / "rms_by_method.png",
                                      f"RMS deviation from the reference{suffix}"))
    return written
