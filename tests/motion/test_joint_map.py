"""Tests of cclik_drake.motion.joint_map: built-in maps, YAML maps, descriptor lookup."""

from __future__ import annotations

import numpy as np
import pytest

from cclik_drake.exceptions import InputFileError, JointMapError
from cclik_drake.motion.bvh import read_bvh
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.deepmimic import read_deepmimic
from cclik_drake.motion.joint_map import (
    BUILTIN_JOINT_MAPS,
    DESCRIPTORS,
    JointMap,
    descriptor_positions,
    detect_joint_map,
    load_joint_map,
)

CMU_NAMES = ("Hips", "Neck", "LeftShoulder", "RightShoulder", "LeftElbow", "RightElbow",
             "LeftWrist", "RightWrist")

VALID_YAML = """\
rig: mine
joints:
  waist: Hips
  neck: Neck
  left_shoulder: LeftShoulder
  right_shoulder: RightShoulder
  left_elbow: LeftElbow
  right_elbow: RightElbow
  left_wrist: LeftWrist
  right_wrist: RightWrist
"""

# Shared clips with their knee chains (hip, knee, ankle) per side, for the handedness check.
SHARED = [
    ("cmu/05_02_dance_expressive_arms_pirouette.bvh", "cc"),
    ("cmu/05_04_dance_folding_arms_bending_back.bvh", "cc"),
    ("cmu/02_05_punch_strike.bvh", "cc"),
    ("cmu/131_01_start_walk_stop_cmu_skeleton.bvh", "cmu"),
    ("deepmimic/humanoid3d_dance_a.txt", "deepmimic"),
    ("deepmimic/humanoid3d_punch.txt", "deepmimic"),
]
LEGS = {
    "cc": [("CC_Base_L_Thigh", "CC_Base_L_Calf", "CC_Base_L_Foot"),
           ("CC_Base_R_Thigh", "CC_Base_R_Calf", "CC_Base_R_Foot")],
    "cmu": [("LeftHip", "LeftKnee", "LeftAnkle"), ("RightHip", "RightKnee", "RightAnkle")],
    "deepmimic": [("left_hip", "left_knee", "left_ankle"),
                  ("right_hip", "right_knee", "right_ankle")],
}


def _clip(names=CMU_NAMES, rig="unknown") -> MotionClip:
    rng = np.random.default_rng(1)
    return MotionClip(tuple(names), (-1,) + (0,) * (len(names) - 1),
                      rng.normal(size=(4, len(names), 3)), 0.1, "synthetic:test", rig)


def _read(folder, relative):
    path = folder / relative
    return read_bvh(path) if path.suffix == ".bvh" else read_deepmimic(path)


def test_builtin_maps_cover_every_descriptor():
    assert {"cc", "cmu", "deepmimic", "asf", "synthetic"} <= set(BUILTIN_JOINT_MAPS)
    for name, joint_map in BUILTIN_JOINT_MAPS.items():
        assert joint_map.rig == name
        assert tuple(joint_map.joints) == DESCRIPTORS
        assert len(set(joint_map.joints.values())) == len(DESCRIPTORS)
    assert BUILTIN_JOINT_MAPS["synthetic"].joints == {d: d for d in DESCRIPTORS}
    assert BUILTIN_JOINT_MAPS["cc"].joints["left_wrist"] == "CC_Base_L_Hand"
    assert BUILTIN_JOINT_MAPS["cmu"].joints["right_shoulder"] == "RightShoulder"


def test_detect_by_rig_and_by_names():
    assert detect_joint_map(_clip(rig="cmu")).rig == "cmu"
    assert detect_joint_map(_clip(rig="unknown")).rig == "cmu"  # found by joint names
    assert detect_joint_map(_clip(DESCRIPTORS, rig="synthetic")).rig == "synthetic"


def test_detect_fails_listing_known_rigs():
    with pytest.raises(JointMapError, match="known rigs: cc, cmu, deepmimic"):
        detect_joint_map(_clip(("a", "b")))


def test_descriptor_positions_order():
    clip = _clip()
    positions = descriptor_positions(clip, BUILTIN_JOINT_MAPS["cmu"], ("left_wrist", "waist"))
    np.testing.assert_array_equal(positions[:, 0], clip.joint_positions("LeftWrist"))
    np.testing.assert_array_equal(positions[:, 1], clip.joint_positions("Hips"))
    assert descriptor_positions(clip, BUILTIN_JOINT_MAPS["cmu"]).shape == (4, 8, 3)


def test_missing_joint_suggests_close_matches():
    joints = dict(BUILTIN_JOINT_MAPS["cmu"].joints, left_wrist="LeftWirst")
    with pytest.raises(JointMapError, match="'LeftWirst'.*close matches: LeftWrist"):
        descriptor_positions(_clip(), JointMap("typo", joints))


