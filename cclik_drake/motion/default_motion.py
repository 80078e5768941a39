"""The embedded default motion: a synthetic boxing / arm-folding / twisting upper-body clip.

The project cannot redistribute the CMU motion-capture clips, so the default reference is
authored in code. It is **synthetic**: no performer was recorded. It imitates the kind of
motion the paper retargets (a CMU boxing sequence with "considerable amount of
self-collisions between the two hands and the torso", section V) on a human-proportioned
(~1.75 m adult) model of the eight upper-body descriptors of the paper's Fig 2.

Construction: keyframes of joint *angles* of a simple human model (waist translation;
torso yaw, pitch and roll about the waist; per arm a 3-DOF shoulder and a 1-DOF elbow)
are interpolated with C2 quintic Hermite segments (shape-preserving slopes, zero
acceleration at every keyframe, zero velocity at both ends) and mapped to positions by
forward kinematics, so every segment length is exactly constant and the motion is
smooth. Segment lengths [m]: waist-neck 0.50, neck-shoulder 0.187, upper arm 0.29,
forearm 0.26. World frame: z up, the performer faces +x, left is +y, the waist (pelvis
centre) is 1.0 m above the floor at the neutral stance.

Timeline (12 s; played at any frame rate, 60 Hz by default):

=============  ==========================================================================
time [s]       content
=============  ==========================================================================
0.0 - 0.9      neutral stance (arms down, left arm on +y), rise into a boxing guard
0.9 - 1.45     left jab (torso yaw -18 deg, arm fully extended at shoulder height)
1.45 - 2.1     right cross (torso yaw +35 deg)
2.1 - 3.1      left hook: wind-up to the side, then the fist sweeps across in front of
               the face (torso yaw -35 deg) past the right glove held before the chin;
               the wrists pass within 5 cm of each other
3.1 - 4.2      right uppercut: the fist dips to the belly and rises close along the
               sternum (the wrist passes 9 cm from the waist-neck axis) to the chin
4.2 - 4.7      guard, then the hands are lowered in front of the belly
4.7 - 7.0      arms fold across the chest: the forearms cross in an X in front of the
               sternum, then each hand grips the opposite upper arm, forearms stacked
               against the chest; the folded torso sways +12 / -10 deg
7.0 - 9.35     torso twist, arms following: yaw +80 deg (the right hand wraps across the
               front to the left flank, the left hand swings behind the back), facing
               front with the arms flung out, yaw -80 deg (mirrored), front again
9.35 - 11.35   hands beside / behind the hips: the right hand crosses the front to the
               left hip while the left hand reaches behind the back towards the right
               hip; the right hand swings round its own hip to the back; both wrists
               cross behind the lower back (about 5 cm apart), then uncross
11.35 - 12.0   return to the neutral stance and hold
=============  ==========================================================================

The reference deliberately brushes the performer's own body: the fists pass within
5-10 cm of the chest surface, wrists cross each other, and at a few frames a wrist comes
within 10 cm of the waist-neck axis (a synthetic performer has no flesh to stop it).
Retargeted without constraints onto a humanoid whose torso is bulkier than a human's,
the hands and forearms therefore collide with the torso and with each other.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import PchipInterpolator

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.descriptors import DESCRIPTORS

__all__ = ["DEFAULT_MOTION_NAME", "JOINT_NAMES", "PARENTS", "default_motion_clip"]

DEFAULT_MOTION_NAME = "default"
"""Name under which the embedded motion is selected (``--motion default``)."""

JOINT_NAMES: tuple[str, ...] = DESCRIPTORS
"""The eight upper-body descriptors (paper Fig 2), in clip order."""

PARENTS: tuple[int, ...] = (-1, 0, 1, 1, 2, 3, 4, 5)
"""Parent index of each joint of :data:`JOINT_NAMES` (-1: root)."""

# --- Human model (about 1.75 m adult) -------------------------------------------------
# Waist (pelvis centre) in world at the neutral stance [m].
_WAIST_HEIGHT = 1.00
# Waist -> neck (base of the neck) along the torso z axis [m].
_TORSO_LENGTH = 0.50
# Neck -> left shoulder in the torso frame [m]; the right side is mirrored in y.
_SHOULDER_OFFSET = np.array([0.0, 0.18, -0.05])
# Shoulder -> elbow and elbow -> wrist [m].
_UPPER_ARM_LENGTH = 0.29
_FOREARM_LENGTH = 0.26

# --- Keyframes ------------------------------------------------------------------------
# Columns: time [s]; waist offset from (0, 0, _WAIST_HEIGHT) along x (forward) and z [m];
# torso yaw, pitch (forward lean), roll (lean to the right) [deg]; then for the left and
# the right arm: shoulder flexion (raise forward), abduction (raise sideways; negative
# crosses the midline), internal rotation, elbow flexion (0 = straight) [deg]. Arm angles
# have the same meaning on both sides (the right arm is the mirror image of the left).
_KEYFRAMES: tuple[tuple[float, ...], ...] = (
    # t     wx    wz    yaw pt  rl  L flex abd   rot    elbow  R flex abd   rot    elbow
    # neutral stance
    (    0,    0,     0,   0,  0,  0,     8,    10,     0,    15,     8,    10,     0,    15),
    # neutral (hold)
    (  0.4,    0,     0,   0,  0,  0,     8,    10,     0,    15,     8,    10,     0,    15),
    # guard
    (  0.9,    0, -0.02,   0,  5,  0,  22.2,  -4.7,  22.2, 133.7,  22.2,  -4.7,  22.2, 133.7),
    # left jab extended
    ( 1.15, 0.03, -0.02, -18,  6,  0,  87.7,   9.4,  15.5,    21,  22.2,  -4.7,  22.2, 133.7),
    # guard
    ( 1.45,    0, -0.02,   0,  5,  0,  22.2,  -4.7,  22.2, 133.7,  22.2,  -4.7,  22.2, 133.7),
    # right cross extended
    ( 1.75, 0.04, -0.03,  35,  8,  0,  22.2,  -4.7,  22.2, 133.7,    84,  23.7,   0.6,  30.8),
    # guard
    (  2.1,    0, -0.02,   0,  5,  0,  22.2,  -4.7,  22.2, 133.7,  22.2,  -4.7,  22.2, 133.7),
    # left hook wind-up
    ( 2.45,    0, -0.03,  15,  5,  0,  22.9,  75.7,  14.8, 109.8,  29.4,  -5.9,  23.2, 123.7),
    # left hook impact, right glove in front of the chin
    (  2.8, 0.02, -0.03, -35,  6, -5,  88.2,   9.1,    81,  87.5,  35.1,  -6.2,    23, 116.2),
    # guard
    (  3.1,    0, -0.02, -10,  5,  0,  22.2,  -4.7,  22.2, 133.7,  22.2,  -4.7,  22.2, 133.7),
    # right uppercut dip
    ( 3.35,    0, -0.06,  15, 10,  0,  22.2,  -4.7,  22.2, 133.7,  -0.8,  10.4,  37.5,  86.9),
    # uppercut rising along the sternum
    ( 3.55, 0.01, -0.04,  20,  8,  0,  22.2,  -4.7,  22.2, 133.7,  10.2,   6.5,  68.6,   133),
    # uppercut at the chin
    ( 3.75, 0.02,     0,  25,  2,  0,  22.2,  -4.7,  22.2, 133.7,  58.6, -22.5,  33.4, 126.1),
    # guard
    (  4.2,    0, -0.02,   0,  5,  0,  22.2,  -4.7,  22.2, 133.7,  22.2,  -4.7,  22.2, 133.7),
    # hands lowered in front of the belly
    (  4.7,    0,     0,   0,  2,  0,   3.7,  10.6,  26.9,  87.9,   3.7,  10.6,  26.9,  87.9),
    # wrists crossed in an X in front of the sternum
    (  5.2,    0,     0,   0,  0,  0,  33.9,   0.1,  58.9, 102.4,  24.2,   2.7,  62.8,  96.1),
    # arms folded: hands on the opposite upper arms
    (  5.7,    0,     0,   0,  0,  0,  25.5,  -8.7,    79, 105.6,  18.3,  -5.5,  80.7,  98.6),
    # folded, sway left
    (  6.2,    0,     0,  12,  3,  3,  25.5,  -8.7,    79, 105.6,  18.3,  -5.5,  80.7,  98.6),
    # folded, sway right
    (  6.6,    0,     0, -10,  3, -3,  25.5,  -8.7,    79, 105.6,  18.3,  -5.5,  80.7,  98.6),
    # twist start: forearms in front
    (    7,    0,     0,   0,  0,  0,  25.2,    24,  34.7, 104.5,  25.2,    24,  34.7, 104.5),
    # twist left: right hand wraps to the left flank, left hand behind
    (  7.7,    0,     0,  80,  0,  0, -34.5,  57.6,  96.3,  98.2,  46.7, -17.6,   110,  74.1),
    # facing front, arms flung out
    ( 8.25,    0,     0,   0,  0,  0, -16.7,  73.1,    -1,  89.6, -16.7,  73.1,    -1,  89.6),
    # twist right (mirrored)
    (  8.8,    0,     0, -80,  0,  0,  46.7, -17.6,   110,  74.1, -34.5,  57.6,  96.3,  98.2),
    # facing front, arms flung out
    ( 9.35,    0,     0,   0,  0,  0, -16.7,  73.1,    -1,  89.6, -16.7,  73.1,    -1,  89.6),
    # right hand in front of the left hip, left hand behind towards the right hip
    ( 9.85,    0,     0, -10,  5,  0, -28.5,     8,  83.9,  76.2,  31.2,  -8.4, 101.2,  60.2),
    # right hand swings in front of its own hip
    ( 10.1,    0,     0,  -5,  4,  0, -28.1,   7.1,  83.6,  78.5,   4.2,  31.4,  46.6,  79.1),
    # right hand behind its hip
    ( 10.4,    0,     0,   0,  3,  0, -28.6,   7.7,    82,  82.1, -34.9,  36.2,  56.6,  76.2),
    # wrists crossed behind the lower back
    (10.75,    0,     0,   0,  3,  0, -26.9,   4.3,  77.5,  85.1, -23.5,   1.1,  75.7,    69),
    # crossed, small yaw
    (11.05,    0,     0,  10,  3,  0, -26.5,   2.1,    77,  80.9,   -23,  -1.6,  75.1,  64.1),
    # hands uncrossed behind the hips
    (11.35,    0,     0,   0,  2,  0,   -37,  34.7,  58.8,  77.9,   -37,  34.7,  58.8,  77.9),
    # neutral stance
    ( 11.7,    0,     0,   0,  0,  0,     8,    10,     0,    15,     8,    10,     0,    15),
    # neutral (hold)
    (   12,    0,     0,   0,  0,  0,     8,    10,     0,    15,     8,    10,     0,    15),
)

_DEFAULT_DURATION = 12.0  # [s] length of the keyframed motion

# Column indices of a model state (a keyframe row without its time).
_WAIST_X, _WAIST_Z, _YAW, _PITCH, _ROLL = 0, 1, 2, 3, 4
_LEFT_ARM, _RIGHT_ARM = 5, 9  # first of four arm angle columns
_FIRST_ANGLE = _YAW  # columns from here on are angles


def _rot_x(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about x by angles ``a`` [rad]."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1),
                     np.stack([z, s, c], -1)], -2)


def _rot_y(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about y by angles ``a`` [rad]."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def _rot_z(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about z by angles ``a`` [rad]."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def _arm_points(flex: np.ndarray, abd: np.ndarray, rot: np.ndarray, elbow: np.ndarray,
                side: float) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and wrist of one arm relative to its shoulder, in the torso frame.

    The arm hangs along -z at zero angles. ``R_shoulder = Ry(-flex) Rx(side * abd)
    Rz(-side * rot)``; the elbow flexes the forearm towards the front of the upper arm.

    Args:
        flex, abd, rot, elbow: (N,) angles [rad].
        side: +1 for the left arm, -1 for the right arm (mirror in y).

    Returns:
        (N, 3) elbow and (N, 3) wrist positions relative to the shoulder [m].
    """
    R = _rot_y(-flex) @ _rot_x(side * abd) @ _rot_z(-side * rot)  # (N, 3, 3)
    down = np.array([0.0, 0.0, -1.0])
    forearm_local = np.stack([np.sin(elbow), np.zeros_like(elbow), -np.cos(elbow)], -1)
    p_elbow = _UPPER_ARM_LENGTH * (R @ down)
    p_wrist = p_elbow + _FOREARM_LENGTH * np.einsum("nij,nj->ni", R, forearm_local)
    return p_elbow, p_wrist


