"""Atomic file output: write to a temporary file beside the target, then rename."""

from __future__ import annotations

import contextlib
import io
import math
import os
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from cclik_drake.exceptions import OutputFileError

__all__ = ["atomic_output_path", "atomic_write_bytes", "atomic_write_npz", "atomic_write_text",
           "atomic_write_with", "check_output_path", "json_safe", "write_npz"]


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (JSON has no inf/NaN) and
    numpy scalars made Python numbers, through dicts, lists and tuples."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return json_safe(value.item())
    return value


def _reason(error: OSError) -> str:
    return error.strerror or str(error) or type(error).__name__


def check_output_path(path: str | os.PathLike[str]) -> Path:
    """Fail early, before any work, when ``path`` cannot become an output file.

    Returns:
        ``path`` as a Path.

    Raises:
        OutputFileError: ``path`` is a folder, or the nearest existing ancestor of its
            folder is not a folder (the folders that do not exist yet are created when
            the file is written).
    """
    target = Path(path)
    if target.is_dir():
        raise OutputFileError(target, "is a folder; expected a file name")
    for ancestor in target.parents:
        if ancestor.exists():
            if not ancestor.is_dir():
                raise OutputFileError(target, f"cannot create it: {ancestor} is not a folder")
            break
    return target


@contextlib.contextmanager
def atomic_output_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``path`` on success.

    On any exception (``KeyboardInterrupt`` included) the temporary file is removed and
    ``path`` is left untouched (an older file there survives whole), so a reader never
    sees a partially written file.

    Args:
        path: Final destination.
        suffix: Suffix for the temporary file (some writers, e.g. ``numpy.savez``, append
            their own extension unless the name already ends with it).

    Raises:
        OutputFileError: The folder cannot be created, the target is a folder, or writing
            or renaming fails with an ``OSError`` (one line naming the file).
    """
    target = check_output_path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix or ".tmp",
                                        dir=target.parent)
    except OSError as error:
        raise OutputFileError(target, f"cannot write here: {_reason(error)}") from error
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        try:
            yield tmp
        except OutputFileError:
            raise
        except OSError as error:
            raise OutputFileError(target, f"writing failed: {_reason(error)}") from error
        try:
            if tmp.exists():
                # mkstemp creates 0600 files; give the result the usual umask-based mode.
                umask = os.umask(0)
                os.umask(umask)
                os.chmod(tmp, 0o666 & ~umask)
            os.replace(tmp, target)
        except OSError as error:
            raise OutputFileError(target, f"cannot replace it: {_reason(error)}") from error
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_output_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_with(path: str | os.PathLike[str], writer: Callable[[Path], None],
                      suffix: str = "") -> None:
    """Call ``writer(tmp_path)`` and atomically move the result onto ``path``."""
    with atomic_output_path(path, suffix=suffix) as tmp:
        writer(tmp)


# Sample size and saving below which an ``.npz`` member is stored, not deflated.
_NPZ_SAMPLE_BYTES = 1 << 16
_NPZ_MIN_SAVING = 0.2


def _deflates(data: bytes) -> bool:
    """Whether deflating ``data`` saves at least ``_NPZ_MIN_SAVING`` of its size, judged
    on a sample from its middle (fast zlib level 1)."""
    if len(data) <= _NPZ_SAMPLE_BYTES:
        sample = data
    else:
        start = (len(data) - _NPZ_SAMPLE_BYTES) // 2
        sample = data[start:start + _NPZ_SAMPLE_BYTES]
    return len(zlib.compress(sample, 1)) <= (1.0 - _NPZ_MIN_SAVING) * len(sample)


def write_npz(path: str | os.PathLike[str], arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` as an ``.npz`` archive (not atomically; see
    :func:`atomic_write_npz`), which ``numpy.load`` reads as it reads
    ``numpy.savez_compressed``'s: each array is deflated when that saves at least a fifth
    of its size (names, weights, counters, constant columns) and stored as is otherwise
    (joint angles, positions and distances, which deflate by about a tenth at several
    times the cost of the rest of the write)."""
    with zipfile.ZipFile(path, "w", allowZip64=True) as archive:
        for key, value in arrays.items():
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.asanyarray(value), allow_pickle=False)
            data = buffer.getvalue()
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = (zipfile.ZIP_DEFLATED if _deflates(data)
                                  else zipfile.ZIP_STORED)
            archive.writestr(info, data)


def atomic_write_npz(path: str | os.PathLike[str], arrays: dict[str, np.ndarray]) -> None:
    """:func:`write_npz` to ``path`` atomically (a temporary file, then a rename)."""
    atomic_write_with(path, lambda tmp: write_npz(tmp, arrays), suffix=".npz")