def test_unmapped_descriptor():
    partial = JointMap("partial", {"waist": "Hips"})
    with pytest.raises(JointMapError, match="no joint for descriptor 'neck'"):
        descriptor_positions(_clip(), partial)


def test_joint_map_rejects_unknown_descriptor():
    with pytest.raises(JointMapError, match="unknown descriptors"):
        JointMap("bad", {"left_knee": "LeftKnee"})


def test_load_valid_yaml(tmp_path):
    path = tmp_path / "map.yaml"
    path.write_text(VALID_YAML)
    joint_map = load_joint_map(path)
    assert joint_map.rig == "mine"
    assert joint_map.joints == BUILTIN_JOINT_MAPS["cmu"].joints


@pytest.mark.parametrize("text, fragment, field", [
    (VALID_YAML.replace("left_wrist:", "left_wirst:"), "unknown descriptor 'left_wirst'",
     "joints.left_wirst"),
    (VALID_YAML.replace("  right_wrist: RightWrist\n", ""), "missing descriptor 'right_wrist'",
     "joints.right_wrist"),
    (VALID_YAML.replace("neck: Neck", "neck: 3"), "non-empty string", "joints.neck"),
    (VALID_YAML.replace("rig: mine", "rig: mine\nextra: 1"), "unknown key 'extra'", "extra"),
    ("- a\n- b\n", "expected a mapping", None),
    ("rig: x\njoints: [1, 2]\n", "expected joints", "joints"),
    ("rig: x\njoints: {waist: [\n", "invalid YAML", None),
])
def test_load_bad_yaml(tmp_path, text, fragment, field):
    path = tmp_path / "map.yaml"
    path.write_text(text)
    with pytest.raises(InputFileError, match=fragment) as info:
        load_joint_map(path)
    assert str(path) in str(info.value)
    assert info.value.field == field


def test_unknown_descriptor_suggests_the_right_one(tmp_path):
    path = tmp_path / "map.yaml"
    path.write_text(VALID_YAML.replace("left_wrist:", "left_wirst:"))
    with pytest.raises(InputFileError, match="close matches: left_wrist"):
        load_joint_map(path)


def test_load_missing_file(tmp_path):
    with pytest.raises(InputFileError, match="no such file"):
        load_joint_map(tmp_path / "none.yaml")


@pytest.mark.parametrize("relative, rig", SHARED)
def test_shared_clips_resolve_with_left_on_the_left(shared_motions, relative, rig):
    clip = _read(shared_motions, relative)
    joint_map = detect_joint_map(clip)
    assert joint_map.rig == rig
    d = {name: p for name, p in zip(DESCRIPTORS, np.moveaxis(
        descriptor_positions(clip, joint_map), 1, 0), strict=True)}
    # Left and right distinct in every frame, symmetric about the spine (neck) on average
    # (clavicles move, so single frames may differ by a few cm).
    left = np.linalg.norm(d["left_shoulder"] - d["neck"], axis=1)
    right = np.linalg.norm(d["right_shoulder"] - d["neck"], axis=1)
    width = np.linalg.norm(d["left_shoulder"] - d["right_shoulder"], axis=1)
    assert np.all(width > 0.2)
    assert left.mean() == pytest.approx(right.mean(), rel=0.15)
    for side in ("left", "right"):
        upper = np.linalg.norm(d[f"{side}_elbow"] - d[f"{side}_shoulder"], axis=1)
        assert 0.2 < upper.mean() < 0.4  # an upper arm, not a clavicle or a hand
    # Handedness: a flexed knee bends backwards, so thigh x shin points to the person's
    # left. It must agree with the left-minus-right shoulder line; a wrong left/right label
    # or an improper (mirroring) axis conversion would flip the sign.
    shoulder_line = d["left_shoulder"] - d["right_shoulder"]
    for hip, knee, ankle in LEGS[rig]:
        thigh = clip.joint_positions(knee) - clip.joint_positions(hip)
        shin = clip.joint_positions(ankle) - clip.joint_positions(knee)
        axis = np.cross(thigh, shin)
        sine = np.linalg.norm(axis, axis=1) / (np.linalg.norm(thigh, axis=1)
                                                * np.linalg.norm(shin, axis=1))
        flexed = sine > 0.2
        assert flexed.sum() > 20
        cosine = np.einsum("ni,ni->n", axis[flexed], shoulder_line[flexed]) / (
            np.linalg.norm(axis[flexed], axis=1) * np.linalg.norm(shoulder_line[flexed], axis=1))
        assert cosine.mean() > 0.5
        assert np.mean(cosine > 0) > 0.95
