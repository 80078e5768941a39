"""Mocap readers and the human -> robot reference pipeline (paper section IV).

Readers (:func:`read_motion`, :func:`read_bvh`, :func:`read_deepmimic`,
:func:`read_asf_amc`) return a :class:`MotionClip` of world joint positions in the robot
convention (z up, metres). :func:`make_reference_trajectory` maps a clip's joints to the
task descriptors (:class:`JointMap`), low-pass filters, scales to the robot
(:class:`RobotDimensions`) and interpolates into Drake trajectories.
"""

from cclik_drake.motion.asf_amc import read_asf_amc
from cclik_drake.motion.bvh import Y_UP_TO_Z_UP, parse_bvh, read_bvh
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.deepmimic import read_deepmimic
from cclik_drake.motion.descriptors import DESCRIPTORS, SEGMENTS
from cclik_drake.motion.filtering import DEFAULT_CUTOFF_HZ, lowpass_zero_phase
from cclik_drake.motion.joint_map import (
    BUILTIN_JOINT_MAPS,
    JointMap,
    descriptor_positions,
    detect_joint_map,
    load_joint_map,
)
from cclik_drake.motion.reading import SUPPORTED_EXTENSIONS, read_motion
from cclik_drake.motion.reference import ReferenceTrajectory, make_reference_trajectory
from cclik_drake.motion.scaling import RobotDimensions, scale_to_robot

__all__ = [
    "BUILTIN_JOINT_MAPS",
    "DEFAULT_CUTOFF_HZ",
    "DESCRIPTORS",
    "SEGMENTS",
    "SUPPORTED_EXTENSIONS",
    "Y_UP_TO_Z_UP",
    "JointMap",
    "MotionClip",
    "ReferenceTrajectory",
    "RobotDimensions",
    "descriptor_positions",
    "detect_joint_map",
    "load_joint_map",
    "lowpass_zero_phase",
    "make_reference_trajectory",
    "parse_bvh",
    "read_asf_amc",
    "read_bvh",
    "read_deepmimic",
    "read_motion",
    "scale_to_robot",
]
