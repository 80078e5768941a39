"""Biovision hierarchy (BVH) reader: any rig, vectorised forward kinematics, z-up metres.

Conventions implemented (the de-facto BVH standard):

* ``HIERARCHY`` holds one or more ``ROOT`` blocks of nested ``JOINT`` and ``End Site``
  blocks, each with an ``OFFSET`` and (except end sites) ``CHANNELS``. End sites become
  joints named ``<parent>_end``.
* A joint's channels may come in any order. Its local rotation is the product of its
  rotation channels in the order listed, as intrinsic rotations,
  ``R = R_c1 R_c2 R_c3`` (angles in degrees), and a point of the joint's frame maps into
  the parent's frame as ``p_parent = offset + translation + R p_child``.
* ``MOTION`` is followed by ``Frames: N``, ``Frame Time: dt`` and N rows with one value per
  channel, in hierarchy order.

BVH is y-up. Positions are converted to the robot world (z up, right-handed) by the proper
rotation :data:`Y_UP_TO_Z_UP`, ``(x, y, z)_bvh -> (z, x, y)_robot``: BVH y (up) becomes
robot z, BVH z (the usual facing direction) becomes robot x, BVH x becomes robot y. It is a
cyclic permutation, so its determinant is +1 and left stays left.

Units are detected from the size of the skeleton in the first frame (the largest extent of
the joint positions along any axis, so a crouching or lying actor still measures about
their height): 0.5-2.5 means metres, 50-250 centimetres, 500-2500 millimetres; anything
else is rejected unless ``unit_scale`` is given.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from os import PathLike

import numpy as np

from cclik_drake.core import kernels
from cclik_drake.exceptions import ConfigError, InputFileError
from cclik_drake.motion.clip import MotionClip, check_joint_positions, read_text_file

__all__ = [
    "Y_UP_TO_Z_UP",
    "detect_unit_scale",
    "elementary_rotations",
    "parse_bvh",
    "read_bvh",
]

Y_UP_TO_Z_UP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""Rotation taking y-up mocap coordinates to the robot world: ``p_robot = M @ p_mocap``."""
Y_UP_TO_Z_UP.setflags(write=False)

# (size range in file units, metres per file unit, unit name).
_UNIT_RANGES: tuple[tuple[float, float, float, str], ...] = (
    (0.5, 2.5, 1.0, "m"),
    (50.0, 250.0, 0.01, "cm"),
    (500.0, 2500.0, 0.001, "mm"),
)

_CHANNELS = {
    "xposition": ("t", 0), "yposition": ("t", 1), "zposition": ("t", 2),
    "xrotation": ("r", 0), "yrotation": ("r", 1), "zrotation": ("r", 2),
}

_FRAMES_RE = re.compile(r"^\s*frames\s*:\s*(\S+)\s*$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^\s*frame\s+time\s*:\s*(\S+)\s*$", re.IGNORECASE)


