"""Joint maps: which joint of a mocap rig stands for each robot task descriptor.

Built-in maps (all verified on the shared clips: left is on the person's left, see
``tests/motion/test_joint_map.py``):

* ``cc`` (Character Creator export): the pelvis is ``CC_Base_Hip`` rather than
  ``CC_Base_Waist``: the root sits at hip-joint height at the centre of the pelvis, the
  same anatomical point as the classic rig's ``Hips`` and DeepMimic's ``root``, so trunk
  lengths (waist -> neck) are comparable across rigs; ``CC_Base_Waist`` is 8 cm higher,
  on the lumbar spine. The shoulder is ``CC_Base_*_Upperarm`` (the glenohumeral joint at
  the end of ``CC_Base_*_Clavicle``).
* ``cmu`` (classic CMU BVH): here ``LeftShoulder`` *is* the glenohumeral joint (the
  clavicle is ``LeftCollar``, zero offset from the chest; ``LeftShoulder`` is 17 cm
  lateral and ``LeftElbow`` 24 cm below it), so the README's ``LeftShoulder`` /
  ``LeftElbow`` / ``LeftWrist`` are right. The neck is ``Neck`` (at shoulder height, like
  CC's ``CC_Base_NeckTwist01`` and DeepMimic's ``neck``) rather than ``lowerneck``, which
  is 9 cm lower at the top of the chest.
* ``deepmimic`` (humanoid3d character): its own joint names.
* ``asf`` (CMU ASF/AMC, joints at bone end points): ``root``, the end of ``lowerneck``,
  and the ends of ``*clavicle`` (shoulder), ``*humerus`` (elbow), ``*radius`` (wrist).
* ``synthetic``: the identity, joints named like the descriptors.

A YAML joint map file looks like::

    rig: my_rig
    joints: {waist: Hips, neck: Neck, left_shoulder: LeftArm, ...}   # all 8 descriptors
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from os import PathLike

import numpy as np
import yaml

from cclik_drake.exceptions import InputFileError, JointMapError
from cclik_drake.motion.clip import MotionClip, close_matches_hint, read_text_file
from cclik_drake.motion.descriptors import DESCRIPTORS

__all__ = [
    "BUILTIN_JOINT_MAPS",
    "DESCRIPTORS",
    "JointMap",
    "descriptor_positions",
    "detect_joint_map",
    "load_joint_map",
]


@dataclass(frozen=True)
class JointMap:
    """Which joint of a rig tracks each descriptor.

    Attributes:
        rig: Name of the rig (e.g. ``"cc"``).
        joints: Descriptor name -> joint name in the clip.
        source: The YAML file the map was read from (``""`` for a built-in map); named
            in errors about the map.
    """

    rig: str
    joints: dict[str, str]
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        unknown = [k for k in self.joints if k not in DESCRIPTORS]
        if unknown:
            raise JointMapError(f"joint map {self.rig!r} has unknown descriptors {unknown}; "
                                f"expected names from {DESCRIPTORS}")
        object.__setattr__(self, "joints", dict(self.joints))

    def joint_for(self, descriptor: str) -> str:
        """The joint name for ``descriptor``.

        Raises:
            JointMapError: The map has no entry for it.
        """
        try:
            return self.joints[descriptor]
        except KeyError:
            raise JointMapError(f"joint map {self.rig!r} has no joint for descriptor "
                                f"{descriptor!r}; it maps {sorted(self.joints)}") from None


def _sided(rig: str, waist: str, neck: str, pattern: dict[str, str]) -> JointMap:
    joints = {"waist": waist, "neck": neck}
    for side, (long, short) in {"left": ("Left", "L"), "right": ("Right", "R")}.items():
        for part, template in pattern.items():
            joints[f"{side}_{part}"] = template.format(Side=long, S=short, s=short.lower())
    return JointMap(rig, {d: joints[d] for d in DESCRIPTORS})


BUILTIN_JOINT_MAPS: dict[str, JointMap] = {
    "cc": _sided("cc", "CC_Base_Hip", "CC_Base_NeckTwist01", {
        "shoulder": "CC_Base_{S}_Upperarm", "elbow": "CC_Base_{S}_Forearm",
        "wrist": "CC_Base_{S}_Hand"}),
    "cmu": _sided("cmu", "Hips", "Neck", {
        "shoulder": "{Side}Shoulder", "elbow": "{Side}Elbow", "wrist": "{Side}Wrist"}),
    "deepmimic": JointMap("deepmimic", {d: ("root" if d == "waist" else d)
                                        for d in DESCRIPTORS}),
    "asf": _sided("asf", "root", "lowerneck", {
        "shoulder": "{s}clavicle", "elbow": "{s}humerus", "wrist": "{s}radius"}),
    "synthetic": JointMap("synthetic", {d: d for d in DESCRIPTORS}),
}
"""Joint maps of the rigs the readers know, keyed by :attr:`MotionClip.rig`."""


def detect_joint_map(clip: MotionClip) -> JointMap:
    """The built-in map for ``clip``: by its rig, else the first whose joints all exist.

    Raises:
        JointMapError: No built-in map fits; lists the known rigs.
    """
    names = set(clip.joint_names)
    candidates = [BUILTIN_JOINT_MAPS[clip.rig]] if clip.rig in BUILTIN_JOINT_MAPS else []
    candidates += [m for m in BUILTIN_JOINT_MAPS.values() if m not in candidates]
    for joint_map in candidates:
        if set(joint_map.joints.values()) <= names:
            return joint_map
    raise JointMapError(
        f"no built-in joint map fits {clip.source} (rig {clip.rig}, root "
        f"{clip.joint_names[0]!r}); known rigs: {', '.join(BUILTIN_JOINT_MAPS)}; "
        "pass a joint map YAML file {rig: ..., joints: {waist: ..., ...}}")


def load_joint_map(path: str | PathLike[str]) -> JointMap:
    """Read a joint map YAML file ``{rig: name, joints: {descriptor: joint, ...}}``.

    Raises:
        InputFileError: The file is missing or invalid, names an unknown descriptor or
            lacks one (the message names the file and the key).
    """
    text = read_text_file(path, "joint map YAML file")
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        line = None if mark is None else mark.line + 1
        problem = getattr(error, "problem", None) or "syntax error"
        raise InputFileError(path, f"invalid YAML: {problem}", line=line) from None
    if not isinstance(document, dict):
        raise InputFileError(path, "expected a mapping {rig: ..., joints: {...}}")
    unknown_top = [k for k in document if k not in ("rig", "joints")]
    if unknown_top:
        raise InputFileError(path, f"unknown key {unknown_top[0]!r}; expected rig and joints",
                             field=str(unknown_top[0]))
    rig = document.get("rig", "custom")
    if not isinstance(rig, str) or not rig:
        raise InputFileError(path, "rig must be a non-empty string", field="rig")
    joints = document.get("joints")
    if not isinstance(joints, dict):
        raise InputFileError(path, "expected joints: {descriptor: joint name, ...}",
                             field="joints")
    for key, value in joints.items():
        if key not in DESCRIPTORS:
            raise InputFileError(path, f"unknown descriptor {key!r}; "
                                 f"{close_matches_hint(str(key), DESCRIPTORS)}",
                                 field=f"joints.{key}")
        if not isinstance(value, str) or not value:
            raise InputFileError(path, f"joint name for {key!r} must be a non-empty string",
                                 field=f"joints.{key}")
    missing = [d for d in DESCRIPTORS if d not in joints]
    if missing:
        raise InputFileError(path, f"missing descriptor {missing[0]!r}; every one of "
                             f"{', '.join(DESCRIPTORS)} needs a joint",
                             field=f"joints.{missing[0]}")
    return JointMap(rig, {d: joints[d] for d in DESCRIPTORS}, source=str(path))


def descriptor_positions(clip: MotionClip, joint_map: JointMap,
                         names: Sequence[str] = DESCRIPTORS) -> np.ndarray:
    """World positions of the descriptors' joints.

    Args:
        clip: The motion.
        joint_map: Descriptor -> joint name.
        names: Descriptors to return, in this order.

    Returns:
        (N, len(names), 3) positions [m].

    Raises:
        JointMapError: A descriptor is unmapped or its joint is not in the clip (the
            message names the map's file, if any, the joint, and lists close matches).
    """
    indices = []
    for descriptor in names:
        joint = joint_map.joint_for(descriptor)
        if joint not in clip.joint_names:
            where = f"{joint_map.source} [joints.{descriptor}]: " if joint_map.source else ""
            raise JointMapError(
                f"{where}joint {joint!r} (descriptor {descriptor}, map {joint_map.rig!r}) not "
                f"in {clip.source}; {close_matches_hint(joint, clip.joint_names)}")
        indices.append(clip.joint_names.index(joint))
    return np.array(clip.positions[:, indices, :])