def _forward_kinematics(state: np.ndarray) -> np.ndarray:
    """Descriptor positions from model states.

    Args:
        state: (N, 13) columns of :data:`_KEYFRAMES` without the time, angles in [rad].

    Returns:
        (N, 8, 3) world positions of :data:`JOINT_NAMES` [m].
    """
    zeros = np.zeros(state.shape[0])
    waist = np.stack([state[:, _WAIST_X], zeros, _WAIST_HEIGHT + state[:, _WAIST_Z]], -1)
    # Torso orientation about the waist (yaw, then forward pitch, then roll); (N, 3, 3).
    R_torso = _rot_z(state[:, _YAW]) @ _rot_y(state[:, _PITCH]) @ _rot_x(state[:, _ROLL])
    neck = waist + _TORSO_LENGTH * R_torso[:, :, 2]
    out = np.empty((state.shape[0], len(JOINT_NAMES), 3))
    out[:, 0] = waist
    out[:, 1] = neck
    for side, col, (i_sh, i_el, i_wr) in ((1.0, _LEFT_ARM, (2, 4, 6)),
                                          (-1.0, _RIGHT_ARM, (3, 5, 7))):
        offset = _SHOULDER_OFFSET * np.array([1.0, side, 1.0])
        shoulder = neck + R_torso @ offset
        p_elbow, p_wrist = _arm_points(*(state[:, col + k] for k in range(4)), side=side)
        out[:, i_sh] = shoulder
        out[:, i_el] = shoulder + np.einsum("nij,nj->ni", R_torso, p_elbow)
        out[:, i_wr] = shoulder + np.einsum("nij,nj->ni", R_torso, p_wrist)
    return out


