"""The causal online reference pipeline: filter, scaling, frame faults, rest and resume."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.descriptors import DESCRIPTORS
from cclik_drake.motion.joint_map import BUILTIN_JOINT_MAPS
from cclik_drake.motion.reference import make_reference_trajectory
from cclik_drake.online.online_reference import (
    MODES,
    STATS_FIELDS,
    OnlineReference,
    OnlineReferenceConfig,
    filter_transition,
    stats_dict,
)
from cclik_drake.online.protocol import PoseFrame, encode_pose
from cclik_drake.online.transport import ReceivedDatagram
from tests.online.helpers import clip_frame

H = 1.0 / 200.0  # [s] controller period


def _play(reference, frames_by_step, num_steps, state=None, start_step=0):
    """Run ``num_steps`` updates; ``frames_by_step[k]`` lists what arrives before step k."""
    state = state or reference.initial_state()
    states = []
    for k in range(start_step, start_step + num_steps):
        datagrams = [ReceivedDatagram(encode_pose(f), k * H)
                     for f in frames_by_step.get(k, [])]
        state = reference.update(state, datagrams, k * H)
        states.append(state)
    return states


def _clip_schedule(clip, *, delay_steps: int = 0, skip=(), until: float | None = None):
    """Frames of ``clip`` keyed by the first controller step at/after their time."""
    schedule: dict[int, list[PoseFrame]] = {}
    for i in range(clip.num_frames):
        if i in skip or (until is not None and clip.times[i] > until):
            continue
        k = int(np.ceil(clip.times[i] / H - 1e-9)) + delay_steps
        schedule.setdefault(k, []).append(clip_frame(clip, i))
    return schedule


@pytest.mark.parametrize("zeta", [0.3, 0.7071067811865476, 1.0, 1.0 + 1e-7, 2.0])
@pytest.mark.parametrize("dt", [0.0, 1e-4, 0.005, 0.2])
def test_filter_transition_is_the_matrix_exponential(zeta, dt):
    omega = 2 * np.pi * 6.0
    A = np.array([[0.0, 1.0], [-omega ** 2, -2 * zeta * omega]])
    np.testing.assert_allclose(filter_transition(omega, zeta, dt), expm(A * dt),
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("changes", [
    {"cutoff_hz": 0.0}, {"damping_ratio": -1.0}, {"silence_timeout": 0.0},
    {"resume_blend_time": -0.1}, {"joint_map": "kinect"}, {"max_time_jump": 0.4},
])
def test_invalid_config_is_rejected(robot_dims, changes):
    with pytest.raises(ConfigError):
        OnlineReference(robot_dims, config=OnlineReferenceConfig(**changes))
    with pytest.raises(ConfigError):
        OnlineReference(robot_dims, task_names=("waist", "elbow"))


def test_waiting_reference_is_the_neutral_pose(robot_dims):
    reference = OnlineReference(robot_dims, task_names=("waist", "left_wrist"))
    (state,) = _play(reference, {}, 1)
    position, velocity = reference.task_output(state)
    expected = np.concatenate([robot_dims.neutral_positions["waist"],
                               robot_dims.neutral_positions["left_wrist"]])
    np.testing.assert_allclose(position, expected)
    assert np.all(velocity == 0) and state.mode == "waiting"
    assert stats_dict(reference.stats_vector(state))["mode"] == MODES.index("waiting")
    assert len(reference.stats_vector(state)) == len(STATS_FIELDS)


def test_output_is_causal(robot_dims, default_clip):
    """What arrives after step k never changes the output at or before step k."""
    reference = OnlineReference(robot_dims)
    base = _clip_schedule(default_clip, until=3.0)
    other = {k: list(v) for k, v in base.items()}
    cut = 400  # step 400 = 2.0 s; change every frame after it
    for k in other:
        if k > cut:
            other[k] = [PoseFrame(seq=f.seq, t=f.t, joints={
                n: (p[0] + 0.2, p[1] - 0.1, p[2]) for n, p in f.joints.items()})
                for f in other[k]]
    a = _play(reference, base, 600)
    b = _play(reference, other, 600)
    for k in range(cut + 1):
        np.testing.assert_array_equal(a[k].position, b[k].position)
        np.testing.assert_array_equal(a[k].velocity, b[k].velocity)
    assert not np.allclose(a[599].position, b[599].position)


def test_converges_to_the_offline_reference_after_the_filter_delay(robot_dims, default_clip):
    """Tolerance: 1.5 cm max / 3 mm RMS in position and 0.3 m/s max / 0.05 m/s RMS in
    velocity (peak 3.2 m/s), against the offline reference delayed by the filter's DC
    delay 2ζ/ω plus half a frame period (the sample hold), after a 1 s start-up."""
    reference = OnlineReference(robot_dims)
    num = int(default_clip.duration / H) + 1
    states = _play(reference, _clip_schedule(default_clip), num)
    times = np.arange(num) * H
    online_p = np.array([s.position for s in states])
    online_v = np.array([s.velocity for s in states])
    offline = make_reference_trajectory(default_clip, robot_dims)
    delay = reference.filter_delay + default_clip.frame_time / 2
    offline_p, offline_v = offline.sample(times - delay)
    keep = times > 1.0 + delay
    p_err = np.linalg.norm(online_p[keep] - offline_p[keep], axis=2)
    v_err = np.linalg.norm(online_v[keep] - offline_v[keep], axis=2)
    assert p_err.max() < 0.015 and np.sqrt(np.mean(p_err ** 2)) < 0.003
    assert v_err.max() < 0.3 and np.sqrt(np.mean(v_err ** 2)) < 0.05
    # The online reference keeps the robot's segment lengths exactly, like offline.
    last = online_p[-1]
    for parent, child in (("waist", "neck"), ("left_shoulder", "left_elbow")):
        i, j = DESCRIPTORS.index(parent), DESCRIPTORS.index(child)
        assert np.isclose(np.linalg.norm(last[j] - last[i]),
                          robot_dims.segment_length(parent, child))


def test_velocity_is_the_derivative_of_the_position(robot_dims, default_clip):
    reference = OnlineReference(robot_dims)
    states = _play(reference, _clip_schedule(default_clip, until=4.0), 800)
    p = np.array([s.position for s in states])
    v = np.array([s.velocity for s in states])
    central = (p[2:] - p[:-2]) / (2 * H)
    np.testing.assert_allclose(central[300:], v[1:-1][300:], atol=0.1)


def test_duplicates_late_frames_and_reordering_are_counted_and_ignored(robot_dims,
                                                                       default_clip):
    reference = OnlineReference(robot_dims)
    f = [clip_frame(default_clip, i) for i in range(10)]
    schedule = {0: [f[0]], 4: [f[1], f[1]],  # duplicate (same seq and t)
                8: [f[3], f[2]],  # reordered: f[2] arrives after f[3] -> late
                12: [PoseFrame(seq=3, t=f[4].t, joints=f[4].joints)],  # same seq
                16: [PoseFrame(seq=99, t=f[3].t, joints=f[3].joints)],  # same t
                20: [f[5]], 24: [f[0]]}  # an old frame: late
    states = _play(reference, schedule, 30)
    counts = states[-1].counters
    assert (counts.received, counts.accepted, counts.duplicate, counts.late) == (9, 4, 3, 2)
    assert counts.lost == 2  # seq 2 (late) and 4 (never sent) were not accepted
    assert states[-1].last_seq == 5


def test_dropped_frames_are_counted_and_barely_change_the_reference(robot_dims,
                                                                     default_clip):
    """Lost frames (every 4th, and a burst of 5): the held sample bridges the gaps."""
    reference = OnlineReference(robot_dims)
    skip = {i for i in range(0, 236) if i % 4 == 3} | set(range(100, 105))
    full = _play(reference, _clip_schedule(default_clip, until=4.0), 800)
    lossy = _play(reference, _clip_schedule(default_clip, skip=skip, until=4.0), 800)
    assert lossy[-1].counters.lost == len(skip) and lossy[-1].counters.resumes == 1
    p_full = np.array([s.position for s in full])
    p_lossy = np.array([s.position for s in lossy])
    error = np.linalg.norm(p_full - p_lossy, axis=2)
    # The 100 ms burst falls in the jab (wrist at ~3 m/s): a few cm of lag there only.
    assert error.max() < 0.1 and np.sqrt(np.mean(error ** 2)) < 0.01
    v = np.array([s.velocity for s in lossy])
    steps = np.linalg.norm(np.diff(p_lossy, axis=0), axis=2)
    assert steps.max() < 1.5 * H * np.linalg.norm(v, axis=2).max() + 1e-6


def test_the_filter_integrates_over_the_real_time_step(robot_dims, default_clip):
    """The discretisation is exact: after the last frame, updating at irregular times
    gives the same state as updating every period, at the common times."""
    reference = OnlineReference(robot_dims)
    (regular,) = _play(reference, _clip_schedule(default_clip, until=1.0), 201)[-1:]
    irregular = regular
    t = 1.0
    for k in range(201, 260):
        regular = reference.update(regular, [], k * H)
        if k in (203, 204, 211, 230, 259):  # gaps of 3, 1, 7, 19 and 29 periods
            irregular = reference.update(irregular, [], k * H)
            t = k * H
            np.testing.assert_allclose(irregular.position, regular.position, atol=1e-12)
            np.testing.assert_allclose(irregular.velocity, regular.velocity, atol=1e-10)
    assert t == 259 * H and regular.mode == "tracking"


def test_missing_joints_hold_their_last_value(robot_dims, default_clip):
    reference = OnlineReference(robot_dims)
    first = clip_frame(default_clip, 0)
    partial = clip_frame(default_clip, 200, seq=1, t=0.1, drop=("left_wrist", "neck"))
    states = _play(reference, {0: [first], 20: [partial]}, 22)
    state = states[-1]
    assert state.counters.missing_joint == 1 and state.counters.accepted == 2
    for name in ("left_wrist", "neck"):
        i = DESCRIPTORS.index(name)
        np.testing.assert_array_equal(state.target[i], default_clip.positions[0, i])
    i = DESCRIPTORS.index("right_wrist")
    np.testing.assert_array_equal(state.target[i], default_clip.positions[200, i])


def test_incomplete_or_unmappable_first_frames_are_rejected(robot_dims, default_clip):
    reference = OnlineReference(robot_dims)
    incomplete = clip_frame(default_clip, 0, drop=("waist",))
    unknown = PoseFrame(seq=1, t=0.1, joints={"foo": (0.0, 0.0, 1.0)})
    states = _play(reference, {0: [incomplete], 1: [unknown]}, 3)
    assert states[-1].counters.rejected == 2 and states[-1].mode == "waiting"


def test_malformed_datagrams_and_time_jumps_are_counted(robot_dims, default_clip):
    reference = OnlineReference(robot_dims)
    state = reference.initial_state()
    good = encode_pose(clip_frame(default_clip, 0))
    jump = encode_pose(clip_frame(default_clip, 1, t=100.0))
    state = reference.update(state, [ReceivedDatagram(b"\x00garbage", 0.0),
                                     ReceivedDatagram(good, 0.0),
                                     ReceivedDatagram(jump, 0.0)], 0.0)
    assert (state.counters.malformed, state.counters.accepted,
            state.counters.rejected) == (1, 1, 1)


def test_other_rigs_units_and_y_up_give_the_same_reference(robot_dims, default_clip):
    """A cmu-named, y-up, centimetre stream maps to the same references."""
    cmu = BUILTIN_JOINT_MAPS["cmu"].joints
    from cclik_drake.online.protocol import Y_UP_TO_Z_UP

    def cmu_frame(index, rig):
        z_up = clip_frame(default_clip, index)
        joints = {cmu[d]: tuple((100.0 * Y_UP_TO_Z_UP.T @ np.array(z_up.joints[d])).tolist())
                  for d in DESCRIPTORS}
        return PoseFrame(seq=z_up.seq, t=z_up.t, joints=joints, units="cm", up="y", rig=rig)

    schedule = {2 * i: [clip_frame(default_clip, 60 + i, seq=i, t=i / 60)] for i in range(30)}
    reference = OnlineReference(robot_dims)
    expected = _play(reference, schedule, 60)[-1].position
    for rig in ("cmu", None):  # with the hint, and detected from the joint names
        other = {k: [cmu_frame(60 + k // 2, rig)] for k in schedule}
        for k, (f,) in other.items():
            other[k] = [PoseFrame(seq=k // 2, t=k / 120, joints=f.joints, units="cm",
                                  up="y", rig=rig)]
        got = _play(OnlineReference(robot_dims), other, 60)[-1].position
        np.testing.assert_allclose(got, expected, atol=1e-9)
    fixed = OnlineReference(robot_dims, config=OnlineReferenceConfig(joint_map="synthetic"))
    assert _play(fixed, schedule, 60)[-1].counters.accepted == 30


def _silence_run(robot_dims, default_clip, **config):
    """Frames for 0-2 s, silence 2-4 s, frames again from 4 s (the clip from 6 s on)."""
    reference = OnlineReference(robot_dims, config=OnlineReferenceConfig(**config))
    schedule = _clip_schedule(default_clip, until=2.0)
    for i in range(0, 120):
        k = 800 + int(np.ceil(i / 60 / H - 1e-9))
        schedule.setdefault(k, []).append(clip_frame(default_clip, 360 + i, seq=1000 + i,
                                                     t=4.0 + i / 60))
    states = _play(reference, schedule, 1400)
    return reference, states


def test_silence_brings_the_reference_to_rest_and_resumes_without_a_jump(robot_dims,
                                                                        default_clip):
    reference, states = _silence_run(robot_dims, default_clip)
    modes = [s.mode for s in states]
    timeout = reference.config.silence_timeout
    last_frame_step = max(k for k in range(1, 800) if states[k].counters.accepted
                          > states[k - 1].counters.accepted)
    rest_step = modes.index("resting")
    assert abs((rest_step - last_frame_step) * H - timeout) <= 2 * H
    ramp_end = rest_step + int(reference.config.rest_ramp_time / H) + 1
    assert all(m == "resting" for m in modes[rest_step:800])
    assert np.abs(states[ramp_end].velocity).max() < 1e-9  # at rest: zero velocity
    np.testing.assert_allclose(states[799].position, states[ramp_end].position)  # held
    assert modes[800] == "resuming" and modes[1250] == "tracking"
    blend_steps = int(round(reference.config.resume_blend_time / H))
    assert modes[800 + blend_steps] == "tracking"
    assert states[-1].counters.resumes == 2
    p = np.array([s.position for s in states])
    v = np.array([s.velocity for s in states])
    # No jump anywhere: each step moves less than the largest velocity allows.
    steps = np.linalg.norm(np.diff(p, axis=0), axis=2)
    assert steps.max() < 1.5 * H * np.linalg.norm(v, axis=2).max() + 1e-6
    assert steps[795:805].max() < 0.005  # around the resumption: < 5 mm per 5 ms
    # Position and velocity stay consistent through rest and resume.
    central = (p[2:] - p[:-2]) / (2 * H)
    np.testing.assert_allclose(central[rest_step - 5:900], v[1:-1][rest_step - 5:900],
                               atol=0.1)


def test_rest_to_neutral_blends_to_the_neutral_pose(robot_dims, default_clip):
    reference, states = _silence_run(robot_dims, default_clip, rest_to_neutral=True,
                                     neutral_blend_time=1.0)
    np.testing.assert_allclose(states[799].position, reference.neutral_positions, atol=1e-12)
    assert np.abs(states[799].velocity).max() < 1e-12
    p = np.array([s.position for s in states])
    v = np.array([s.velocity for s in states])
    steps = np.linalg.norm(np.diff(p[300:1100], axis=0), axis=2)
    assert steps.max() < 1.5 * H * np.linalg.norm(v[300:1100], axis=2).max() + 1e-6
    central = (p[2:] - p[:-2]) / (2 * H)
    np.testing.assert_allclose(central[300:1100], v[1:-1][300:1100], atol=0.1)


def test_update_is_deterministic_and_does_not_modify_its_input(robot_dims, default_clip):
    reference = OnlineReference(robot_dims)
    schedule = _clip_schedule(default_clip, until=1.0)
    a = _play(reference, schedule, 250)
    b = _play(reference, schedule, 250)
    np.testing.assert_array_equal(a[-1].position, b[-1].position)
    before = a[100].position.copy(), a[100].counters.received
    reference.update(a[100], [ReceivedDatagram(encode_pose(clip_frame(default_clip, 500,
                                                                       seq=10_000,
                                                                       t=3.0)), 0.0)], 1.0)
    np.testing.assert_array_equal(a[100].position, before[0])
    assert a[100].counters.received == before[1]
