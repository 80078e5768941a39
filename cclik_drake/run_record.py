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
import math
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from cclik_drake.atomic_io import atomic_output_path
from cclik_drake.exceptions import CclikError, InputFileError

__all__ = [
    "DistanceSummary",
    "OPTIONAL_KEYS",
    "REQUIRED_KEYS",
    "RunRecord",
    "RunRecordError",
    "RunSummary",
    "ServoTracking",
    "format_summary",
    "load_records",
    "summarize",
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

# Tolerance above which a joint position counts as outside its limits [rad].
_LIMIT_TOLERANCE = 1e-9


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
        """Validate and write the record to ``path`` atomically (``np.savez_compressed``).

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
        with atomic_output_path(target, suffix=".npz") as tmp:
            np.savez_compressed(tmp, **arrays)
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


# ---------------------------------------------------------------------- summary
class DistanceSummary(NamedTuple):
    """Penetration statistics of one set of pair distances.

    Attributes:
        penetrating_frames: Frames where any pair has a negative signed distance.
        penetrating_percent: The same as a percentage of all frames [%].
        min_distance: Smallest signed distance over all frames and pairs [m] (NaN when
            no pairs are checked).
        min_distance_pair: Name of the pair attaining it (``""`` when no pairs).
        min_distance_time: Time at which it occurs [s] (NaN when no pairs).
    """

    penetrating_frames: int
    penetrating_percent: float
    min_distance: float
    min_distance_pair: str
    min_distance_time: float


class RunSummary(NamedTuple):
    """Headline numbers of one run (see :func:`summarize`).

    Attributes:
        method: Method name of the run.
        frames: Number of frames.
        duration: Time from first to last frame [s].
        penetrating_frames: Frames where any commanded-pose pair distance is negative.
        penetrating_percent: ``penetrating_frames`` as a percentage of ``frames`` [%].
        min_distance: Minimum signed distance over frames and pairs [m] (NaN if no pairs).
        min_distance_pair: Pair attaining ``min_distance`` (``""`` if no pairs).
        min_distance_time: Time of ``min_distance`` [s] (NaN if no pairs).
        rms_deviation_by_task: RMS over frames of ``|x - x_ref|`` per descriptor [m].
        rms_deviation: RMS over frames and descriptors of ``|x - x_ref|`` [m].
        joint_limit_violations: Frames with some joint outside ``[q_lower, q_upper]`` by
            more than 1e-9 rad (``None`` when the record has no limits).
        max_limit_violation: Largest excursion beyond a limit [rad] (0 when none,
            ``None`` without limits).
        peak_qdot: Largest ``|dq/dt|`` from finite differences [rad/s].
        peak_qdot_joint: Joint attaining ``peak_qdot`` (``""`` for a single frame).
        step_time_median: Median CLIK step wall time [s].
        step_time_p99: 99th percentile of the step wall time [s] (linear interpolation).
        real_time_factor: ``duration / sum(step_time_s)`` (>1 is faster than real time;
            ``inf`` when no step time was recorded).
        measured: The penetration numbers of ``pair_distance_measured`` (servo runs), or
            ``None``.
        servo_tracking: Commanded vs measured tracking error (servo runs), or ``None``.
    """

    method: str
    frames: int
    duration: float
    penetrating_frames: int
    penetrating_percent: float
    min_distance: float
    min_distance_pair: str
    min_distance_time: float
    rms_deviation_by_task: dict[str, float]
    rms_deviation: float
    joint_limit_violations: int | None
    max_limit_violation: float | None
    peak_qdot: float
    peak_qdot_joint: str
    step_time_median: float
    step_time_p99: float
    real_time_factor: float
    measured: DistanceSummary | None
    servo_tracking: ServoTracking | None = None


class ServoTracking(NamedTuple):
    """How closely the simulated servos follow the commanded joints.

    Attributes:
        joint_rms: RMS over frames and joints of ``q_measured − q`` [rad].
        joint_max: Largest ``|q_measured − q|`` [rad].
        joint_max_name: Joint attaining ``joint_max``.
        cartesian_rms: RMS over frames and descriptors of ``|x_measured − x|`` [m]
            (NaN without ``x_measured``).
        cartesian_max: Largest ``|x_measured − x|`` [m] (NaN without ``x_measured``).
    """

    joint_rms: float
    joint_max: float
    joint_max_name: str
    cartesian_rms: float
    cartesian_max: float


def _servo_tracking(record: RunRecord) -> ServoTracking | None:
    if record.q_measured is None or record.num_frames == 0 or record.q.shape[1] == 0:
        return None
    err = np.abs(record.q_measured - record.q)  # (N, nq)
    flat = int(np.argmax(err))
    cart_rms = cart_max = math.nan
    if record.x_measured is not None and record.x.size:
        dev = np.linalg.norm(record.x_measured - record.x, axis=-1)  # (N, nt)
        cart_rms = float(np.sqrt(np.mean(dev ** 2)))
        cart_max = float(dev.max())
    return ServoTracking(joint_rms=float(np.sqrt(np.mean(err ** 2))),
                         joint_max=float(err.flat[flat]),
                         joint_max_name=str(record.joint_names[flat % err.shape[1]]),
                         cartesian_rms=cart_rms, cartesian_max=cart_max)


def _distance_summary(t: np.ndarray, d: np.ndarray, pair_names: np.ndarray) -> DistanceSummary:
    n = d.shape[0]
    if d.shape[1] == 0 or n == 0:
        return DistanceSummary(0, 0.0, math.nan, "", math.nan)
    finite = np.where(np.isnan(d), np.inf, d)
    penetrating = int(np.count_nonzero(np.any(finite < 0.0, axis=1)))
    flat = int(np.argmin(finite))
    frame, pair = np.unravel_index(flat, finite.shape)
    return DistanceSummary(
        penetrating_frames=penetrating,
        penetrating_percent=100.0 * penetrating / n,
        min_distance=float(finite[frame, pair]),
        min_distance_pair=str(pair_names[pair]),
        min_distance_time=float(t[frame]),
    )


def summarize(record: RunRecord) -> RunSummary:
    """Compute the headline numbers of a run.

    Args:
        record: The run.

    Returns:
        The summary; see :class:`RunSummary` for each number's definition.
    """
    t = record.t
    n = record.num_frames
    dist = _distance_summary(t, record.pair_distance, record.pair_names)

    # Task deviation e_k(i) = |x_k(i) - x_ref_k(i)|; RMS over frames (and descriptors).
    dev = np.linalg.norm(record.x - record.x_ref, axis=-1)  # (N, nt)
    rms_by_task = {str(name): float(np.sqrt(np.mean(dev[:, k] ** 2)))
                   for k, name in enumerate(record.task_names)}
    rms_all = float(np.sqrt(np.mean(dev ** 2))) if dev.size else math.nan

    violations: int | None = None
    max_violation: float | None = None
    if record.q_lower is not None and record.q_upper is not None:
        excess = np.maximum(record.q_lower - record.q, record.q - record.q_upper)  # (N, nq)
        excess = np.maximum(excess, 0.0)
        violations = int(np.count_nonzero(np.any(excess > _LIMIT_TOLERANCE, axis=1)))
        max_violation = float(excess.max()) if excess.size else 0.0

    peak_qdot, peak_joint = 0.0, ""
    if n > 1 and record.q.shape[1] > 0:
        qdot = np.abs(np.diff(record.q, axis=0) / np.diff(t)[:, None])
        flat = int(np.argmax(qdot))
        peak_qdot = float(qdot.flat[flat])
        peak_joint = str(record.joint_names[flat % qdot.shape[1]])

    steps = record.step_time_s
    total = float(np.sum(steps))
    duration = record.duration
    rtf = duration / total if total > 0 else math.inf

    measured = None
    if record.pair_distance_measured is not None:
        measured = _distance_summary(t, record.pair_distance_measured, record.pair_names)

    return RunSummary(
        method=record.method,
        frames=n,
        duration=duration,
        penetrating_frames=dist.penetrating_frames,
        penetrating_percent=dist.penetrating_percent,
        min_distance=dist.min_distance,
        min_distance_pair=dist.min_distance_pair,
        min_distance_time=dist.min_distance_time,
        rms_deviation_by_task=rms_by_task,
        rms_deviation=rms_all,
        joint_limit_violations=violations,
        max_limit_violation=max_violation,
        peak_qdot=peak_qdot,
        peak_qdot_joint=peak_joint,
        step_time_median=float(np.median(steps)),
        step_time_p99=float(np.percentile(steps, 99)),
        real_time_factor=rtf,
        measured=measured,
        servo_tracking=_servo_tracking(record),
    )


def _format_distance(prefix: str, d: DistanceSummary, frames: int) -> str:
    if not d.min_distance_pair:
        return f"{prefix}no collision pairs were checked."
    return (f"{prefix}{d.penetrating_frames} of {frames} frames penetrating "
            f"({d.penetrating_percent:.1f}%), minimum signed distance "
            f"{100.0 * d.min_distance:.2f} cm ({d.min_distance_pair} at "
            f"t = {d.min_distance_time:.2f} s).")


def format_summary(summary: RunSummary) -> str:
    """Render a summary as one readable paragraph (printed by the command line).

    Args:
        summary: From :func:`summarize`.

    Returns:
        The paragraph, without a trailing newline.
    """
    parts = [f"Method {summary.method!r}: {summary.frames} frames over "
             f"{summary.duration:.2f} s."]
    commanded = DistanceSummary(summary.penetrating_frames, summary.penetrating_percent,
                                summary.min_distance, summary.min_distance_pair,
                                summary.min_distance_time)
    parts.append(_format_distance("Commanded pose: ", commanded, summary.frames))
    if summary.measured is not None:
        parts.append(_format_distance("Measured pose: ", summary.measured, summary.frames))
    servo = summary.servo_tracking
    if servo is not None:
        text = (f"Servo tracking error: joints RMS {servo.joint_rms:.4f} rad, max "
                f"{servo.joint_max:.4f} rad ({servo.joint_max_name})")
        if math.isfinite(servo.cartesian_rms):
            text += (f"; descriptors RMS {100.0 * servo.cartesian_rms:.2f} cm, max "
                     f"{100.0 * servo.cartesian_max:.2f} cm")
        parts.append(text + ".")
    if summary.rms_deviation_by_task:
        worst = max(summary.rms_deviation_by_task.items(), key=lambda kv: kv[1])
        parts.append(f"RMS task deviation {100.0 * summary.rms_deviation:.2f} cm overall "
                     f"(worst {worst[0]} {100.0 * worst[1]:.2f} cm).")
    if summary.joint_limit_violations is None:
        parts.append("Joint limits not recorded.")
    else:
        count = summary.joint_limit_violations
        parts.append(f"Joint limits exceeded in {count} frame{'' if count == 1 else 's'} "
                     f"(max {summary.max_limit_violation:.3g} rad).")
    if summary.peak_qdot_joint:
        parts.append(f"Peak joint speed {summary.peak_qdot:.2f} rad/s "
                     f"({summary.peak_qdot_joint}).")
    parts.append(f"Step time median {1e3 * summary.step_time_median:.2f} ms, "
                 f"p99 {1e3 * summary.step_time_p99:.2f} ms, real-time factor "
                 f"{summary.real_time_factor:.1f}.")
    return " ".join(parts)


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
