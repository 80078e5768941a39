"""DeepMimic motion reader: JSON ``Frames`` rows over a ``humanoid3d``-style character file.

A motion file is JSON with ``"Frames"``: one row per frame, ``[duration, root_pos(3),
root_quat(4), then each non-root joint's rotation]`` in joint-ID order of the character's
``Skeleton.Joints``; a ``spherical`` joint takes a quaternion (w, x, y, z), a ``revolute``
joint one angle [rad] about its local z axis and a ``fixed`` joint (the wrists) nothing.
For ``humanoid3d`` that is 44 numbers. A joint sits at ``AttachX/Y/Z`` [m] in its parent's
frame; the root quaternion is the world orientation of the pelvis and ``root_pos`` its world
position. DeepMimic is y-up with the character facing +x; positions are converted to the
robot world (z up) with :data:`cclik_drake.motion.bvh.Y_UP_TO_Z_UP`.

The frame time is the median row duration, ignoring the last row (DeepMimic writes 0 there
because the last frame has no successor).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from cclik_drake.exceptions import InputFileError
from cclik_drake.motion.bvh import Y_UP_TO_Z_UP
from cclik_drake.motion.clip import MotionClip, check_joint_positions, read_text_file

__all__ = ["DEFAULT_CHARACTER_NAME", "DeepMimicCharacter", "read_deepmimic",
           "read_deepmimic_character"]

_log = logging.getLogger(__name__)

DEFAULT_CHARACTER_NAME = "humanoid3d_character.txt"
"""Character file looked for next to a motion when none is given."""

# Numbers each joint type takes in a frame row.
_JOINT_WIDTH = {"spherical": 4, "revolute": 1, "fixed": 0}
_ROOT_WIDTH = 7  # position (3) + quaternion (4)


@dataclass(frozen=True, eq=False)  # array fields: compare by identity
class DeepMimicCharacter:
    """Skeleton of a DeepMimic character file.

    Attributes:
        names: Joint names in ID order (ID 0 is the root).
        parents: Parent index per joint, -1 for the root.
        types: ``"none"`` for the root, else ``spherical``, ``revolute`` or ``fixed``.
        attach: (J, 3) joint position in the parent's frame [m], DeepMimic (y-up) axes.
        source: The character file.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    types: tuple[str, ...]
    attach: np.ndarray
    source: str

    @property
    def row_length(self) -> int:
        """Numbers per frame row, the leading duration included."""
        return 1 + _ROOT_WIDTH + sum(_JOINT_WIDTH[t] for t in self.types[1:])


