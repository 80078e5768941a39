"""Scale human descriptor motion to the robot's dimensions (paper section IV).

Scheme: per-segment scaling of the human's limb vectors to the robot's link lengths,
anchored at the waist and at the robot's initial pose. With human descriptor positions
``h_d(t)`` (in :data:`DESCRIPTORS` order) and the robot's neutral positions ``r0_d``:

1. Heading (``align_heading``): rotate the whole human motion about the vertical axis so
   the human's initial facing, ``forward = (h_left_shoulder - h_right_shoulder) x z`` at
   frame 0 normalised in the horizontal plane, matches the robot's, computed the same way
   from its neutral shoulders (+x for a robot facing +x).
2. Waist: ``r_waist(t) = r0_waist + s (h_waist(t) - h_waist(0))`` with
   ``s = |r0_neck - r0_waist| / median_t |h_neck - h_waist|`` (trunk-length ratio): root
   translation, vertical bobbing and turning follow the human, scaled, while the absolute
   height comes from the robot (the CC clips do not even carry the absolute hip height).
3. Chain, parents first: ``r_child = r_parent + L_robot(parent, child) unit(h_child -
   h_parent)`` for waist -> neck -> each shoulder -> elbow -> wrist, where
   ``L_robot(parent, child) = |r0_child - r0_parent|`` (the neck -> shoulder "link" is
   simply the distance between those two robot frames). Every robot reference therefore
   keeps the robot's segment lengths exactly and only the human's directions.

A human segment of zero length in some frame (degenerate) takes the previous frame's
direction, or the robot's neutral direction in the first frame, so no NaN can appear.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.descriptors import DESCRIPTORS, SEGMENTS

__all__ = ["RobotDimensions", "heading_alignment", "scale_to_robot", "trunk_scale"]

_log = logging.getLogger(__name__)

_DEGENERATE = 1e-9  # [m] human segments shorter than this have no usable direction
_INDEX = {name: i for i, name in enumerate(DESCRIPTORS)}
_Z = np.array([0.0, 0.0, 1.0])


def _facing(left_shoulder: np.ndarray, right_shoulder: np.ndarray) -> np.ndarray | None:
    """Horizontal unit forward vector ``(left - right) x z``, or None if undefined."""
    forward = np.cross(np.asarray(left_shoulder) - np.asarray(right_shoulder), _Z)
    forward[2] = 0.0
    norm = float(np.linalg.norm(forward))
    return forward / norm if norm > 1e-9 else None


@dataclass(frozen=True, eq=False)  # array fields: compare by identity
class RobotDimensions:
    """The robot's descriptor positions at its initial pose, and the lengths they imply.

    Attributes:
        neutral_positions: Descriptor -> (3,) world position [m] at the initial pose, for
            every name in :data:`DESCRIPTORS`.
    """

    neutral_positions: Mapping[str, np.ndarray]

    def __post_init__(self) -> None:
        missing = [d for d in DESCRIPTORS if d not in self.neutral_positions]
        unknown = [d for d in self.neutral_positions if d not in DESCRIPTORS]
        if missing or unknown:
            raise ConfigError(f"RobotDimensions needs exactly the descriptors {DESCRIPTORS}; "
                              f"missing {missing}, unknown {unknown}")
        positions = {}
        for name in DESCRIPTORS:
            p = np.array(self.neutral_positions[name], dtype=np.float64).reshape(-1)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise ConfigError(f"neutral position of {name!r} must be 3 finite numbers [m]")
            p.setflags(write=False)
            positions[name] = p
        object.__setattr__(self, "neutral_positions", positions)
        if self.segment_length("waist", "neck") <= 1e-6:
            raise ConfigError("robot waist and neck coincide; the trunk length must be > 0")

    def segment_length(self, parent: str, child: str) -> float:
        """Distance between two descriptors at the initial pose [m]."""
        return float(np.linalg.norm(self.neutral_positions[child]
                                    - self.neutral_positions[parent]))

    @property
    def segment_lengths(self) -> dict[tuple[str, str], float]:
        """[m] Length of every chain segment of :data:`SEGMENTS` (parent, child)."""
        return {segment: self.segment_length(*segment) for segment in SEGMENTS}

    @property
    def trunk_length(self) -> float:
        """[m] Waist -> neck distance."""
        return self.segment_length("waist", "neck")

    @property
    def forward(self) -> np.ndarray:
        """Horizontal unit facing direction from the neutral shoulders (+x if undefined)."""
        forward = _facing(self.neutral_positions["left_shoulder"],
                          self.neutral_positions["right_shoulder"])
        return np.array([1.0, 0.0, 0.0]) if forward is None else forward


def _check_human(human: np.ndarray) -> np.ndarray:
    human = np.asarray(human, dtype=np.float64)
    if human.ndim != 3 or human.shape[1:] != (len(DESCRIPTORS), 3) or human.shape[0] < 1:
        raise ConfigError(f"human positions must be (N, {len(DESCRIPTORS)}, 3) in "
                          f"DESCRIPTORS order, got {human.shape}")
    if not np.all(np.isfinite(human)):
        raise ConfigError("human positions must be finite")
    return human


def heading_alignment(human: np.ndarray, robot: RobotDimensions) -> np.ndarray:
    """(3, 3) rotation about z turning the human's frame-0 facing onto the robot's.

    The identity when the human's facing is undefined (shoulders vertically aligned).
    """
    human = _check_human(human)
    forward = _facing(human[0, _INDEX["left_shoulder"]], human[0, _INDEX["right_shoulder"]])
    if forward is None:
        _log.warning("human facing undefined at frame 0; heading not aligned")
        return np.eye(3)
    target = robot.forward
    angle = math.atan2(target[1], target[0]) - math.atan2(forward[1], forward[0])
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def trunk_scale(human: np.ndarray, robot: RobotDimensions) -> float:
    """Trunk-length ratio ``s`` = robot waist->neck / median human waist->neck."""
    human = _check_human(human)
    lengths = np.linalg.norm(human[:, _INDEX["neck"]] - human[:, _INDEX["waist"]], axis=1)
    human_trunk = float(np.median(lengths))
    if human_trunk <= _DEGENERATE:
        raise ConfigError("human waist and neck coincide; cannot scale the trunk")
    return robot.trunk_length / human_trunk


def _unit_directions(vectors: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """(N, 3) unit vectors; degenerate rows repeat the previous valid row (first: fallback)."""
    norms = np.linalg.norm(vectors, axis=1)
    valid = norms > _DEGENERATE
    units = np.vstack([fallback[None, :], vectors / np.where(valid, norms, 1.0)[:, None]])
    valid = np.concatenate([[True], valid])
    source = np.maximum.accumulate(np.where(valid, np.arange(len(valid)), 0))
    return units[source][1:]


def scale_to_robot(human: np.ndarray, robot: RobotDimensions, *,
                   align_heading: bool = True) -> np.ndarray:
    """Scale human descriptor positions to the robot (scheme in the module docstring).

    Args:
        human: (N, 8, 3) human descriptor world positions [m], :data:`DESCRIPTORS` order.
        robot: The robot's neutral descriptor positions.
        align_heading: Turn the human about z so its initial facing is the robot's.

    Returns:
        (N, 8, 3) robot descriptor references [m], :data:`DESCRIPTORS` order, each segment
        exactly as long as the robot's.

    Raises:
        ConfigError: Wrong shape, non-finite values or a degenerate human trunk.
    """
    human = _check_human(human)
    if align_heading:
        human = human @ heading_alignment(human, robot).T
    s = trunk_scale(human, robot)
    out = np.empty_like(human)
    waist = _INDEX["waist"]
    out[:, waist] = robot.neutral_positions["waist"] + s * (human[:, waist] - human[0, waist])
    for parent, child in SEGMENTS:
        i, j = _INDEX[parent], _INDEX[child]
        neutral = robot.neutral_positions[child] - robot.neutral_positions[parent]
        length = float(np.linalg.norm(neutral))
        fallback = neutral / length if length > 0 else _Z
        directions = _unit_directions(human[:, j] - human[:, i], fallback)
        out[:, j] = out[:, i] + length * directions
    return out