def elementary_rotations(axis: int, angles: np.ndarray) -> np.ndarray:
    """Rotation matrices about one coordinate axis, vectorised.

    Args:
        axis: 0, 1 or 2 for x, y, z.
        angles: (N,) angles [rad].

    Returns:
        (N, 3, 3) matrices ``R`` with ``R @ p`` rotating ``p`` by each angle about the axis.
    """
    angles = np.asarray(angles, dtype=np.float64)
    c, s = np.cos(angles), np.sin(angles)
    R = np.zeros(angles.shape + (3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    R[..., j, j] = c
    return R


def detect_unit_scale(positions: np.ndarray, source: str) -> float:
    """Metres per file unit, from the size of a skeleton.

    Args:
        positions: (J, 3) joint positions of one frame, in file units.
        source: File name for the error message.

    Returns:
        1, 0.01 or 0.001.

    Raises:
        InputFileError: The size fits no plausible unit ("absurd units").
    """
    size = float(np.max(np.ptp(positions, axis=0))) if len(positions) else 0.0
    for lo, hi, scale, _ in _UNIT_RANGES:
        if lo <= size <= hi:
            return scale
    ranges = ", ".join(f"{lo:g}-{hi:g} ({unit})" for lo, hi, _, unit in _UNIT_RANGES)
    raise InputFileError(
        source,
        f"absurd units: skeleton is {size:.4g} tall in file units; expected {ranges}; "
        "pass unit_scale to override")


@dataclass
class _Joint:
    name: str
    parent: int
    line: int
    is_end: bool = False
    offset: np.ndarray | None = None
    channels: list[str] = field(default_factory=list)
    first_column: int = 0


class _Tokens:
    """Whitespace tokens of the hierarchy with their 1-based line numbers."""

    def __init__(self, lines: list[str], source: str) -> None:
        self.items: list[tuple[str, int]] = []
        for number, line in enumerate(lines, start=1):
            for token in line.replace("{", " { ").replace("}", " } ").split():
                self.items.append((token, number))
        self.pos = 0
        self.source = source
        self.last_line = len(lines)

    def done(self) -> bool:
        return self.pos >= len(self.items)

    def peek(self) -> tuple[str, int]:
        if self.done():
            raise InputFileError(self.source, "truncated hierarchy: expected '}' or MOTION",
                                 line=self.last_line, field="HIERARCHY")
        return self.items[self.pos]

    def take(self, what: str) -> tuple[str, int]:
        if self.done():
            raise InputFileError(self.source, f"truncated hierarchy: expected {what}",
                                 line=self.last_line, field="HIERARCHY")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, literal: str) -> int:
        token, line = self.take(f"{literal!r}")
        if token.upper() != literal.upper():
            raise InputFileError(self.source, f"expected {literal!r}, got {token!r}", line=line,
                                 field="HIERARCHY")
        return line

    def rest_of_line(self, line: int) -> list[str]:
        words = []
        while not self.done() and self.items[self.pos][1] == line \
                and self.items[self.pos][0] not in ("{", "}"):
            words.append(self.items[self.pos][0])
            self.pos += 1
        return words

    def number(self, what: str) -> float:
        token, line = self.take(what)
        try:
            value = float(token)
        except ValueError:
            raise InputFileError(self.source, f"expected a number for {what}, got {token!r}",
                                 line=line, field="HIERARCHY") from None
        if not math.isfinite(value):
            raise InputFileError(self.source, f"non-finite {what}: {token}", line=line,
                                 field="HIERARCHY")
        return value


def _parse_hierarchy(lines: list[str], source: str) -> list[_Joint]:
    tokens = _Tokens(lines, source)
    tokens.expect("HIERARCHY")
    joints: list[_Joint] = []
    names: dict[str, int] = {}
    stack: list[int] = []
    while not tokens.done():
        token, line = tokens.take("a joint")
        upper = token.upper()
        if not stack:
            if upper != "ROOT":
                raise InputFileError(source, f"expected ROOT, got {token!r}", line=line,
                                     field="HIERARCHY")
        if upper in ("ROOT", "JOINT"):
            if upper == "ROOT" and stack:
                raise InputFileError(source, "ROOT inside another joint", line=line,
                                     field="HIERARCHY")
            if stack and joints[stack[-1]].is_end:
                raise InputFileError(source, "End Site cannot have child joints", line=line,
                                     field="HIERARCHY")
            name = " ".join(tokens.rest_of_line(line))
            if not name:
                raise InputFileError(source, f"{token} without a name", line=line,
                                     field="HIERARCHY")
            if name in names:
                raise InputFileError(source, f"duplicate joint name {name!r}", line=line,
                                     field="HIERARCHY")
            tokens.expect("{")
            names[name] = len(joints)
            joints.append(_Joint(name=name, parent=stack[-1] if stack else -1, line=line))
            stack.append(len(joints) - 1)
        elif upper == "END":
            tokens.expect("Site")
            parent = stack[-1]
            if joints[parent].is_end:
                raise InputFileError(source, "End Site cannot be nested", line=line,
                                     field="HIERARCHY")
            base = f"{joints[parent].name}_end"
            name, k = base, 1
            while name in names:  # a second end site on the same joint
                k += 1
                name = f"{base}{k}"
            tokens.expect("{")
            names[name] = len(joints)
            joints.append(_Joint(name=name, parent=parent, line=line, is_end=True))
            stack.append(len(joints) - 1)
        elif upper == "OFFSET":
            joint = joints[stack[-1]]
            if joint.offset is not None:
                raise InputFileError(source, f"second OFFSET for {joint.name!r}", line=line,
                                     field="HIERARCHY")
            joint.offset = np.array([tokens.number(f"OFFSET of {joint.name!r}")
                                     for _ in range(3)])
        elif upper == "CHANNELS":
            joint = joints[stack[-1]]
            if joint.is_end:
                raise InputFileError(source, "End Site cannot have CHANNELS", line=line,
                                     field="HIERARCHY")
            if joint.channels:
                raise InputFileError(source, f"second CHANNELS for {joint.name!r}", line=line,
                                     field="HIERARCHY")
            count_token, _ = tokens.take("a channel count")
            try:
                count = int(count_token)
            except ValueError:
                count = -1
            if not 0 <= count <= 6:
                raise InputFileError(source, f"expected a channel count 0-6, got {count_token!r}",
                                     line=line, field="HIERARCHY")
            names_here = tokens.rest_of_line(line)
            if len(names_here) != count:
                raise InputFileError(
                    source, f"CHANNELS {count} of {joint.name!r} lists {len(names_here)} "
                    "channel names on its line", line=line, field="HIERARCHY")
            for name in names_here:
                if name.lower() not in _CHANNELS:
                    raise InputFileError(
                        source, f"unknown channel {name!r}; expected X/Y/Z position or "
                        "rotation", line=line, field="HIERARCHY")
            lowered = [n.lower() for n in names_here]
            if len(set(lowered)) != len(lowered):
                raise InputFileError(source, f"repeated channel in {names_here}", line=line,
                                     field="HIERARCHY")
            joint.channels = lowered
        elif upper == "}":
            joint = joints[stack.pop()]
            if joint.offset is None:
                raise InputFileError(source, f"joint {joint.name!r} has no OFFSET",
                                     line=joint.line, field="HIERARCHY")
        else:
            raise InputFileError(
                source, f"unexpected {token!r}; expected OFFSET, CHANNELS, JOINT, End Site "
                "or '}'", line=line, field="HIERARCHY")
    if stack:
        raise InputFileError(source, f"truncated hierarchy: {len(stack)} unclosed block(s); "
                             "expected '}'", line=tokens.last_line, field="HIERARCHY")
    if not joints:
        raise InputFileError(source, "no ROOT joint in HIERARCHY", field="HIERARCHY")
    return joints


def _parse_frames(lines: list[str], first: int, num_channels: int, source: str
                  ) -> tuple[np.ndarray, float]:
    """Parse ``Frames:``, ``Frame Time:`` and the data rows starting at line index ``first``."""
    rows = [(i, line) for i, line in enumerate(lines[first:], start=first + 1) if line.strip()]
    if not rows:
        raise InputFileError(source, "truncated MOTION section: expected 'Frames: N'",
                             line=first, field="MOTION")
    line_no, text = rows[0]
    match = _FRAMES_RE.match(text)
    if match is None:
        raise InputFileError(source, f"expected 'Frames: N', got {text.strip()[:40]!r}",
                             line=line_no, field="MOTION")
    try:
        num_frames = int(match.group(1))
    except ValueError:
        raise InputFileError(source, f"expected an integer frame count, got {match.group(1)!r}",
                             line=line_no, field="Frames") from None
    if num_frames <= 0:
        raise InputFileError(source, f"zero frames (Frames: {num_frames}); expected at least 1",
                             line=line_no, field="Frames")
    if len(rows) < 2:
        raise InputFileError(source, "truncated MOTION section: expected 'Frame Time: dt'",
                             line=line_no, field="MOTION")
    line_no, text = rows[1]
    match = _FRAME_TIME_RE.match(text)
    if match is None:
        raise InputFileError(source, f"expected 'Frame Time: dt', got {text.strip()[:40]!r}",
                             line=line_no, field="MOTION")
    try:
        frame_time = float(match.group(1))
    except ValueError:
        frame_time = math.nan
    if not math.isfinite(frame_time) or frame_time <= 0.0:
        raise InputFileError(source, f"expected a frame time > 0 [s], got {match.group(1)!r}",
                             line=line_no, field="Frame Time")
    data = rows[2:]
    if len(data) != num_frames:
        where = data[-1][0] if data else line_no
        state = "truncated: " if len(data) < num_frames else ""
        raise InputFileError(source, f"{state}'Frames: {num_frames}' but {len(data)} data rows",
                             line=where, field="MOTION")
    values = None
    if kernels.native is not None:  # the compiled reader; None: read again below
        values = kernels.native.parse_number_rows("\n".join(text for _, text in data),
                                                  num_frames, num_channels)
    if values is None:
        values = _parse_rows(data, num_channels, source)
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.argmax(bad.any(axis=1)))
        raise InputFileError(source, "non-finite value (NaN/inf) in frame row",
                             line=data[row][0], field="MOTION")
    return values, frame_time


