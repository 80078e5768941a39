"""Tests of cclik_drake.motion.reference: the clip -> Drake trajectory pipeline."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource

from cclik_drake.exceptions import ConfigError, JointMapError
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.descriptors import DESCRIPTORS, SEGMENTS
from cclik_drake.motion.joint_map import BUILTIN_JOINT_MAPS
from cclik_drake.motion.reading import read_motion
from cclik_drake.motion.reference import make_reference_trajectory
from cclik_drake.motion.scaling import RobotDimensions, scale_to_robot

ROBOT = RobotDimensions({
    "waist": [0.0, 0.0, 0.75], "neck": [0.0, 0.0, 1.15],
    "left_shoulder": [0.0, 0.22, 1.10], "right_shoulder": [0.0, -0.22, 1.10],
    "left_elbow": [0.0, 0.24, 0.86], "right_elbow": [0.0, -0.24, 0.86],
    "left_wrist": [0.05, 0.25, 0.62], "right_wrist": [0.05, -0.25, 0.62],
})
PARENTS = {child: parent for parent, child in SEGMENTS}
DT = 1.0 / 60.0


def _synthetic_clip(num_frames: int = 90) -> MotionClip:
    """Descriptor-named joints facing +x, arms swinging at 1 Hz [m]."""
    t = np.arange(num_frames) * DT
    rest = {
        "waist": (0, 0, 1.0), "neck": (0, 0, 1.5),
        "left_shoulder": (0, 0.18, 1.45), "right_shoulder": (0, -0.18, 1.45),
        "left_elbow": (0, 0.2, 1.15), "right_elbow": (0, -0.2, 1.15),
        "left_wrist": (0, 0.2, 0.9), "right_wrist": (0, -0.2, 0.9),
    }
    positions = np.tile(np.array([rest[d] for d in DESCRIPTORS], float), (num_frames, 1, 1))
    swing = 0.15 * np.sin(2 * np.pi * t)
    positions[:, :, 0] += 0.3 * t[:, None]  # walk forward
    for side, sign in (("left", 1.0), ("right", -1.0)):
        positions[:, DESCRIPTORS.index(f"{side}_elbow"), 0] += sign * swing
        positions[:, DESCRIPTORS.index(f"{side}_wrist"), 0] += 2 * sign * swing
    parents = tuple(-1 if d == "waist" else DESCRIPTORS.index(PARENTS[d]) for d in DESCRIPTORS)
    return MotionClip(DESCRIPTORS, parents, positions, DT, "synthetic:swing", "synthetic")


def test_knots_are_the_scaled_samples_without_filtering():
    clip = _synthetic_clip()
    reference = make_reference_trajectory(clip, ROBOT, cutoff_hz=None)
    expected = scale_to_robot(clip.positions, ROBOT)
    assert reference.task_names == DESCRIPTORS
    assert reference.start_time == 0.0
    assert reference.end_time == pytest.approx(clip.duration)
    positions, _ = reference.sample(clip.times)
    np.testing.assert_allclose(positions, expected, atol=1e-10)
    np.testing.assert_allclose(reference.knot_positions, expected, atol=1e-12)
    assert reference.position.value(0.5).shape == (3 * len(DESCRIPTORS), 1)
    np.testing.assert_allclose(reference.position.value(clip.times[7]).reshape(8, 3),
                               expected[7], atol=1e-10)


def test_velocity_is_the_derivative_and_continuous():
    reference = make_reference_trajectory(_synthetic_clip(), ROBOT)
    t = np.linspace(reference.start_time + 0.01, reference.end_time - 0.01, 97)
    h = 1e-6
    p_plus, _ = reference.sample(t + h)
    p_minus, _ = reference.sample(t - h)
    _, v = reference.sample(t)
    np.testing.assert_allclose(v, (p_plus - p_minus) / (2 * h), atol=1e-6)
    # Continuity across knots: left and right limits of the velocity agree.
    knots = reference.knot_times[1:-1]
    _, v_left = reference.sample(knots - 1e-9)
    _, v_right = reference.sample(knots + 1e-9)
    np.testing.assert_allclose(v_left, v_right, atol=1e-6)
    assert np.max(np.abs(v)) > 0.1  # it does move
    np.testing.assert_allclose(
        reference.velocity.value(0.3),
        reference.position.derivative(1).value(0.3), atol=1e-12)


def test_sample_outside_the_span_holds_position_with_zero_velocity():
    reference = make_reference_trajectory(_synthetic_clip(), ROBOT)
    p, v = reference.sample([-1.0, reference.end_time + 1.0])
    p_ends, _ = reference.sample([reference.start_time, reference.end_time])
    np.testing.assert_allclose(p, p_ends)
    np.testing.assert_array_equal(v, 0.0)


def test_start_end_slicing_and_time_offset():
    clip = _synthetic_clip(120)
    reference = make_reference_trajectory(clip, ROBOT, start=0.5, end=1.5, time_offset=2.0,
                                          cutoff_hz=None)
    assert reference.start_time == pytest.approx(2.0)
    assert reference.end_time == pytest.approx(3.0)
    assert len(reference.knot_times) == 61
    # The slice restarts the scaling at its first frame: the waist starts at the robot's.
    p, _ = reference.sample([2.0])
    np.testing.assert_allclose(p[0, 0], ROBOT.neutral_positions["waist"], atol=1e-10)
    with pytest.raises(ConfigError):
        make_reference_trajectory(clip, ROBOT, start=5.0)


def test_task_subset_order():
    reference = make_reference_trajectory(_synthetic_clip(), ROBOT,
                                          task_names=("right_wrist", "left_wrist"))
    full = make_reference_trajectory(_synthetic_clip(), ROBOT)
    p, v = reference.sample([0.4])
    p_full, v_full = full.sample([0.4])
    assert reference.position.rows() == 6
    np.testing.assert_allclose(p[0], p_full[0, [7, 6]], atol=1e-12)
    np.testing.assert_allclose(v[0], v_full[0, [7, 6]], atol=1e-12)


@pytest.mark.parametrize("names", [(), ("waist", "waist"), ("left_knee",)])
def test_bad_task_names(names):
    with pytest.raises(ConfigError):
        make_reference_trajectory(_synthetic_clip(), ROBOT, task_names=names)


def test_single_frame_is_constant():
    reference = make_reference_trajectory(_synthetic_clip(1), ROBOT)
    assert reference.start_time == 0.0
    assert reference.end_time == pytest.approx(DT)
    p, v = reference.sample([0.0, 0.5 * DT, DT])
    np.testing.assert_allclose(p, np.broadcast_to(p[0], p.shape))
    np.testing.assert_array_equal(v, 0.0)


def test_two_frames_interpolate_linearly():
    clip = _synthetic_clip(2)
    reference = make_reference_trajectory(clip, ROBOT, cutoff_hz=None)
    p, v = reference.sample([0.0, 0.5 * DT, DT])
    np.testing.assert_allclose(p[1], 0.5 * (p[0] + p[2]), atol=1e-12)
    np.testing.assert_allclose(v[0], (p[2] - p[0]) / DT, atol=1e-9)


def test_explicit_joint_map_and_detection_error():
    clip = _synthetic_clip()
    reference = make_reference_trajectory(clip, ROBOT, joint_map=BUILTIN_JOINT_MAPS["synthetic"])
    assert reference.num_tasks == 8
    with pytest.raises(JointMapError):
        make_reference_trajectory(clip, ROBOT, joint_map=BUILTIN_JOINT_MAPS["cmu"])


def test_trajectory_source_plays_the_position_in_a_diagram():
    reference = make_reference_trajectory(_synthetic_clip(), ROBOT)
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(reference.position))
    builder.ExportOutput(source.get_output_port(), "reference")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.25)
    output = diagram.get_output_port(0).Eval(simulator.get_context())
    np.testing.assert_allclose(output, reference.position.value(0.25).ravel(), atol=1e-12)
    p, _ = reference.sample([0.25])
    np.testing.assert_allclose(output.reshape(8, 3), p[0], atol=1e-12)


def test_shared_clip_reference(shared_motions):
    clip = read_motion(shared_motions / "cmu" / "131_01_start_walk_stop_cmu_skeleton.bvh")
    reference = make_reference_trajectory(clip, ROBOT, end=2.0)
    assert reference.end_time == pytest.approx(2.0, abs=clip.frame_time)
    p, v = reference.sample(np.linspace(0.0, reference.end_time, 50))
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(v))
    for parent, child in SEGMENTS:
        i, j = DESCRIPTORS.index(parent), DESCRIPTORS.index(child)
        np.testing.assert_allclose(np.linalg.norm(reference.knot_positions[:, j]
                                                  - reference.knot_positions[:, i], axis=1),
                                   ROBOT.segment_length(parent, child), rtol=1e-9)
    assert np.max(np.linalg.norm(v, axis=2)) < 5.0  # filtered human speeds, robot-scaled
