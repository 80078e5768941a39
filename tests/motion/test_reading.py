"""Tests of cclik_drake.motion.reading: dispatch by extension and unreadable paths."""

from __future__ import annotations

import json
import os

import pytest

from cclik_drake.exceptions import InputFileError
from cclik_drake.motion.reading import read_motion

BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 3 Xposition Yposition Zposition
  JOINT Head
  {
    OFFSET 0 170 0
    CHANNELS 1 Zrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 0 0 0
0 1 0 0
"""

ASF = """:version 1.10
:units
  length 1.0
  angle deg
:root
  order TX TY TZ RX RY RZ
  axis XYZ
  position 0 0 0
  orientation 0 0 0
:bonedata
  begin
    id 1
    name spine
    direction 0 1 0
    length 20
    axis 0 0 0 XYZ
    dof rx
  end
:hierarchy
  begin
    root spine
  end
"""
AMC = ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\nspine 0\n"

CHARACTER = {"Skeleton": {"Joints": [
    {"ID": 0, "Name": "root", "Type": "none", "Parent": -1,
     "AttachX": 0, "AttachY": 0, "AttachZ": 0},
    {"ID": 1, "Name": "chest", "Type": "spherical", "Parent": 0,
     "AttachX": 0, "AttachY": 0.3, "AttachZ": 0},
]}}
MOTION = {"Frames": [[0.02, 0, 0.9, 0, 1, 0, 0, 0, 1, 0, 0, 0],
                     [0.0, 0, 0.9, 0, 1, 0, 0, 0, 1, 0, 0, 0]]}


def test_bvh(tmp_path):
    path = tmp_path / "clip.BVH"
    path.write_text(BVH)
    clip = read_motion(path)
    assert clip.num_frames == 2
    assert clip.positions[0, 1, 2] == pytest.approx(1.70)  # cm detected
    assert read_motion(path, unit_scale=0.001).positions[0, 1, 2] == pytest.approx(0.17)


def test_amc_finds_the_asf_beside_it(tmp_path):
    (tmp_path / "walk.asf").write_text(ASF)
    (tmp_path / "walk.amc").write_text(AMC)
    clip = read_motion(tmp_path / "walk.amc")
    assert clip.rig == "asf"
    assert clip.positions[0, 1, 2] == pytest.approx(20 * 0.0254)
    other = tmp_path / "skeleton.asf"
    other.write_text(ASF.replace("length 20", "length 10"))
    assert read_motion(tmp_path / "walk.amc", asf=other).positions[0, 1, 2] == pytest.approx(
        10 * 0.0254)


def test_amc_without_asf(tmp_path):
    (tmp_path / "walk.amc").write_text(AMC)
    with pytest.raises(InputFileError, match="ASF skeleton .* not found; pass asf="):
        read_motion(tmp_path / "walk.amc")


@pytest.mark.parametrize("suffix", [".txt", ".json"])
def test_deepmimic(tmp_path, suffix):
    (tmp_path / "humanoid3d_character.txt").write_text(json.dumps(CHARACTER))
    path = tmp_path / f"clip{suffix}"
    path.write_text(json.dumps(MOTION))
    clip = read_motion(path)
    assert clip.rig == "deepmimic"
    assert clip.frame_time == pytest.approx(0.02)
    other = tmp_path / "char.json"
    other.write_text(json.dumps(CHARACTER))
    assert read_motion(path, character=other).num_joints == 2


def test_unknown_extension_lists_supported(tmp_path):
    path = tmp_path / "clip.fbx"
    path.write_text("x")
    with pytest.raises(InputFileError, match=r"unsupported .*'\.fbx'.*\.bvh.*\.amc.*\.txt"):
        read_motion(path)


def test_missing_and_directory(tmp_path):
    with pytest.raises(InputFileError, match="no such file") as info:
        read_motion(tmp_path / "nothing.bvh")
    assert str(tmp_path / "nothing.bvh") in str(info.value)
    folder = tmp_path / "clips.bvh"
    folder.mkdir()
    with pytest.raises(InputFileError, match="is a directory") as info:
        read_motion(folder)
    assert str(folder) in str(info.value)


@pytest.mark.parametrize("suffix", [".bvh", ".txt", ".amc"])
def test_empty_and_binary_files(tmp_path, suffix):
    (tmp_path / "x.asf").write_text(ASF)
    (tmp_path / "humanoid3d_character.txt").write_text(json.dumps(CHARACTER))
    empty = tmp_path / f"x{suffix}"
    empty.write_text("")
    with pytest.raises(InputFileError, match="empty") as info:
        read_motion(empty)
    assert str(empty) in str(info.value)
    empty.write_bytes(os.urandom(4096) + b"\x00")
    with pytest.raises(InputFileError, match="binary") as info:
        read_motion(empty)
    assert str(empty) in str(info.value)


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root can read files without permission")
def test_unreadable_file(tmp_path):
    path = tmp_path / "locked.bvh"
    path.write_text(BVH)
    path.chmod(0)
    try:
        with pytest.raises(InputFileError, match="cannot read"):
            read_motion(path)
    finally:
        path.chmod(0o644)


def test_text_that_is_not_a_motion(tmp_path):
    path = tmp_path / "notes.bvh"
    path.write_text("these are my notes\n")
    with pytest.raises(InputFileError, match="HIERARCHY"):
        read_motion(path)
    (tmp_path / "humanoid3d_character.txt").write_text(json.dumps(CHARACTER))
    notes = tmp_path / "notes.txt"
    notes.write_text("these are my notes\n")
    with pytest.raises(InputFileError, match="invalid JSON"):
        read_motion(notes)
