"""A motion clip: world positions of every joint of a skeleton over uniformly spaced frames."""

from __future__ import annotations

import difflib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from cclik_drake.exceptions import ConfigError, InputFileError, JointMapError

__all__ = ["MAX_JOINT_COORDINATE", "RIGS", "MotionClip", "check_joint_positions",
           "close_matches_hint", "read_text_file"]

RIGS: tuple[str, ...] = ("cc", "cmu", "deepmimic", "asf", "synthetic", "unknown")
"""Values of :attr:`MotionClip.rig`: which skeleton convention a clip comes from."""

MAX_JOINT_COORDINATE = 1.0e5
"""[m] Largest joint coordinate a reader accepts. No capture volume is 100 km wide, so a
larger value is corrupt data (it would also overflow the filtering and scaling)."""

_TIME_TOLERANCE = 1e-9  # [s] slack when comparing frame times with slice bounds


def close_matches_hint(name: str, candidates: Sequence[str], *, limit: int = 5) -> str:
    """Describe the names in ``candidates`` closest to ``name`` (for error messages).

    Args:
        name: The name that was not found.
        candidates: The names that exist.
        limit: Largest number of suggestions.

    Returns:
        ``"close matches: a, b"``, or a short list of what exists when nothing is close.
    """
    matches = difflib.get_close_matches(name, list(candidates), n=limit, cutoff=0.6)
    if not matches:
        # Case-insensitive second chance (``lefthand`` vs ``LeftHand``).
        lowered = {c.lower(): c for c in candidates}
        matches = [lowered[m] for m in difflib.get_close_matches(
            name.lower(), list(lowered), n=limit, cutoff=0.6)]
    if matches:
        return "close matches: " + ", ".join(matches)
    shown = ", ".join(list(candidates)[:8])
    more = "" if len(candidates) <= 8 else f", ... ({len(candidates)} in all)"
    return f"no close matches; available: {shown}{more}"


