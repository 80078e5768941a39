"""Tests of cclik_drake.motion.cleanup: leading bind poses and mid-clip jumps."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.cleanup import (
    MAX_ROOT_SPEED,
    MAX_SEGMENT_ANGULAR_SPEED,
    MotionCleanup,
    clean_descriptor_motion,
    find_jumps,
)
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.descriptors import DESCRIPTORS, SEGMENTS
from cclik_drake.motion.reference import make_reference_trajectory
from cclik_drake.motion.scaling import RobotDimensions

ROBOT = RobotDimensions({
    "waist": [0.0, 0.0, 0.75], "neck": [0.0, 0.0, 1.15],
    "left_shoulder": [0.0, 0.22, 1.10], "right_shoulder": [0.0, -0.22, 1.10],
    "left_elbow": [0.0, 0.24, 0.86], "right_elbow": [0.0, -0.24, 0.86],
    "left_wrist": [0.05, 0.25, 0.62], "right_wrist": [0.05, -0.25, 0.62],
})
PARENTS = {child: parent for parent, child in SEGMENTS}
DT = 1.0 / 60.0
W = DESCRIPTORS.index("waist")
REST = {
    "waist": (0, 0, 1.0), "neck": (0, 0, 1.5),
    "left_shoulder": (0, 0.18, 1.45), "right_shoulder": (0, -0.18, 1.45),
    "left_elbow": (0, 0.2, 1.15), "right_elbow": (0, -0.2, 1.15),
    "left_wrist": (0, 0.2, 0.9), "right_wrist": (0, -0.2, 0.9),
}
T_POSE = {  # arms straight out sideways
    "waist": (0, 0, 1.0), "neck": (0, 0, 1.5),
    "left_shoulder": (0, 0.18, 1.45), "right_shoulder": (0, -0.18, 1.45),
    "left_elbow": (0, 0.48, 1.45), "right_elbow": (0, -0.48, 1.45),
    "left_wrist": (0, 0.73, 1.45), "right_wrist": (0, -0.73, 1.45),
}


def _walk(num_frames: int = 180, *, swing: float = 0.15, start=(2.5, 0.0)) -> np.ndarray:
    """(N, 8, 3) descriptors walking +x at 1.2 m/s from ``start``, arms swinging at 1 Hz."""
    t = np.arange(num_frames) * DT
    h = np.tile(np.array([REST[d] for d in DESCRIPTORS], float), (num_frames, 1, 1))
    h[:, :, 0] += start[0] + 1.2 * t[:, None]
    h[:, :, 1] += start[1]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        h[:, DESCRIPTORS.index(f"{side}_elbow"), 0] += sign * swing * np.sin(2 * np.pi * t)
        h[:, DESCRIPTORS.index(f"{side}_wrist"), 0] += 2 * sign * swing * np.sin(2 * np.pi * t)
    return h


def _bind_pose(frames: int = 1) -> np.ndarray:
    return np.tile(np.array([T_POSE[d] for d in DESCRIPTORS], float), (frames, 1, 1))


def _clip(h: np.ndarray) -> MotionClip:
    parents = tuple(-1 if d == "waist" else DESCRIPTORS.index(PARENTS[d]) for d in DESCRIPTORS)
    return MotionClip(DESCRIPTORS, parents, h, DT, "synthetic:cleanup", "synthetic")


def test_human_motion_has_no_jumps():
    assert find_jumps(_walk(), DT) == []
    # A very fast but human arm swing (30 rad/s peak) and a 10 m/s sprint are no jumps.
    h = _walk(60, swing=0.0)
    t = np.arange(60) * DT
    angle = 0.5 * np.sin(60.0 * t)  # peak rate 30 rad/s
    for side in ("left", "right"):
        s = h[:, DESCRIPTORS.index(f"{side}_shoulder")]
        for joint, length in (("elbow", 0.3), ("wrist", 0.55)):
            h[:, DESCRIPTORS.index(f"{side}_{joint}")] = s + length * np.stack(
                [np.sin(angle), np.zeros_like(angle), -np.cos(angle)], axis=1)
    h[:, :, 0] += 8.8 * t[:, None]  # 10 m/s in all
    assert find_jumps(h, DT) == []


def test_jump_thresholds_are_the_human_limits():
    h = _walk(3, swing=0.0)
    step = h[1, W] - h[0, W]
    for speed, expected in ((0.99 * MAX_ROOT_SPEED, 0), (1.01 * MAX_ROOT_SPEED, 1)):
        moved = h.copy()
        moved[2:] += (speed * DT - np.linalg.norm(step)) * step / np.linalg.norm(step)
        assert len(find_jumps(moved, DT)) == expected, speed
    # Turn both forearms about the elbow by just over / under 50 rad/s * DT.
    for rate, expected in ((0.99 * MAX_SEGMENT_ANGULAR_SPEED, 0),
                           (1.01 * MAX_SEGMENT_ANGULAR_SPEED, 1)):
        turned = h.copy()
        a = rate * DT
        for side in ("left", "right"):
            e, w = DESCRIPTORS.index(f"{side}_elbow"), DESCRIPTORS.index(f"{side}_wrist")
            v = turned[2:, w] - turned[2:, e]  # hangs straight down, length 0.25
            turned[2:, w] = turned[2:, e] + np.linalg.norm(v[0]) * np.array(
                [np.sin(a), 0.0, -np.cos(a)])
        jumps = find_jumps(turned, DT)
        assert len(jumps) == expected, rate
        if jumps:
            assert jumps[0].frame == 2 and jumps[0].rotation == pytest.approx(a, rel=1e-6)
            assert jumps[0].segment.endswith("elbow-left_wrist")


def test_bind_pose_first_frame_is_dropped_and_nothing_else_changes():
    walk = _walk()
    h = np.concatenate([_bind_pose(1) - [[[0.0, 0.0, 0.0]]], walk])  # bind pose at origin
    cleaned, report = clean_descriptor_motion(h, DT, min_lead_time=1 / 6)
    assert report.leading_frames_dropped == 1
    assert report.leading_time_dropped == pytest.approx(DT)
    assert report.jumps == ()
    assert report.dropped_jumps[0].root_distance == pytest.approx(2.5)
    np.testing.assert_array_equal(cleaned, walk)
    lines = report.notices()
    assert len(lines) == 1 and lines[0].startswith("Dropped 1 leading frame(s)")


def test_reference_of_a_bind_pose_clip_has_no_swoop():
    walk = _walk()
    clip = _clip(np.concatenate([_bind_pose(4), walk]))  # 4 frames = 67 ms < 1/6 s
    reference = make_reference_trajectory(clip, ROBOT)
    assert reference.cleanup.leading_frames_dropped == 4
    assert reference.start_time == 0.0
    assert len(reference.knot_times) == len(walk)
    _, v = reference.sample(np.linspace(0.0, reference.end_time, 400))
    # The walk is 1.2 m/s, scaled by the trunk ratio 0.4 / 0.5: 0.96 m/s.
    assert np.max(np.linalg.norm(v[:, W], axis=1)) < 1.1
    np.testing.assert_allclose(reference.knot_positions[0, W], [0.0, 0.0, 0.75], atol=1e-9)
    # Without the cleanup, the filter turns the 2.5 m step into a swoop (the bug).
    raw = make_reference_trajectory(clip, ROBOT, repair_jumps=False)
    _, v_raw = raw.sample(np.linspace(0.0, raw.end_time, 400))
    assert raw.cleanup is None and np.max(np.linalg.norm(v_raw[:, W], axis=1)) > 5.0


def test_long_lead_in_is_kept_and_blended_like_a_mid_clip_jump():
    h = np.concatenate([_bind_pose(60), _walk()])  # a 1 s bind pose is not "leading"
    cleaned, report = clean_descriptor_motion(h, DT, min_lead_time=1 / 6)
    assert report.leading_frames_dropped == 0 and len(report.jumps) == 1
    assert report.jumps[0].time == pytest.approx(1.0)
    assert find_jumps(cleaned, DT) == []
    np.testing.assert_allclose(cleaned[:60], h[:60])


def test_pure_root_jump_is_rebased_exactly():
    """Hand computation: a constant-velocity walk, teleported, is restored exactly."""
    walk = _walk(swing=0.0)
    jumped = walk.copy()
    jumped[90:] += [3.0, -1.0, 0.2]
    cleaned, report = clean_descriptor_motion(jumped, DT, min_lead_time=1 / 6,
                                              time_origin=10.0)
    (jump,) = report.jumps
    assert jump.time == pytest.approx(10.0 + 90 * DT)
    assert jump.root_distance == pytest.approx(np.linalg.norm([3.0 + 1.2 * DT, -1.0, 0.2]))
    np.testing.assert_allclose(cleaned, walk, atol=1e-12)


def test_mid_clip_jump_is_reported_and_does_not_send_the_robot_flying():
    walk = _walk(240)
    jumped = walk.copy()
    jumped[120:] += [0.0, 2.0, 0.0]  # teleport sideways by 2 m at t = 2 s ...
    jumped[120:, 2:] = _bind_pose(120)[:, 2:] + jumped[120:, [W]] - [[[0, 0, 1.0]]]  # arms up
    clip = _clip(jumped)
    reference = make_reference_trajectory(clip, ROBOT, start=0.5)
    (jump,) = reference.cleanup.jumps
    assert jump.time == pytest.approx(2.0)  # on the clip's clock, not the slice's
    assert jump.root_distance == pytest.approx(np.hypot(2.0, 1.2 * DT))
    assert jump.rotation == pytest.approx(np.pi / 2, abs=0.05)
    _, v = reference.sample(np.linspace(0.0, reference.end_time, 800))
    speeds = np.linalg.norm(v, axis=2)  # (n, 8)
    assert np.max(speeds[:, W]) < 1.1  # the waist keeps walking
    assert np.max(speeds) < 4.0  # the arms rise at a human speed
    # The waist reference continues the walk: no 2 m sideways step.
    assert np.max(np.abs(reference.knot_positions[:, W, 1])) < 0.01
    # ... and the new pose is reached after the blend (arms out sideways).
    hand = reference.knot_positions[-1, DESCRIPTORS.index("left_wrist")]
    shoulder = reference.knot_positions[-1, DESCRIPTORS.index("left_shoulder")]
    assert hand[2] == pytest.approx(shoulder[2], abs=1e-6)


def test_params_round_trip_and_bad_input():
    h = np.concatenate([_bind_pose(1), _walk()])
    h[100:] += [1.0, 0.0, 0.0]
    _, report = clean_descriptor_motion(h, DT, min_lead_time=1 / 6)
    params = json.loads(json.dumps(report.to_params()))
    assert params["leading_frames_dropped"] == 1
    assert params["leading_time_dropped_s"] == pytest.approx(DT)
    assert len(params["motion_jumps"]) == 1
    back = MotionCleanup.from_params(params)
    assert back.notices() == report.notices()
    assert MotionCleanup.from_params({}) is None
    assert MotionCleanup.from_params({"leading_frames_dropped": 1,
                                      "motion_jumps": [{"time_s": "x"}]}) is None
    with pytest.raises(ConfigError, match="finite"):
        clean_descriptor_motion(np.full((3, 8, 3), np.nan), DT, min_lead_time=0.1)
    with pytest.raises(ConfigError, match=r"\(N, 8, 3\)"):
        find_jumps(np.zeros((3, 7, 3)), DT)


def test_run_record_params_hold_the_cut():
    """Through the runner: RUN.npz's params record the dropped lead-in."""
    from cclik_drake.model import load_robot_model
    from cclik_drake.motion.default_motion import default_motion_clip
    from cclik_drake.runner import make_scenario_reference, run_scenario
    from cclik_drake.scenario import Scenario

    base = default_motion_clip(duration=1.0)
    bind = base.positions[:1].copy()
    bind[:, :, 0] -= 2.5  # the bind pose 2.5 m behind
    clip = MotionClip(base.joint_names, base.parents,
                      np.concatenate([bind, base.positions]), base.frame_time,
                      "synthetic:bind", base.rig)
    scenario = Scenario(motion="default")
    scenario.reference.settle_time = 0.2
    _, robot = load_robot_model()
    reference = make_scenario_reference(scenario, robot, clip)
    record = run_scenario(scenario, reference=reference).record
    assert record.params["leading_frames_dropped"] == 1
    assert record.params["leading_time_dropped_s"] == pytest.approx(base.frame_time)
    assert record.params["motion_jumps"] == []
    assert record.t[0] == 0.0 and record.t[-1] == pytest.approx(1.0, abs=0.01)


def test_shared_bind_pose_walk_tracks_its_waist(shared_motions, tmp_path, capsys):
    """07_05: frame 0 a bind pose at the origin, frame 1 2.5 m away."""
    from cclik_drake.cli import main
    from cclik_drake.run_record import RunRecord

    clip = shared_motions / "cmu" / "07_05_slow_walk_bind_pose_first_frame.bvh"
    if not clip.is_file():
        pytest.skip(f"{clip} not found")
    out = tmp_path / "walk.npz"
    assert main(["retarget", str(clip), "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "Dropped 1 leading frame(s)" in printed
    record = RunRecord.load(out)
    assert record.params["leading_frames_dropped"] == 1
    k = list(record.task_names).index("waist")
    error = np.linalg.norm(record.x[:, k] - record.x_ref[:, k], axis=1)
    assert np.sqrt(np.mean(error**2)) < 0.03  # 26 cm before the cleanup
    assert error.max() < 0.08
    assert main(["report", str(out), "--out", str(tmp_path / "report")]) == 0
    assert "Dropped 1 leading frame(s)" in (tmp_path / "report" / "REPORT.md").read_text()
