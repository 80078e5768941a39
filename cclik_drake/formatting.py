"""Number formatting for the Markdown reports and the PNG figure helpers shared by
``plots``, ``report`` and the benchmark report (matplotlib is imported on first use)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from cclik_drake.atomic_io import atomic_output_path

if TYPE_CHECKING:  # matplotlib is optional at import time
    from matplotlib.figure import Figure

__all__ = ["cm", "ms", "new_figure", "save_png"]


def cm(value: float | None, digits: int = 2, missing: str = "–") -> str:
    """A length in metres as centimetres with ``digits`` decimals (``missing`` for None)."""
    return missing if value is None else f"{100.0 * value:.{digits}f}"


def ms(value: float | None, missing: str = "–") -> str:
    """A duration in seconds as milliseconds with 3 decimals (``missing`` for None)."""
    return missing if value is None else f"{1e3 * value:.3f}"


def new_figure(width: float, height: float, dpi: float) -> Figure:
    """A matplotlib figure of ``width`` x ``height`` inches on the Agg canvas
    (constrained layout; no pyplot, so no global state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_png(fig: Figure, path: str | os.PathLike[str], dpi: float) -> Path:
    """Write ``fig`` to ``path`` as PNG atomically; returns the path."""
    target = Path(path)
    with atomic_output_path(target, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return target