def read_text_file(path: str | PathLike[str], what: str) -> str:
    """Read a user-supplied text file, turning every failure into :class:`InputFileError`.

    Args:
        path: File to read.
        what: What the file should be, for messages (e.g. ``"BVH file"``).

    Returns:
        The decoded text (UTF-8, falling back to Latin-1 for legacy exports).

    Raises:
        InputFileError: The path is missing, a directory, unreadable, empty or binary.
    """
    p = Path(path)
    if not p.exists():
        raise InputFileError(p, f"no such file; expected a {what}")
    if p.is_dir():
        raise InputFileError(p, f"is a directory; expected a {what}")
    try:
        data = p.read_bytes()
    except OSError as error:
        raise InputFileError(p, f"cannot read {what}: {error.strerror or error}") from error
    if not data.strip():
        raise InputFileError(p, f"empty file; expected a {what}")
    if b"\x00" in data:
        raise InputFileError(p, f"binary data (NUL bytes); expected a text {what}")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    # Latin-1 decodes anything; reject text dominated by control characters (binary junk).
    control = sum(1 for ch in text if ord(ch) < 32 and ch not in "\t\n\r\f\v")
    if control > max(8, len(text) // 100):
        raise InputFileError(p, f"binary data; expected a text {what}")
    return text


def check_joint_positions(positions: np.ndarray, source: str, *, field: str) -> None:
    """Reject joint positions that are not finite or not plausibly metres of mocap.

    Args:
        positions: (N, J, 3) world joint positions [m].
        source: File name for the message.
        field: Section of the file holding the frames, for the message.

    Raises:
        InputFileError: A position is NaN/inf or a coordinate exceeds
            :data:`MAX_JOINT_COORDINATE`; the message names the first such frame.
    """
    with np.errstate(all="ignore"):
        magnitude = np.abs(np.asarray(positions, dtype=np.float64)).reshape(
            len(positions), -1).max(axis=1, initial=0.0)  # (N,), NaN propagates
    if not np.all(np.isfinite(magnitude)):
        frame = int(np.argmax(~np.isfinite(magnitude)))
        raise InputFileError(source, f"joint positions overflow in frame {frame + 1} "
                             "(values too large)", field=field)
    if np.any(magnitude > MAX_JOINT_COORDINATE):
        frame = int(np.argmax(magnitude > MAX_JOINT_COORDINATE))
        raise InputFileError(
            source, f"implausible joint position {magnitude[frame]:.3g} m in frame "
            f"{frame + 1}; expected coordinates within {MAX_JOINT_COORDINATE:g} m",
            field=field)


@dataclass(frozen=True, eq=False)  # array fields: compare by identity
class MotionClip:
    """World positions of every joint of a skeleton, sampled at a uniform frame time.

    All readers convert to the robot world convention: right-handed, z up, metres.

    Attributes:
        joint_names: Unique joint names, parents before children.
        parents: Parent index of each joint, -1 for a root.
        positions: (N, J, 3) world positions of the joints [m], z up.
        frame_time: Time between consecutive frames [s].
        source: File the clip was read from, or ``"synthetic:<name>"``.
        rig: Skeleton convention, one of :data:`RIGS`.
    """

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    positions: np.ndarray
    frame_time: float
    source: str = "synthetic:clip"
    rig: str = "unknown"

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.joint_names)
        parents = tuple(int(p) for p in self.parents)
        positions = np.array(self.positions, dtype=np.float64)  # private, read-only copy
        if positions.ndim != 3 or positions.shape[2] != 3:
            raise ConfigError(f"MotionClip positions must be (N, J, 3), got {positions.shape}")
        num_frames, num_joints, _ = positions.shape
        if num_frames < 1:
            raise ConfigError("MotionClip needs at least one frame")
        if num_joints < 1 or len(names) != num_joints or len(parents) != num_joints:
            raise ConfigError(
                f"MotionClip has {num_joints} joints in positions, {len(names)} names and "
                f"{len(parents)} parents; they must agree and be at least 1")
        if len(set(names)) != len(names):
            duplicates = sorted({n for n in names if names.count(n) > 1})
            raise ConfigError(f"MotionClip joint names must be unique: {duplicates}")
        for j, p in enumerate(parents):
            if p < -1 or p >= num_joints or p == j:
                raise ConfigError(f"MotionClip joint {names[j]!r} has invalid parent {p}")
        if not np.all(np.isfinite(positions)):
            raise ConfigError("MotionClip positions must be finite")
        frame_time = float(self.frame_time)
        if not math.isfinite(frame_time) or frame_time <= 0.0:
            raise ConfigError(f"MotionClip frame_time must be > 0 [s], got {self.frame_time}")
        if self.rig not in RIGS:
            raise ConfigError(f"MotionClip rig {self.rig!r} unknown; expected one of {RIGS}")
        positions.setflags(write=False)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "frame_time", frame_time)
        object.__setattr__(self, "source", str(self.source))

    @property
    def num_frames(self) -> int:
        """Number of frames N."""
        return int(self.positions.shape[0])

    @property
    def num_joints(self) -> int:
        """Number of joints J."""
        return int(self.positions.shape[1])

    @property
    def duration(self) -> float:
        """Time from the first to the last frame [s] (0 for a single frame)."""
        return (self.num_frames - 1) * self.frame_time

    @property
    def times(self) -> np.ndarray:
        """(N,) time of each frame [s], starting at 0."""
        return np.arange(self.num_frames, dtype=np.float64) * self.frame_time

    def joint_index(self, name: str) -> int:
        """Index of the joint called ``name``.

        Raises:
            JointMapError: No such joint; the message lists close matches.
        """
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise JointMapError(
                f"joint {name!r} not in {self.source} (rig {self.rig}); "
                f"{close_matches_hint(name, self.joint_names)}") from None

    def joint_positions(self, name: str) -> np.ndarray:
        """(N, 3) world positions of one joint [m]."""
        return self.positions[:, self.joint_index(name), :]

    def bone_lengths(self) -> np.ndarray:
        """(N, J) distance of each joint from its parent per frame [m] (0 for roots)."""
        parents = np.array(self.parents)
        lengths = np.zeros((self.num_frames, self.num_joints))
        has_parent = parents >= 0
        diffs = self.positions[:, has_parent, :] - self.positions[:, parents[has_parent], :]
        lengths[:, has_parent] = np.linalg.norm(diffs, axis=2)
        return lengths

    def slice_time(self, start: float | None = None, end: float | None = None) -> MotionClip:
        """The frames whose times lie in ``[start, end]``; the result's time restarts at 0.

        Args:
            start: First time to keep [s] (``None``: from the first frame).
            end: Last time to keep [s] (``None``: to the last frame).

        Raises:
            ConfigError: The interval is reversed, not finite, or holds no frame.
        """
        if start is None and end is None:
            return self
        times = self.times
        lo = -math.inf if start is None else float(start)
        hi = math.inf if end is None else float(end)
        if math.isnan(lo) or math.isnan(hi) or lo > hi:
            raise ConfigError(f"invalid time slice [{start}, {end}] [s]")
        keep = np.flatnonzero((times >= lo - _TIME_TOLERANCE) & (times <= hi + _TIME_TOLERANCE))
        if keep.size == 0:
            raise ConfigError(
                f"time slice [{start}, {end}] [s] holds no frame of {self.source} "
                f"(frames span [0, {self.duration:.6g}] s)")
        return MotionClip(
            joint_names=self.joint_names,
            parents=self.parents,
            positions=self.positions[keep[0]:keep[-1] + 1],
            frame_time=self.frame_time,
            source=self.source,
            rig=self.rig,
        )
