"""The benchmark report's figures (RMS per method, cost growth)."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cclik_drake.bench.common import (
    _DPI,
    BENCH_TASK_SETS,
    _methods_in,
    _ok,
    _pooled_rms,
)
from cclik_drake.formatting import new_figure, save_png

_log = logging.getLogger("cclik_drake.benchmark")


# ------------------------------------------------------------------ figures

def _new_figure(width: float, height: float):
    return new_figure(width, height, _DPI)


def _save(fig, path: Path) -> Path:
    return save_png(fig, path, _DPI)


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
