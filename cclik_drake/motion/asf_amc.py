"""Acclaim ASF skeleton + AMC motion reader (the CMU database's original format).

Semantics (the Acclaim/CMU convention, as in the CMU viewer):

* An orientation triple ``a b c`` with order ``"ABC"`` (e.g. ``XYZ``) is the matrix
  ``R = R_C(c) R_B(b) R_A(a)``: rotate about the fixed axis A first, then B, then C.
* Each bone has an ``axis`` (its local frame ``C``, relative to the world in the rest
  pose), a unit ``direction`` and ``length`` in world coordinates of the rest pose, and
  ``dof`` (a subset of ``rx ry rz``) whose AMC values form ``M`` (composed in the bone's
  axis order, absent axes zero). The bone's world rotation is
  ``L = L_parent C M C^-1`` (the root: ``L_root = C_root M_root C_root^-1`` with ``C_root``
  from ``:root orientation``), and the bone's end point is
  ``p = p_parent_end + L direction length``.
* The root sits at the AMC root translation (``:root order`` says which values are
  ``TX TY TZ``); ``:root position`` is used when the order has no translation.

Joints of the clip are ``root`` and every bone named after itself, placed at the bone's
**end** point (so the CMU ``lhumerus`` joint is the elbow and ``lclavicle`` the shoulder).

Units: ``:units length f`` means one file length unit is ``1/f`` inch, so metres per unit
are ``0.0254 / f`` (CMU uses ``f = 0.45``: 0.0564 m per unit); ``length_scale`` overrides
this. ``:units angle deg|rad`` applies to the ASF's angles and, unless the AMC has a
``:DEGREES`` or ``:RADIANS`` line, to the AMC's.
ASF data is y-up; positions are converted to the robot world (z up) with
:data:`cclik_drake.motion.bvh.Y_UP_TO_Z_UP`. AMC stores no frame rate: CMU captured at
120 Hz, hence the default ``frame_time = 1/120`` s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from os import PathLike

import numpy as np

from cclik_drake.exceptions import ConfigError, InputFileError
from cclik_drake.motion.bvh import Y_UP_TO_Z_UP, elementary_rotations
from cclik_drake.motion.clip import MotionClip, check_joint_positions, read_text_file

__all__ = ["DEFAULT_AMC_FRAME_TIME", "read_asf_amc"]

DEFAULT_AMC_FRAME_TIME = 1.0 / 120.0
"""[s] CMU mocap rate; AMC files carry no rate."""

_INCH = 0.0254  # [m]
_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class _Bone:
    name: str
    line: int
    direction: np.ndarray | None = None
    length: float | None = None
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis_order: str = "XYZ"
    dofs: list[str] = field(default_factory=list)
    parent: str | None = None


@dataclass
class _Skeleton:
    length_unit: float = 1.0
    angle_unit: str = "deg"
    root_order: list[str] = field(default_factory=lambda: ["TX", "TY", "TZ", "RX", "RY", "RZ"])
    root_axis_order: str = "XYZ"
    root_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    root_orientation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bones: dict[str, _Bone] = field(default_factory=dict)
    order: list[str] = field(default_factory=list)  # bones, parents first


def _euler(angles: np.ndarray, order: str) -> np.ndarray:
    """(N, 3) angles [rad] indexed by x, y, z -> (N, 3, 3) ``R_C R_B R_A`` for order "ABC"."""
    R = np.broadcast_to(np.eye(3), (angles.shape[0], 3, 3))
    for letter in order.lower():
        axis = _AXES[letter]
        R = elementary_rotations(axis, angles[:, axis]) @ R
    return R


def _floats(words: list[str], count: int, path: str, line: int, what: str) -> np.ndarray:
    if len(words) != count:
        raise InputFileError(path, f"expected {count} numbers for {what}, got {len(words)}",
                             line=line, field=what)
    try:
        values = np.array([float(w) for w in words])
    except ValueError:
        raise InputFileError(path, f"expected numbers for {what}, got {' '.join(words)[:40]!r}",
                             line=line, field=what) from None
    if not np.all(np.isfinite(values)):
        raise InputFileError(path, f"non-finite value for {what}", line=line, field=what)
    return values


def _order(word: str, path: str, line: int, what: str) -> str:
    if sorted(word.lower()) != ["x", "y", "z"]:
        raise InputFileError(path, f"expected an axis order like XYZ for {what}, got {word!r}",
                             line=line, field=what)
    return word.upper()


def _parse_asf(text: str, path: str) -> _Skeleton:
    skeleton = _Skeleton()
    section = None
    bone: _Bone | None = None
    in_hierarchy_block = False
    seen: set[str] = set()
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        words = line.split()
        if words[0].startswith(":"):
            if bone is not None:
                raise InputFileError(path, f"bone {bone.name!r} not closed with 'end'",
                                     line=number, field="bonedata")
            section = words[0][1:].lower()
            seen.add(section)
            continue
        key = words[0].lower()
        if section == "units":
            if key == "length":
                value = _floats(words[1:], 1, path, number, "units length")[0]
                if value <= 0:
                    raise InputFileError(path, "units length must be > 0", line=number,
                                         field="units")
                skeleton.length_unit = float(value)
            elif key == "angle":
                unit = words[1].lower() if len(words) > 1 else ""
                if unit not in ("deg", "rad"):
                    raise InputFileError(path, f"expected angle deg or rad, got {unit!r}",
                                         line=number, field="units")
                skeleton.angle_unit = unit
        elif section == "root":
            if key == "order":
                order = [w.upper() for w in words[1:]]
                allowed = {"TX", "TY", "TZ", "RX", "RY", "RZ"}
                if not order or not set(order) <= allowed or len(set(order)) != len(order):
                    raise InputFileError(path, f"expected root order of TX TY TZ RX RY RZ, got "
                                         f"{' '.join(words[1:])!r}", line=number, field="root")
                skeleton.root_order = order
            elif key == "axis":
                skeleton.root_axis_order = _order(words[1] if len(words) > 1 else "", path,
                                                  number, "root axis")
            elif key == "position":
                skeleton.root_position = _floats(words[1:], 3, path, number, "root position")
            elif key == "orientation":
                skeleton.root_orientation = _floats(words[1:], 3, path, number,
                                                    "root orientation")
        elif section == "bonedata":
            if key == "begin":
                if bone is not None:
                    raise InputFileError(path, "nested 'begin' in bonedata", line=number,
                                         field="bonedata")
                bone = _Bone(name="", line=number)
            elif bone is None:
                raise InputFileError(path, f"expected 'begin' in bonedata, got {words[0]!r}",
                                     line=number, field="bonedata")
            elif key == "end":
                if not bone.name or bone.direction is None or bone.length is None:
                    raise InputFileError(path, "bone needs name, direction and length",
                                         line=bone.line, field="bonedata")
                if bone.name in skeleton.bones or bone.name == "root":
                    raise InputFileError(path, f"duplicate bone name {bone.name!r}",
                                         line=bone.line, field="bonedata")
                skeleton.bones[bone.name] = bone
                bone = None
            elif key == "name":
                if len(words) != 2:
                    raise InputFileError(path, "expected 'name <bone>'", line=number,
                                         field="bonedata")
                bone.name = words[1]
            elif key == "direction":
                direction = _floats(words[1:], 3, path, number, "bone direction")
                norm = float(np.linalg.norm(direction))
                bone.direction = direction / norm if norm > 0 else direction
            elif key == "length":
                bone.length = float(_floats(words[1:], 1, path, number, "bone length")[0])
                if bone.length < 0:
                    raise InputFileError(path, "bone length must be >= 0", line=number,
                                         field="bonedata")
            elif key == "axis":
                bone.axis = _floats(words[1:4], 3, path, number, "bone axis")
                bone.axis_order = _order(words[4] if len(words) > 4 else "", path, number,
                                         "bone axis")
            elif key == "dof":
                dofs = [w.lower() for w in words[1:]]
                for dof in dofs:
                    if dof not in ("rx", "ry", "rz"):
                        raise InputFileError(path, f"unsupported dof {dof!r} of bone "
                                             f"{bone.name!r}; expected rx, ry, rz",
                                             line=number, field="bonedata")
                if len(set(dofs)) != len(dofs):
                    raise InputFileError(path, "repeated dof", line=number, field="bonedata")
                bone.dofs = dofs
            # id, limits and their continuation lines are not needed.
        elif section == "hierarchy":
            if key == "begin":
                in_hierarchy_block = True
            elif key == "end":
                in_hierarchy_block = False
            elif in_hierarchy_block:
                parent = words[0]
                if parent != "root" and parent not in skeleton.bones:
                    raise InputFileError(path, f"hierarchy names unknown bone {parent!r}",
                                         line=number, field="hierarchy")
                for child in words[1:]:
                    if child not in skeleton.bones:
                        raise InputFileError(path, f"hierarchy names unknown bone {child!r}",
                                             line=number, field="hierarchy")
                    if skeleton.bones[child].parent is not None:
                        raise InputFileError(path, f"bone {child!r} has two parents",
                                             line=number, field="hierarchy")
                    skeleton.bones[child].parent = parent
    if bone is not None:
        raise InputFileError(path, f"truncated bonedata: bone {bone.name!r} has no 'end'",
                             field="bonedata")
    for needed in ("root", "bonedata", "hierarchy"):
        if needed not in seen:
            raise InputFileError(path, f"not an ASF skeleton: missing :{needed} section",
                                 field=needed)
    # Parents before children, starting from the root.
    children: dict[str, list[str]] = {"root": []}
    for name, b in skeleton.bones.items():
        if b.parent is None:
            raise InputFileError(path, f"bone {name!r} is not in the hierarchy", line=b.line,
                                 field="hierarchy")
        children.setdefault(b.parent, []).append(name)
    queue = ["root"]
    while queue:
        current = queue.pop(0)
        for child in children.get(current, []):
            skeleton.order.append(child)
            queue.append(child)
    if len(skeleton.order) != len(skeleton.bones):
        raise InputFileError(path, "hierarchy has a cycle", field="hierarchy")
    return skeleton


def _parse_amc(text: str, path: str, skeleton: _Skeleton
               ) -> tuple[dict[str, np.ndarray], int, str]:
    """Per-bone (N, dofs) arrays (root: N, len(root order)) in file units, and the AMC's
    angle unit (its ``:DEGREES``/``:RADIANS`` line, else the ASF's)."""
    widths = {"root": len(skeleton.root_order)}
    widths.update({n: len(b.dofs) for n, b in skeleton.bones.items() if b.dofs})
    frames: list[dict[str, list[str]]] = []
    frame_lines: list[int] = []
    angle_override: str | None = None
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith(":"):
            flag = line.upper()
            if flag.startswith(":DEG"):
                angle_override = "deg"
            elif flag.startswith(":RAD"):
                angle_override = "rad"
            continue
        words = line.split()
        if len(words) == 1 and words[0].isdigit():
            frames.append({})
            frame_lines.append(number)
            continue
        if not frames:
            raise InputFileError(path, f"expected a frame number before {words[0]!r}",
                                 line=number, field="AMC")
        name = words[0]
        if name not in widths:
            known = "no dofs" if name in skeleton.bones else "not in the ASF skeleton"
            raise InputFileError(path, f"bone {name!r} in AMC is {known}", line=number,
                                 field="AMC")
        if name in frames[-1]:
            raise InputFileError(path, f"bone {name!r} twice in frame", line=number,
                                 field="AMC")
        if len(words) - 1 != widths[name]:
            raise InputFileError(path, f"bone {name!r} has {len(words) - 1} values, expected "
                                 f"{widths[name]}", line=number, field="AMC")
        frames[-1][name] = words[1:]
    if not frames:
        raise InputFileError(path, "zero frames; expected frame numbers followed by bone "
                             "values", field="AMC")
    data = {name: np.zeros((len(frames), width)) for name, width in widths.items()}
    for f, frame in enumerate(frames):
        missing = [n for n in widths if n not in frame]
        if missing:
            raise InputFileError(path, f"frame is missing bones {missing[:5]}",
                                 line=frame_lines[f], field="AMC")
        for name in widths:
            try:
                data[name][f] = [float(v) for v in frame[name]]
            except ValueError:
                raise InputFileError(path, f"non-numeric value for bone {name!r}",
                                     line=frame_lines[f], field="AMC") from None
            if not np.all(np.isfinite(data[name][f])):
                raise InputFileError(path, f"non-finite value for bone {name!r}",
                                     line=frame_lines[f], field="AMC")
    return data, len(frames), angle_override or skeleton.angle_unit


def read_asf_amc(asf_path: str | PathLike[str], amc_path: str | PathLike[str], *,
                 frame_time: float = DEFAULT_AMC_FRAME_TIME,
                 length_scale: float | None = None) -> MotionClip:
    """Read an ASF skeleton and an AMC motion into world joint positions (z up, metres).

    Args:
        asf_path: The ``.asf`` skeleton.
        amc_path: The ``.amc`` motion.
        frame_time: Time between frames [s] (AMC stores none; CMU is 120 Hz).
        length_scale: Metres per ASF length unit; default ``0.0254 / (:units length)``.

    Raises:
        InputFileError: A file is missing or malformed.
        ConfigError: ``frame_time`` or ``length_scale`` is not positive.
    """
    if not math.isfinite(frame_time) or frame_time <= 0:
        raise ConfigError(f"frame_time must be > 0 [s], got {frame_time}")
    if length_scale is not None and (not math.isfinite(length_scale) or length_scale <= 0):
        raise ConfigError(f"length_scale must be > 0 [m/unit], got {length_scale}")
    asf_source, amc_source = str(asf_path), str(amc_path)
    skeleton = _parse_asf(read_text_file(asf_path, "ASF skeleton"), asf_source)
    data, num_frames, amc_angle_unit = _parse_amc(read_text_file(amc_path, "AMC motion"),
                                                  amc_source, skeleton)
    scale = _INCH / skeleton.length_unit if length_scale is None else float(length_scale)
    asf_to_rad = math.pi / 180.0 if skeleton.angle_unit == "deg" else 1.0  # axis, orientation
    to_rad = math.pi / 180.0 if amc_angle_unit == "deg" else 1.0  # AMC values

    root_values = data["root"]
    translation = np.broadcast_to(skeleton.root_position, (num_frames, 3)).copy()
    root_angles = np.zeros((num_frames, 3))
    for k, channel in enumerate(skeleton.root_order):
        axis = _AXES[channel[1].lower()]
        if channel[0] == "T":
            translation[:, axis] = root_values[:, k]
        else:
            root_angles[:, axis] = root_values[:, k] * to_rad
    C_root = _euler(skeleton.root_orientation[None, :] * asf_to_rad, skeleton.root_axis_order)[0]
    world_R = {"root": C_root @ _euler(root_angles, skeleton.root_axis_order) @ C_root.T}
    world_p = {"root": translation}
    for name in skeleton.order:
        bone = skeleton.bones[name]
        C = _euler(bone.axis[None, :] * asf_to_rad, bone.axis_order)[0]
        angles = np.zeros((num_frames, 3))
        for k, dof in enumerate(bone.dofs):
            angles[:, _AXES[dof[1]]] = data[name][:, k] * to_rad
        L = world_R[bone.parent] @ C @ _euler(angles, bone.axis_order) @ C.T
        world_R[name] = L
        world_p[name] = world_p[bone.parent] + L @ (bone.direction * bone.length)
    names = ("root", *skeleton.order)
    index = {n: i for i, n in enumerate(names)}
    positions = np.stack([world_p[n] for n in names], axis=1) * scale
    check_joint_positions(positions, amc_source, field="AMC")
    return MotionClip(
        joint_names=names,
        parents=(-1, *(index[skeleton.bones[n].parent] for n in skeleton.order)),
        positions=positions @ Y_UP_TO_Z_UP.T,
        frame_time=frame_time,
        source=amc_source,
        rig="asf",
    )