def _parse_rows(data: list[tuple[int, str]], num_channels: int, source: str) -> np.ndarray:
    """The (rows, channels) numbers of the frame rows ``data`` (line number, text), or an
    ``InputFileError`` naming the first row with another count or a non-number."""
    tokens: list[str] = []
    for line_no, text in data:
        words = text.split()
        if len(words) != num_channels:
            raise InputFileError(
                source, f"frame row has {len(words)} values, expected {num_channels} "
                "(one per channel)", line=line_no, field="MOTION")
        tokens.extend(words)
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        for line_no, text in data:  # slow path only to name the offending row
            for word in text.split():
                try:
                    float(word)
                except ValueError:
                    raise InputFileError(source, f"non-numeric value {word[:20]!r} in frame "
                                         "row", line=line_no, field="MOTION") from None
        raise InputFileError(source, "non-numeric frame data", field="MOTION") from None
    return values.reshape(len(data), num_channels)


def _forward_kinematics(joints: list[_Joint], values: np.ndarray) -> np.ndarray:
    """(N, J, 3) joint positions in file coordinates; ``values`` is (N, channels) [deg].

    A joint's world rotation is its parent's times its channels' elementary rotations in
    channel order (:func:`elementary_rotations`); each factor is applied by mixing the two
    columns it rotates, the same product as a matrix multiplication at a fraction of the
    cost. Frames are the last axis of the work arrays, so each entry is one contiguous
    row over all frames.
    """
    num_frames = values.shape[0]
    positions = np.zeros((len(joints), 3, num_frames))
    rotations = np.zeros((len(joints), 3, 3, num_frames))
    identity = np.broadcast_to(np.eye(3)[:, :, None], (3, 3, num_frames))
    channels = np.ascontiguousarray(values.T)
    radians = np.deg2rad(channels)
    cosine, sine = np.cos(radians), np.sin(radians)
    for j, joint in enumerate(joints):
        local_t = np.repeat(np.asarray(joint.offset, dtype=float)[:, None], num_frames, axis=1)
        parent_R = identity if joint.parent < 0 else rotations[joint.parent]
        R = parent_R.copy()
        for k, channel in enumerate(joint.channels):
            kind, axis = _CHANNELS[channel]
            column = joint.first_column + k
            if kind == "t":
                local_t[axis] += channels[column]
                continue
            # R @ elementary_rotations(axis, angle): columns i and j turn by the angle.
            i, other = (axis + 1) % 3, (axis + 2) % 3
            c, s = cosine[column], sine[column]
            col_i, col_j = R[:, i].copy(), R[:, other]
            R[:, i] = col_i * c + col_j * s
            R[:, other] = col_j * c - col_i * s
        if joint.parent < 0:
            positions[j] = local_t
        else:
            positions[j] = (positions[joint.parent] + parent_R[:, 0] * local_t[0]
                            + parent_R[:, 1] * local_t[1] + parent_R[:, 2] * local_t[2])
        if not joint.is_end:
            rotations[j] = R
    return positions.transpose(2, 0, 1)


