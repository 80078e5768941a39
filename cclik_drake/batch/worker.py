"""One clip of a batch, in a worker process (local pool or Ray task).

:func:`retarget_clip` never raises: it returns a small result dict (status, headline
numbers, wall time, a one-line error), so a failing clip never stops the batch. Every
file it writes is atomic, so an interrupted or killed worker leaves at most a hidden
temporary file, which the driver sweeps (:func:`sweep_temporaries`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import re
import socket
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

__all__ = ["RUN_SUFFIX", "failure", "one_line_error", "retarget_clip", "sweep_temporaries"]

RUN_SUFFIX = ".npz"
"""Suffix of a clip's RUN.npz under the output folder (``DIR/<stem>.npz``)."""

# atomic_io's temporary names: ".<target name>.<random><suffix>" beside the target.
_TEMP_NAME = re.compile(r"^\.(?P<target>.+\.(?:npz|csv|json|md))\.[A-Za-z0-9_]+(?:\.npz|\.tmp)$")


def one_line_error(exc: BaseException) -> str:
    """A one-line message: the project's own errors as they are, others with their type."""
    from cclik_drake.exceptions import CclikError

    text = str(exc) if isinstance(exc, CclikError) else \
        " ".join(line.strip() for line in traceback.format_exception_only(type(exc), exc))
    text = " ".join(text.split())
    return text[:500] if text else type(exc).__name__


def failure(key: str, error: str, wall_time_s: float = 0.0) -> dict[str, Any]:
    """The result of a clip that failed outside :func:`retarget_clip` (a dead worker)."""
    return {"key": key, "status": "failed", "error": error, "wall_time_s": wall_time_s}


def _quiet() -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("drake").setLevel(logging.ERROR)


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _numbers(record) -> dict[str, Any]:
    from cclik_drake.run_summary import summarize

    s = summarize(record)
    return {"frames": int(s.frames), "duration_s": float(s.duration),
            "penetrating_frames": int(s.penetrating_frames),
            "min_clearance_m": _finite(s.min_distance),
            "min_clearance_pair": s.min_distance_pair or None,
            "rms_deviation_m": _finite(s.rms_deviation)}


def _write_outputs(run, stem: Path, exports: list[str]) -> list[Path]:
    from cclik_drake.batch.exports import write_exports

    out = Path(f"{stem}{RUN_SUFFIX}")
    run.record.save(out)
    return [out, *write_exports(run.record, run.handles.clik_robot, stem, exports)]


def retarget_clip(job: dict[str, Any]) -> dict[str, Any]:
    """Retarget one clip and write (or, with ``job["gather"]``, return) its outputs.

    Args:
        job: ``key`` (manifest key), ``path`` (motion file), ``scenario`` (the batch's
            :class:`~cclik_drake.scenario.Scenario`; its motion is replaced), ``stem``
            (absolute output path without suffix), ``exports`` (formats), ``gather``
            (return the files' bytes instead of writing them) and, with ``gather``,
            ``payload``: ``{file name: bytes}`` of the clip (and its DeepMimic
            character), for nodes that do not share the input folder.

    Returns:
        ``key``, ``status`` (``done``/``failed``), the headline numbers, ``wall_time_s``,
        ``host``, ``pid``; ``error`` when failed; ``files`` (suffix -> bytes) when
        gathered.
    """
    _quiet()
    started = time.perf_counter()
    result: dict[str, Any] = {"key": job["key"], "host": socket.gethostname(),
                              "pid": os.getpid()}
    try:
        from cclik_drake.runner import run_scenario

        with tempfile.TemporaryDirectory(prefix="cclik-batch-") as scratch:
            scenario = dataclasses.replace(job["scenario"])
            scenario.motion = str(job["path"])
            payload = job.get("payload") or {}
            if payload:
                for name, data in payload.items():
                    (Path(scratch) / name).write_bytes(data)
                scenario.motion = str(Path(scratch) / Path(job["path"]).name)
            run = run_scenario(scenario, motion_label=str(job["path"]))
            result.update(_numbers(run.record))
            if job.get("gather"):
                stem = Path(scratch) / "out" / "clip"
                files = _write_outputs(run, stem, list(job.get("exports", ())))
                result["files"] = {p.name[len(stem.name):]: p.read_bytes() for p in files}
            else:
                _write_outputs(run, Path(job["stem"]), list(job.get("exports", ())))
            del run
        result["status"] = "done"
    except Exception as exc:  # noqa: BLE001 - a failing clip is recorded, never fatal
        error = one_line_error(exc)
        if job.get("payload"):  # name the clip, not its copy in the task's scratch folder
            error = re.sub(r"\S*/cclik-batch-[^/\s]+/", str(Path(job["path"]).parent) + "/",
                           error)
        result.update(status="failed", error=error)
    result["wall_time_s"] = time.perf_counter() - started
    return result


def sweep_temporaries(folder: str | os.PathLike[str], names: list[str] | None = None
                      ) -> list[Path]:
    """Remove atomic-write temporaries (``.<name>.<random>.tmp``) left by killed writers.

    Args:
        folder: Where to look (recursively when ``names`` is None).
        names: Only temporaries of these target file names in ``folder`` itself.

    Returns:
        The files removed.
    """
    root = Path(folder)
    if not root.is_dir():
        return []
    candidates = root.glob(".*") if names is not None else root.rglob(".*")
    removed = []
    for path in candidates:
        match = _TEMP_NAME.match(path.name)
        if not match or not path.is_file():
            continue
        if names is not None and match["target"] not in names:
            continue
        try:
            path.unlink()
            removed.append(path)
        except OSError:
            pass
    return removed