def _keyframe_states() -> tuple[np.ndarray, np.ndarray]:
    """Keyframe times [s] and (K, 13) states (angles converted to [rad])."""
    table = np.array(_KEYFRAMES, dtype=np.float64)
    times = table[:, 0]
    states = table[:, 1:].copy()
    states[:, _FIRST_ANGLE:] = np.radians(states[:, _FIRST_ANGLE:])
    return times, states


def _smooth_interpolate(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """C2 keyframe interpolation without overshoot at holds.

    Each interval is a quintic Hermite segment matching the keyframe values, the
    shape-preserving (PCHIP) slopes at interior keyframes (zero at both ends and at every
    hold or turning point) and zero acceleration at every keyframe, so position, velocity
    and acceleration are continuous.

    Args:
        times: (K,) strictly increasing keyframe times [s].
        values: (K, M) keyframe values.
        t: (N,) query times [s], clipped to ``[times[0], times[-1]]`` (the end poses are
            held outside).

    Returns:
        (N, M) interpolated values.
    """
    slopes = PchipInterpolator(times, values, axis=0).derivative()(times)
    slopes[0] = 0.0
    slopes[-1] = 0.0
    tc = np.clip(t, times[0], times[-1])
    k = np.clip(np.searchsorted(times, tc, side="right") - 1, 0, len(times) - 2)
    h = (times[k + 1] - times[k])[:, None]
    s = (tc - times[k])[:, None] / h
    s3, s4, s5 = s**3, s**4, s**5
    h_p0 = 1.0 - 10.0 * s3 + 15.0 * s4 - 6.0 * s5
    h_m0 = s - 6.0 * s3 + 8.0 * s4 - 3.0 * s5
    h_m1 = -4.0 * s3 + 7.0 * s4 - 3.0 * s5
    h_p1 = 10.0 * s3 - 15.0 * s4 + 6.0 * s5
    return (h_p0 * values[k] + h_m0 * h * slopes[k] + h_m1 * h * slopes[k + 1]
            + h_p1 * values[k + 1])


def _states_at(t: np.ndarray) -> np.ndarray:
    """(N, 13) model states at times ``t`` [s]; the final pose is held after the end."""
    times, states = _keyframe_states()
    return _smooth_interpolate(times, states, t)


def default_motion_clip(*, frame_rate: float = 60.0,
                        duration: float | None = None) -> MotionClip:
    """The embedded synthetic default motion (see the module docstring for its timeline).

    Args:
        frame_rate: Samples per second [Hz].
        duration: Length of the clip [s]; ``None`` gives the full 12 s motion. Shorter
            values cut the motion; longer values hold the final neutral pose.

    Returns:
        A clip of the eight descriptors with ``source="synthetic:default"`` and
        ``rig="synthetic"``; ``floor(duration * frame_rate) + 1`` frames.

    Raises:
        ConfigError: ``frame_rate`` or ``duration`` is not a positive finite number.
    """
    frame_rate = float(frame_rate)
    if not math.isfinite(frame_rate) or frame_rate <= 0.0:
        raise ConfigError(f"default motion frame_rate must be > 0 [Hz], got {frame_rate}")
    length = _DEFAULT_DURATION if duration is None else float(duration)
    if not math.isfinite(length) or length <= 0.0:
        raise ConfigError(f"default motion duration must be > 0 [s], got {duration}")
    num_frames = int(math.floor(length * frame_rate + 1e-9)) + 1
    t = np.arange(num_frames, dtype=np.float64) / frame_rate
    positions = _forward_kinematics(_states_at(t))
    return MotionClip(
        joint_names=JOINT_NAMES,
        parents=PARENTS,
        positions=positions,
        frame_time=1.0 / frame_rate,
        source=f"synthetic:{DEFAULT_MOTION_NAME}",
        rig="synthetic",
    )