def _detect_rig(names: set[str]) -> str:
    if "CC_Base_Hip" in names:
        return "cc"
    if {"Hips", "LeftShoulder", "LeftElbow", "LeftWrist"} <= names:
        return "cmu"
    return "unknown"


def parse_bvh(text: str, source: str = "<string>", *, unit_scale: float | None = None
              ) -> MotionClip:
    """Parse BVH text into a clip of world joint positions (z up, metres).

    Args:
        text: Contents of a BVH file.
        source: Name used in messages and stored in :attr:`MotionClip.source`.
        unit_scale: Metres per file unit; ``None`` detects cm, m or mm from the skeleton.

    Returns:
        The clip, one joint per BVH joint and end site.

    Raises:
        InputFileError: The text is not a well-formed BVH file or its units are absurd.
        ConfigError: ``unit_scale`` is not a positive finite number.
    """
    if unit_scale is not None and (not math.isfinite(unit_scale) or unit_scale <= 0.0):
        raise ConfigError(f"unit_scale must be a positive number [m/unit], got {unit_scale}")
    try:
        lines = text.splitlines()
        motion_index = next((i for i, line in enumerate(lines)
                             if line.strip().upper() == "MOTION"), None)
        if motion_index is None:
            if not any(line.strip().upper().startswith("HIERARCHY") for line in lines):
                raise InputFileError(source, "not a BVH file: expected HIERARCHY",
                                     line=1, field="HIERARCHY")
            _parse_hierarchy(lines, source)  # a truncated hierarchy says so first
            raise InputFileError(source, "missing MOTION section", field="MOTION")
        joints = _parse_hierarchy(lines[:motion_index], source)
        column = 0
        for joint in joints:
            joint.first_column = column
            column += len(joint.channels)
        if column == 0:
            raise InputFileError(source, "no CHANNELS in HIERARCHY; expected at least one",
                                 field="HIERARCHY")
        values, frame_time = _parse_frames(lines, motion_index + 1, column, source)
        with np.errstate(all="ignore"):
            raw = _forward_kinematics(joints, values)
        if not np.all(np.isfinite(raw)):
            raise InputFileError(source, "joint positions overflow (values too large)",
                                 field="MOTION")
        scale = detect_unit_scale(raw[0], source) if unit_scale is None else float(unit_scale)
        with np.errstate(all="ignore"):
            positions = (raw @ Y_UP_TO_Z_UP.T) * scale
        check_joint_positions(positions, source, field="MOTION")
        names = [joint.name for joint in joints]
        return MotionClip(
            joint_names=tuple(names),
            parents=tuple(joint.parent for joint in joints),
            positions=positions,
            frame_time=frame_time,
            source=source,
            rig=_detect_rig(set(names)),
        )
    except (ValueError, IndexError, TypeError, OverflowError, MemoryError) as error:
        raise InputFileError(source, f"malformed BVH file ({type(error).__name__}: "
                             f"{str(error)[:80]})") from error


def read_bvh(path: str | PathLike[str], *, unit_scale: float | None = None) -> MotionClip:
    """Read a BVH file into a clip of world joint positions (z up, metres).

    Args:
        path: The ``.bvh`` file.
        unit_scale: Metres per file unit; ``None`` detects cm, m or mm from the skeleton.

    Raises:
        InputFileError: The file is missing, unreadable or malformed, or its units absurd.
    """
    text = read_text_file(path, "BVH file")
    return parse_bvh(text, str(path), unit_scale=unit_scale)