def _number(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError
    try:
        return float(value)
    except OverflowError:  # an integer beyond float range: reported as non-finite
        return math.inf if value > 0 else -math.inf


def read_deepmimic_character(path: str | PathLike[str]) -> DeepMimicCharacter:
    """Read the skeleton of a DeepMimic character file (``Skeleton.Joints``).

    Raises:
        InputFileError: The file is missing or not a valid character file.
    """
    source = str(path)
    text = read_text_file(path, "DeepMimic character file")
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise InputFileError(source, f"invalid JSON: {error.msg}", line=error.lineno) from None
    except (ValueError, RecursionError) as error:
        raise InputFileError(source, f"invalid JSON ({error})") from None
    try:
        joints = document["Skeleton"]["Joints"]
    except (KeyError, TypeError):
        raise InputFileError(source, "expected a character file with Skeleton.Joints",
                             field="Skeleton") from None
    if not isinstance(joints, list) or not joints:
        raise InputFileError(source, "Skeleton.Joints must be a non-empty list",
                             field="Skeleton.Joints")
    names: list[str] = []
    parents: list[int] = []
    types: list[str] = []
    attach: list[list[float]] = []
    for k, joint in enumerate(joints):
        where = f"Skeleton.Joints[{k}]"
        try:
            if int(joint["ID"]) != k:
                raise InputFileError(source, f"joint IDs must be 0, 1, ... in order; got "
                                     f"{joint['ID']}", field=where)
            name = str(joint["Name"])
            parent = int(joint["Parent"])
            kind = str(joint["Type"]).lower()
            offset = [_number(joint[f"Attach{a}"]) for a in "XYZ"]
            theta = [_number(joint.get(f"AttachTheta{a}", 0.0)) for a in "XYZ"]
        except (KeyError, TypeError, ValueError, OverflowError):
            raise InputFileError(source, "expected ID, Name, Type, Parent and AttachX/Y/Z "
                                 "numbers", field=where) from None
        if name in names:
            raise InputFileError(source, f"duplicate joint name {name!r}", field=where)
        if k == 0:
            if parent != -1:
                raise InputFileError(source, "joint 0 must be the root (Parent -1)", field=where)
        elif not 0 <= parent < k:
            raise InputFileError(source, f"joint {name!r} has parent {parent}; expected an "
                                 "earlier joint", field=where)
        elif kind not in _JOINT_WIDTH:
            raise InputFileError(source, f"joint {name!r} has unsupported type {kind!r}; "
                                 f"expected one of {sorted(_JOINT_WIDTH)}", field=where)
        if not all(math.isfinite(v) for v in offset + theta):
            raise InputFileError(source, f"non-finite attach values for {name!r}", field=where)
        if any(theta):
            raise InputFileError(source, f"joint {name!r} has a non-zero AttachTheta, which "
                                 "is not supported", field=where)
        names.append(name)
        parents.append(parent)
        types.append("none" if k == 0 else kind)
        attach.append(offset)
    return DeepMimicCharacter(tuple(names), tuple(parents), tuple(types), np.array(attach),
                              source)


def _quaternions_to_matrices(q: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) -> (N, 3, 3) rotation matrices."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def _row_lines(text: str) -> list[int]:
    """1-based line where each row of ``"Frames"`` starts (for error messages)."""
    start = text.find('"Frames"')
    if start < 0:
        return []
    lines: list[int] = []
    depth = 0
    line = text.count("\n", 0, start) + 1
    for ch in text[start:]:
        if ch == "\n":
            line += 1
        elif ch == "[":
            depth += 1
            if depth == 2:
                lines.append(line)
        elif ch == "]":
            depth -= 1
            if depth == 0:
                break
    return lines


def _normalised(q: np.ndarray, source: str, what: str,
                row_line: Callable[[int], int | None]) -> np.ndarray:
    """(N, 4) quaternions scaled to unit length; a zero one is an InputFileError."""
    # Divide by the largest component first, so 1e308-sized values do not overflow.
    largest = np.max(np.abs(q), axis=1)  # (N,)
    with np.errstate(all="ignore"):
        scaled = q / np.where(largest > 0.0, largest, 1.0)[:, None]
        norms = np.linalg.norm(scaled, axis=1)  # in [1, 2], or 0 for a zero quaternion
        bad = largest * norms < 1e-6
    if bad.any():
        row = int(np.argmax(bad))
        raise InputFileError(source, f"zero quaternion for {what} in frame row {row + 1}",
                             line=row_line(row), field="Frames")
    return scaled / norms[:, None]


def read_deepmimic(motion_path: str | PathLike[str],
                   character_path: str | PathLike[str] | None = None) -> MotionClip:
    """Read a DeepMimic motion into a clip of world joint positions (z up, metres).

    Args:
        motion_path: The motion (``.txt`` or ``.json``) with ``"Frames"``.
        character_path: The character file; default ``humanoid3d_character.txt`` next to
            the motion.

    Raises:
        InputFileError: A file is missing or malformed (rows of the wrong length,
            non-numeric or non-finite values, no frames, frame time <= 0).
    """
    source = str(motion_path)
    text = read_text_file(motion_path, "DeepMimic motion file")
    if character_path is None:
        character_path = Path(motion_path).parent / DEFAULT_CHARACTER_NAME
        if not Path(character_path).is_file():
            raise InputFileError(character_path, "DeepMimic character file not found next to "
                                 f"{source}; pass character=<humanoid3d_character.txt>")
    character = read_deepmimic_character(character_path)
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise InputFileError(source, f"invalid JSON: {error.msg}", line=error.lineno) from None
    except (ValueError, RecursionError) as error:
        raise InputFileError(source, f"invalid JSON ({error})") from None
    if not isinstance(document, dict) or "Frames" not in document:
        raise InputFileError(source, "expected a JSON object with \"Frames\" (a DeepMimic "
                             "motion)", field="Frames")
    rows = document["Frames"]
    if not isinstance(rows, list) or not rows:
        raise InputFileError(source, "zero frames; expected a non-empty list of rows",
                             field="Frames")
    line_cache: list[list[int]] = []

    def row_line(row: int) -> int | None:
        if not line_cache:
            line_cache.append(_row_lines(text))
        lines = line_cache[0]
        return lines[row] if row < len(lines) else None

    width = character.row_length
    values = np.empty((len(rows), width))
    for r, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != width:
            got = f"{len(row)} numbers" if isinstance(row, list) else type(row).__name__
            raise InputFileError(source, f"frame row {r + 1} has {got}, expected {width}",
                                 line=row_line(r), field="Frames")
        try:
            values[r] = [_number(v) for v in row]
        except TypeError:
            raise InputFileError(source, f"non-numeric value in frame row {r + 1}",
                                 line=row_line(r), field="Frames") from None
    bad = ~np.isfinite(values)
    if bad.any():
        r = int(np.argmax(bad.any(axis=1)))
        raise InputFileError(source, f"non-finite value (NaN/inf) in frame row {r + 1}",
                             line=row_line(r), field="Frames")
    durations = values[:, 0]
    if np.any(durations < 0):
        r = int(np.argmax(durations < 0))
        raise InputFileError(source, f"negative frame duration in row {r + 1}",
                             line=row_line(r), field="Frames")
    frame_time = float(np.median(durations[:-1] if len(rows) > 1 else durations))
    if frame_time <= 0.0:
        raise InputFileError(source, f"frame time must be > 0 [s], got {frame_time}",
                             field="Frames")
    spread = np.abs(durations[:-1] - frame_time) if len(rows) > 1 else np.zeros(1)
    if np.max(spread) > 0.01 * frame_time:
        _log.warning("%s: non-uniform frame durations; resampling assumes %.6g s",
                     source, frame_time)

    num_frames, num_joints = len(rows), len(character.names)
    positions = np.zeros((num_frames, num_joints, 3))
    rotations = np.zeros((num_frames, num_joints, 3, 3))
    positions[:, 0] = values[:, 1:4]
    rotations[:, 0] = _quaternions_to_matrices(
        _normalised(values[:, 4:8], source, character.names[0], row_line))
    column = 1 + _ROOT_WIDTH
    for j in range(1, num_joints):
        kind, parent = character.types[j], character.parents[j]
        if kind == "spherical":
            q = _normalised(values[:, column:column + 4], source, character.names[j], row_line)
            local = _quaternions_to_matrices(q)
        elif kind == "revolute":
            angle = values[:, column]
            c, s = np.cos(angle), np.sin(angle)
            local = np.zeros((num_frames, 3, 3))
            local[:, 0, 0], local[:, 0, 1], local[:, 1, 0], local[:, 1, 1] = c, -s, s, c
            local[:, 2, 2] = 1.0
        else:  # fixed
            local = np.broadcast_to(np.eye(3), (num_frames, 3, 3))
        column += _JOINT_WIDTH[kind]
        parent_R = rotations[:, parent]
        positions[:, j] = positions[:, parent] + parent_R @ character.attach[j]
        rotations[:, j] = parent_R @ local
    check_joint_positions(positions, source, field="Frames")
    return MotionClip(
        joint_names=character.names,
        parents=character.parents,
        positions=positions @ Y_UP_TO_Z_UP.T,
        frame_time=frame_time,
        source=source,
        rig="deepmimic",
    )
