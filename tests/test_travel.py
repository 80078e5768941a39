"""Clips that travel: the base is unbounded in the ground plane.

A synthetic walk is the embedded default motion with its whole skeleton carried 10 m
diagonally (so both torso_x and torso_y go far past the old +-2 m limits), at a walking
speed with a smooth start and stop, plus a 2 Hz step bob. The same clip without the
carrying is the walk in place. Ground-plane translation changes nothing for the robot:
the base joints come first in the chain, every checked pair is robot-robot, and the
unbounded joints get no joint-limit weight, so the travelling waist must track as well
as the one in place. The only difference left is the feed-forward of a changing
reference velocity through the discrete CLIK update, whose lag is of order
``a dt / K`` (under 1 mm for a walk's ~0.5 m/s^2 at 200 Hz, K = 10/s); the tolerance of
3 mm on the RMS leaves room for that and for the 2 m/s base speed limit never to matter.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cclik_drake.model import load_robot_model
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.default_motion import default_motion_clip
from cclik_drake.motion.scaling import trunk_scale
from cclik_drake.runner import make_scenario_reference, robot_dimensions, run_scenario
from cclik_drake.scenario import Scenario

TRAVEL = 10.0  # [m] of the human clip
DURATION = 8.0  # [s]
DIRECTION = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)


def _walk(travel: float) -> MotionClip:
    base = default_motion_clip(duration=DURATION)
    t = base.times
    u = t / t[-1]
    # Smootherstep: zero speed and acceleration at both ends; peak 1.875 travel / T.
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u * u)
    carry = travel * s[:, None] * DIRECTION[None, :]  # (N, 3)
    carry[:, 2] += 0.02 * np.sin(2.0 * math.pi * 2.0 * t)  # steps bob the body
    return MotionClip(joint_names=base.joint_names, parents=base.parents,
                      positions=base.positions + carry[:, None, :],
                      frame_time=base.frame_time, source=f"synthetic:walk_{travel:g}m",
                      rig=base.rig)


def _waist_rms(record) -> float:
    k = list(record.task_names).index("waist")
    return float(np.sqrt(np.mean(np.sum((record.x[:, k] - record.x_ref[:, k]) ** 2, axis=1))))


@pytest.fixture(scope="module")
def runs():
    scenario = Scenario(motion="default")
    _, robot = load_robot_model()
    out = {}
    for travel in (0.0, TRAVEL):
        clip = _walk(travel)
        reference = make_scenario_reference(scenario, robot, clip)
        out[travel] = (clip, reference, run_scenario(scenario, reference=reference).record)
    return out


def test_waist_reference_follows_the_travel(runs):
    clip, reference, _ = runs[TRAVEL]
    _, robot = load_robot_model()
    dims = robot_dimensions(robot)
    _, placed, _ = runs[0.0]
    k = reference.task_names.index("waist")
    from cclik_drake.motion.descriptors import DESCRIPTORS
    from cclik_drake.motion.joint_map import descriptor_positions, detect_joint_map

    human = descriptor_positions(clip, detect_joint_map(clip), DESCRIPTORS)
    s = trunk_scale(human, dims)
    moved = reference.knot_positions[:, k] - placed.knot_positions[:, k]  # (N, 3)
    # Heading alignment only turns about z: the horizontal travel is s * 10 m long.
    assert np.linalg.norm(moved[-1, :2]) == pytest.approx(s * TRAVEL, rel=1e-3)
    assert s * TRAVEL > 4.0  # the robot goes well past the old +-2 m
    assert abs(moved[-1, 2]) < 1e-3


def test_travelling_walk_tracks_the_waist_as_well_as_in_place(runs):
    _, _, placed = runs[0.0]
    _, _, moving = runs[TRAVEL]
    rms_placed, rms_moving = _waist_rms(placed), _waist_rms(moving)
    assert rms_moving < rms_placed + 0.003, (rms_moving, rms_placed)
    assert rms_moving < 0.04  # the in-place default motion: 3.2 cm (arms trade with waist)
    jx, jy = (list(moving.joint_names).index(n) for n in ("torso_x", "torso_y"))
    assert min(abs(moving.q[-1, jx]), abs(moving.q[-1, jy])) > 2.5  # far past +-2 m
    assert np.all(np.isfinite(moving.q)) and np.all(np.isfinite(moving.w_diag))
    # No weight and no clamp on an unbounded joint; no limit violation anywhere.
    assert np.all(moving.w_diag[:, [jx, jy]] == 1.0)
    from cclik_drake.run_summary import summarize

    assert summarize(moving).joint_limit_violations == 0


def test_shared_walker_travels_and_tracks(shared_motions, tmp_path, capsys):
    """The shared 131_01 walker (2.6 m of travel) tracks its waist within a few cm."""
    from cclik_drake.cli import main
    from cclik_drake.run_record import RunRecord

    clip = shared_motions / "cmu" / "131_01_start_walk_stop_cmu_skeleton.bvh"
    if not clip.is_file():
        pytest.skip(f"{clip} not found")
    out = tmp_path / "walk.npz"
    assert main(["retarget", str(clip), "--out", str(out), "--no-progress"]) == 0
    record = RunRecord.load(out)
    k = list(record.task_names).index("waist")
    assert np.linalg.norm(record.x_ref[-1, k, :2] - record.x_ref[0, k, :2]) > 2.0
    assert _waist_rms(record) < 0.08


def test_drake_diffik_follows_the_travelling_walk(runs):
    """Drake's JointLimits / JointVelocityLimitConstraint with the -inf/inf base limits."""
    clip, reference, _ = runs[TRAVEL]
    scenario = Scenario(motion="default")
    scenario.clik.method.name = "drake_diffik"
    record = run_scenario(scenario, reference=reference).record
    jx, jy = (list(record.joint_names).index(n) for n in ("torso_x", "torso_y"))
    assert min(abs(record.q[-1, jx]), abs(record.q[-1, jy])) > 2.5
    assert np.all(np.isfinite(record.q))
    assert _waist_rms(record) < 0.04
