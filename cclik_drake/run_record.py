"""The ``RUN.npz`` results format: one retargeting run, saved, loaded, validated, summarized.

``RUN.npz`` is the stable format other tools read. It is a plain ``numpy`` ``.npz``
archive without object arrays, so ``numpy.load(path, allow_pickle=False)`` opens it.
Keys (``N`` frames, ``nq`` joints, ``nt`` task descriptors, ``np`` checked pairs):

============================  ==============  ===============================================
key                           shape           meaning
============================  ==============  ===============================================
``t``                         (N,)            time of each frame [s], strictly increasing
``q``                         (N, nq)         commanded joint positions [rad], plant order
``joint_names``               (nq,)           joint names, in the same order as ``q``
``task_names``                (nt,)           task descriptor names
``x_ref``                     (N, nt, 3)      (scaled) reference positions in world [m]
``x``                         (N, nt, 3)      achieved task-frame positions from ``q`` [m]
``pair_names``                (np,)           ``"bodyA/geometryA|bodyB/geometryB"``
``pair_distance``             (N, np)         signed distance of each checked pair [m]
``step_time_s``               (N,)            wall time of each CLIK update [s]
``method``                    ()              method name
``model_path``                ()              robot model file
``motion_path``               ()              motion file (or ``"synthetic:default"``)
``params``                    ()              JSON object of every parameter used
``q_measured``                (N, nq)         optional (servo runs): measured positions [rad]
``pair_distance_measured``    (N, np)         optional (servo runs): distances from it [m]
``x_measured``                (N, nt, 3)      optional (servo runs): task positions from it [m]
``q_lower``, ``q_upper``      (nq,)           optional: joint position limits [rad]
``w_diag``                    (N, nq)         optional: diagonal of the weighting matrix W
``clamp_count``               (N,)            optional: clamped steps so far (int)
============================  ==============  ===============================================

Strings are stored as 0-d unicode arrays and name lists as 1-d unicode arrays. The
format may be extended with new optional keys; existing keys are never renamed. Unknown
keys are ignored by :meth:`RunRecord.load`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cclik_drake.atomic_io import atomic_write_npz
from cclik_drake.exceptions import CclikError, InputFileError

__all__ = [
    "OPTIONAL_KEYS",
    "REQUIRED_KEYS",
    "RunRecord",
    "RunRecordError",
    "load_records",
]

_log = logging.getLogger(__name__)

REQUIRED_KEYS: tuple[str, ...] = (
    "t",
    "q",
    "joint_names",
    "task_names",
    "x_ref",
    "x",
    "pair_names",
    "pair_distance",
    "step_time_s",
    "method",
    "model_path",
    "motion_path",
    "params",
)
"""Keys every ``RUN.npz`` holds."""

OPTIONAL_KEYS: tuple[str, ...] = (
    "q_measured",
    "pair_distance_measured",
    "x_measured",
    "q_lower",
    "q_upper",
    "w_diag",
    "clamp_count",
)
"""Keys a ``RUN.npz`` may hold (written only when the field is not ``None``)."""

_NAME_KEYS = ("joint_names", "task_names", "pair_names")
_STRING_KEYS = ("method", "model_path", "motion_path")
_FLOAT_KEYS = ("t", "q", "x_ref", "x", "pair_distance", "step_time_s",
               "q_measured", "pair_distance_measured", "x_measured", "q_lower", "q_upper",
               "w_diag")


class RunRecordError(CclikError, ValueError):
    """An in-memory :class:`RunRecord` is inconsistent (wrong shape, bad value).

    Attributes:
        key: The offending ``RUN.npz`` key.
    """

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        self.message = message
        super().__init__(f"RunRecord [{key}]: {message}")


def _as_names(value: Any) -> np.ndarray:
    """Return ``value`` as a 1-d unicode array (an empty list gives shape (0,))."""
    arr = np.asarray(list(value) if not isinstance(value, np.ndarray) else value)
    if arr.size == 0:
        return np.zeros((0,), dtype="<U1")
    return arr.astype(np.str_)


def _as_float(value: Any) -> np.ndarray:
    return np.asarray(value, dtype=np.float64)


@dataclass(eq=False)
class RunRecord:
    """One retargeting run, as stored in ``RUN.npz`` (see the module docstring for keys).

    Array fields are coerced to ``numpy`` arrays on construction (floats to ``float64``,
    names to unicode arrays); shapes are checked by :meth:`validate`, which :meth:`save`
    calls. Two records compare equal when every field is equal (NaNs compare equal).

    Attributes:
        t: Frame times, shape (N,) [s].
        q: Commanded joint positions, shape (N, nq) [rad], in plant order.
        joint_names: Joint names, shape (nq,).
        task_names: Task descriptor names, shape (nt,).
        x_ref: Scaled reference descriptor positions in world, shape (N, nt, 3) [m].
        x: Achieved task-frame positions computed from ``q``, shape (N, nt, 3) [m].
        pair_names: Checked geometry pairs ``"bodyA/geomA|bodyB/geomB"``, shape (np,).
        pair_distance: Signed distance of every pair, shape (N, np) [m]; negative means
            penetration.
        step_time_s: Wall time of each CLIK update, shape (N,) [s].
        method: Name of the CLIK method used.
        model_path: Robot model file.
        motion_path: Motion file (or a ``"synthetic:..."`` source tag).
        params: Every parameter used (JSON-serialisable).
        q_measured: Optional measured joint positions (servo runs), shape (N, nq) [rad].
        pair_distance_measured: Optional distances at ``q_measured``, shape (N, np) [m].
        x_measured: Optional task positions at ``q_measured``, shape (N, nt, 3) [m].
        q_lower: Optional lower joint limits, shape (nq,) [rad].
        q_upper: Optional upper joint limits, shape (nq,) [rad].
        w_diag: Optional diagonal of the weighting matrix per frame, shape (N, nq).
        clamp_count: Optional cumulative number of controller steps whose q was
            clamped to the joint limits (a step counts once however many joints
            it clamped), shape (N,).
    """

    t: np.ndarray
    q: np.ndarray
    joint_names: np.ndarray
    task_names: np.ndarray
    x_ref: np.ndarray
    x: np.ndarray
    pair_names: np.ndarray
    pair_distance: np.ndarray
    step_time_s: np.ndarray
    method: str
    model_path: str
    motion_path: str
    params: dict[str, Any] = field(default_factory=dict)
    q_measured: np.ndarray | None = None
    pair_distance_measured: np.ndarray | None = None
    x_measured: np.ndarray | None = None
    q_lower: np.ndarray | None = None
    q_upper: np.ndarray | None = None
    w_diag: np.ndarray | None = None
    clamp_count: np.ndarray | None = None

    def __post_init__(self) -> None:
        for key in _NAME_KEYS:
            setattr(self, key, _as_names(getattr(self, key)))
        for key in _FLOAT_KEYS:
            value = getattr(self, key)
            if value is not None:
                setattr(self, key, _as_float(value))
        if self.clamp_count is not None:
            self.clamp_count = np.asarray(self.clamp_count)
        for key in _STRING_KEYS:
            value = getattr(self, key)
            if isinstance(value, os.PathLike):
                setattr(self, key, os.fspath(value))
        self.params = dict(self.params)

    # ------------------------------------------------------------------ sizes
    @property
    def num_frames(self) -> int:
        """Number of frames N."""
        return int(self.t.shape[0]) if self.t.ndim >= 1 else 0

    @property
    def duration(self) -> float:
        """Time from the first to the last frame [s] (0 for a single frame)."""
        return float(self.t[-1] - self.t[0]) if self.num_frames > 1 else 0.0

    # ------------------------------------------------------------- comparison
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RunRecord):
            return NotImplemented
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if a is None or b is None:
                if a is not b:
                    return False
            elif isinstance(a, np.ndarray):
                if not isinstance(b, np.ndarray) or a.shape != b.shape:
                    return False
                if a.dtype.kind == "f" or b.dtype.kind == "f":
                    if not np.array_equal(a, b, equal_nan=True):
                        return False
                elif not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # mutable, array-valued

    # ------------------------------------------------------------- validation
    def validate(self) -> None:
        """Check every shape and the values other tools rely on.

        Raises:
            RunRecordError: Naming the first offending key.
        """
        t = self.t
        if t.ndim != 1 or t.shape[0] < 1:
            raise RunRecordError("t", f"expected shape (N,) with N >= 1, got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise RunRecordError("t", "contains non-finite values")
        if t.shape[0] > 1 and not np.all(np.diff(t) > 0):
            raise RunRecordError("t", "must be strictly increasing")
        n = t.shape[0]
        for key in _NAME_KEYS:
            names = getattr(self, key)
            if names.ndim != 1:
                raise RunRecordError(key, f"expected a 1-d list of names, got shape {names.shape}")
            if names.dtype.kind != "U":
                raise RunRecordError(key, f"expected strings, got dtype {names.dtype}")
        nq = self.joint_names.shape[0]
        nt = self.task_names.shape[0]
        npairs = self.pair_names.shape[0]
        if len(set(self.joint_names.tolist())) != nq:
            raise RunRecordError("joint_names", "names must be unique")
        self._check_shape("q", (n, nq))
        if not np.all(np.isfinite(self.q)):
            bad = np.argwhere(~np.isfinite(self.q))[0]
            raise RunRecordError(
                "q", f"non-finite value at frame {bad[0]}, joint {str(self.joint_names[bad[1]])!r}")
        self._check_shape("x_ref", (n, nt, 3))
        self._check_shape("x", (n, nt, 3))
        self._check_shape("pair_distance", (n, npairs))
        if np.any(np.isnan(self.pair_distance)):
            raise RunRecordError("pair_distance", "contains NaN")
        self._check_shape("step_time_s", (n,))
        if not np.all(np.isfinite(self.step_time_s)) or np.any(self.step_time_s < 0):
            raise RunRecordError("step_time_s", "must be finite and non-negative")
        for key in _STRING_KEYS:
            if not isinstance(getattr(self, key), str):
                raise RunRecordError(key, "expected a string")
        try:
            self._params_json()
        except (TypeError, ValueError) as exc:
            raise RunRecordError("params", f"not JSON-serialisable: {exc}") from exc
        # Optional keys.
        if self.q_measured is not None:
            self._check_shape("q_measured", (n, nq))
        if self.pair_distance_measured is not None:
            self._check_shape("pair_distance_measured", (n, npairs))
        if self.x_measured is not None:
            self._check_shape("x_measured", (n, len(self.task_names), 3))
        if (self.q_lower is None) != (self.q_upper is None):
            missing = "q_upper" if self.q_upper is None else "q_lower"
            raise RunRecordError(missing, "q_lower and q_upper must be given together")
        if self.q_lower is not None and self.q_upper is not None:
            self._check_shape("q_lower", (nq,))
            self._check_shape("q_upper", (nq,))
            if np.any(np.isnan(self.q_lower)) or np.any(np.isnan(self.q_upper)):
                raise RunRecordError("q_lower", "joint limits contain NaN")
            if np.any(self.q_lower > self.q_upper):
                raise RunRecordError("q_lower", "q_lower exceeds q_upper")
        if self.w_diag is not None:
            self._check_shape("w_diag", (n, nq))
        if self.clamp_count is not None:
            self._check_shape("clamp_count", (n,))
            if self.clamp_count.dtype.kind not in "iu":
                raise RunRecordError("clamp_count",
                                     f"expected integers, got dtype {self.clamp_count.dtype}")

    def _check_shape(self, key: str, expected: tuple[int, ...]) -> None:
        shape = getattr(self, key).shape
        if shape != expected:
            raise RunRecordError(key, f"expected shape {expected}, got {shape}")

    def _params_json(self) -> str:
        return json.dumps(self.params, sort_keys=True, default=_json_default, allow_nan=True)

    # ------------------------------------------------------------------- I/O
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Return the ``RUN.npz`` content: key -> array (no object arrays)."""
        out: dict[str, np.ndarray] = {}
        for key in REQUIRED_KEYS + OPTIONAL_KEYS:
            value = getattr(self, key)
            if value is None:
                continue
            if key in _STRING_KEYS:
                out[key] = np.array(value, dtype=np.str_)
            elif key == "params":
                out[key] = np.array(self._params_json(), dtype=np.str_)
            else:
                out[key] = np.asarray(value)
        return out

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Validate and write the record to ``path`` atomically
        (:func:`~cclik_drake.atomic_io.atomic_write_npz`).

        Args:
            path: Destination, normally ``.../RUN.npz``. numpy appends ``.npz`` to names
                that lack it; the file is written exactly at ``path`` regardless.

        Returns:
            The path written.

        Raises:
            RunRecordError: If :meth:`validate` fails (nothing is written).
        """
        self.validate()
        arrays = self.to_arrays()
        target = Path(path)
        atomic_write_npz(target, arrays)
        _log.info("wrote %s (%d frames, method %s)", target, self.num_frames, self.method)
        return target

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> RunRecord:
        """Read and validate a ``RUN.npz`` file.

        Args:
            path: The file to read.

        Returns:
            The record.

        Raises:
            InputFileError: The file is missing or not an ``.npz`` archive, a required key
                is missing, a key holds the wrong kind of data or shape, or ``q`` holds
                non-finite values. ``field`` names the offending key.
        """
        p = Path(path)
        if p.is_dir():
            raise InputFileError(p, "is a directory; expected a RUN.npz file")
        if not p.is_file():
            raise InputFileError(p, "file not found")
        if not zipfile.is_zipfile(p):  # numpy would try (and refuse) to unpickle it
            raise InputFileError(p, "not a .npz archive; expected a RUN.npz written by "
                                 "'cclik-drake retarget'")
        values: dict[str, Any] = {}
        try:
            with np.load(p, allow_pickle=False) as data:
                keys = set(data.files)
                for key in REQUIRED_KEYS:
                    if key not in keys:
                        raise InputFileError(p, f"missing required key {key!r}", field=key)
                for key in REQUIRED_KEYS + OPTIONAL_KEYS:
                    if key not in keys:
                        continue
                    try:
                        values[key] = data[key]
                    except ValueError as exc:  # object arrays need pickle
                        raise InputFileError(p, f"unreadable array ({exc})", field=key) from exc
                unknown = sorted(keys - set(REQUIRED_KEYS) - set(OPTIONAL_KEYS))
                if unknown:
                    _log.debug("%s: ignoring unknown keys %s", p, unknown)
        except InputFileError:
            raise
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise InputFileError(p, f"not a readable .npz archive ({exc})") from exc

        kwargs: dict[str, Any] = {}
        for key, arr in values.items():
            if key in _STRING_KEYS or key == "params":
                if arr.ndim != 0 or arr.dtype.kind != "U":
                    raise InputFileError(p, f"expected a 0-d string, got dtype {arr.dtype} "
                                            f"shape {arr.shape}", field=key)
                kwargs[key] = str(arr[()])
            elif key in _NAME_KEYS:
                if arr.dtype.kind != "U" and arr.size > 0:
                    raise InputFileError(p, f"expected strings, got dtype {arr.dtype}",
                                         field=key)
                kwargs[key] = arr.astype(np.str_) if arr.size else np.zeros((0,), "<U1")
            elif key == "clamp_count":
                if arr.dtype.kind not in "iu":
                    raise InputFileError(p, f"expected integers, got dtype {arr.dtype}",
                                         field=key)
                kwargs[key] = arr
            else:
                if arr.dtype.kind not in "fiub":
                    raise InputFileError(p, f"expected numbers, got dtype {arr.dtype}",
                                         field=key)
                kwargs[key] = arr
        try:
            params = json.loads(kwargs["params"])
        except json.JSONDecodeError as exc:
            raise InputFileError(p, f"params is not valid JSON ({exc.msg})",
                                 field="params") from exc
        if not isinstance(params, dict):
            raise InputFileError(p, "params must be a JSON object", field="params")
        kwargs["params"] = params
        record = cls(**kwargs)
        try:
            record.validate()
        except RunRecordError as exc:
            raise InputFileError(p, exc.message, field=exc.key) from exc
        return record


def _json_default(obj: Any) -> Any:
    """Make numpy scalars/arrays, paths and dataclasses JSON-serialisable."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, set | frozenset | tuple):
        return list(obj)
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")


def load_records(paths: Mapping[str, str | os.PathLike[str]]) -> dict[str, RunRecord]:
    """Load several runs at once, keyed by label (e.g. ``{"hybrid": ".../RUN.npz"}``).

    Args:
        paths: Label -> ``RUN.npz`` path.

    Returns:
        Label -> record, in the same order.

    Raises:
        InputFileError: From :meth:`RunRecord.load`.
    """
    return {label: RunRecord.load(p) for label, p in paths.items()}
