"""Tests of cclik_drake.motion.deepmimic on a synthetic humanoid3d-shaped character."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cclik_drake.exceptions import InputFileError
from cclik_drake.motion.deepmimic import read_deepmimic, read_deepmimic_character

# Same structure as DeepMimic's humanoid3d (names, types, parents, row layout), round
# offsets [m] of our own.
JOINTS = [
    ("root", "none", -1, (0, 0, 0)),
    ("chest", "spherical", 0, (0, 0.2, 0)),
    ("neck", "spherical", 1, (0, 0.2, 0)),
    ("right_hip", "spherical", 0, (0, 0, 0.1)),
    ("right_knee", "revolute", 3, (0, -0.4, 0)),
    ("right_ankle", "spherical", 4, (0, -0.4, 0)),
    ("right_shoulder", "spherical", 1, (0, 0.2, 0.2)),
    ("right_elbow", "revolute", 6, (0, -0.3, 0)),
    ("right_wrist", "fixed", 7, (0, -0.25, 0)),
    ("left_hip", "spherical", 0, (0, 0, -0.1)),
    ("left_knee", "revolute", 9, (0, -0.4, 0)),
    ("left_ankle", "spherical", 10, (0, -0.4, 0)),
    ("left_shoulder", "spherical", 1, (0, 0.2, -0.2)),
    ("left_elbow", "revolute", 12, (0, -0.3, 0)),
    ("left_wrist", "fixed", 13, (0, -0.25, 0)),
]
WIDTH = {"spherical": 4, "revolute": 1, "fixed": 0}
IDENTITY = [1.0, 0.0, 0.0, 0.0]

SHARED = [("humanoid3d_dance_a.txt", 98, 1 / 60), ("humanoid3d_punch.txt", 65, 1 / 30)]


def _character() -> str:
    joints = []
    for k, (name, kind, parent, (x, y, z)) in enumerate(JOINTS):
        joints.append({"ID": k, "Name": name, "Type": kind, "Parent": parent,
                       "AttachX": x, "AttachY": y, "AttachZ": z,
                       "AttachThetaX": 0, "AttachThetaY": 0, "AttachThetaZ": 0})
    return json.dumps({"Skeleton": {"Joints": joints}, "BodyDefs": []}, indent=1)


def _row(duration=1 / 30, root_pos=(0.0, 0.9, 0.0), root_quat=IDENTITY, **joints) -> list:
    row = [duration, *root_pos, *root_quat]
    for name, kind, _, _ in JOINTS[1:]:
        default = IDENTITY if kind == "spherical" else [0.0] * WIDTH[kind]
        value = joints.get(name, default)
        row.extend([value] if isinstance(value, float | int) else value)
    return row


def _motion_text(rows) -> str:
    body = ",\n".join("[" + ", ".join(repr(v) for v in row) + "]" for row in rows)
    return '{\n"Loop": "wrap",\n"Frames":\n[\n' + body + "\n]\n}\n"


@pytest.fixture
def write(tmp_path):
    (tmp_path / "humanoid3d_character.txt").write_text(_character())

    def writer(rows_or_text, name="motion.txt"):
        path = tmp_path / name
        text = rows_or_text if isinstance(rows_or_text, str) else _motion_text(rows_or_text)
        path.write_text(text)
        return path
    return writer


def _robot(p) -> np.ndarray:
    x, y, z = p  # DeepMimic y-up -> robot z-up: (x, y, z) -> (z, x, y)
    return np.array([z, x, y], dtype=float)


def test_character_row_length(tmp_path):
    path = tmp_path / "c.txt"
    path.write_text(_character())
    character = read_deepmimic_character(path)
    assert character.row_length == 44
    assert character.names[8] == "right_wrist"


def test_rest_pose_and_rotations_by_hand(write):
    half = math.sqrt(0.5)
    rows = [
        _row(),
        # Root turned 90 deg about y; right elbow flexed 90 deg about its z axis.
        _row(root_quat=[half, 0.0, half, 0.0], right_elbow=math.pi / 2),
        _row(duration=0.0),
    ]
    clip = read_deepmimic(write(rows))
    assert clip.rig == "deepmimic"
    assert clip.num_frames == 3
    assert clip.frame_time == pytest.approx(1 / 30)  # the last row's 0 duration is ignored
    p = {name: clip.positions[:, i] for i, name in enumerate(clip.joint_names)}
    np.testing.assert_allclose(p["root"][0], _robot((0, 0.9, 0)))
    np.testing.assert_allclose(p["neck"][0], _robot((0, 1.3, 0)))
    np.testing.assert_allclose(p["right_shoulder"][0], _robot((0, 1.3, 0.2)))
    np.testing.assert_allclose(p["right_wrist"][0], _robot((0, 0.75, 0.2)))
    np.testing.assert_allclose(p["left_ankle"][0], _robot((0, 0.1, -0.1)))
    # Ry(90) maps DeepMimic z to x: the right hip (0, 0, 0.1) moves to (0.1, 0, 0).
    np.testing.assert_allclose(p["right_hip"][1], _robot((0.1, 0.9, 0)), atol=1e-12)
    # Elbow Rz(90) turns the forearm (0, -0.25, 0) to (0.25, 0, 0), then Ry(90) to (0, 0, -0.25).
    shoulder = np.array([0.2, 1.3, 0.0])  # Ry(90) (0, 1.3 - 0.9, 0.2) + root
    elbow = shoulder + [0, -0.3, 0]
    np.testing.assert_allclose(p["right_elbow"][1], _robot(elbow), atol=1e-12)
    np.testing.assert_allclose(p["right_wrist"][1], _robot(elbow + [0, 0, -0.25]), atol=1e-12)


def test_quaternions_are_normalised(write):
    clip = read_deepmimic(write([_row(chest=[2.0, 0.0, 0.0, 0.0]), _row()]))
    np.testing.assert_allclose(clip.positions[0], clip.positions[1])


def test_explicit_character_path(tmp_path):
    character = tmp_path / "elsewhere.json"
    character.write_text(_character())
    motion = tmp_path / "sub" / "clip.txt"
    motion.parent.mkdir()
    motion.write_text(_motion_text([_row(), _row()]))
    assert read_deepmimic(motion, character).num_frames == 2


def test_missing_character_is_a_clear_error(tmp_path):
    motion = tmp_path / "clip.txt"
    motion.write_text(_motion_text([_row()]))
    with pytest.raises(InputFileError, match="character file not found.*pass character="):
        read_deepmimic(motion)


def test_wrong_length_row_names_the_row_and_line(write):
    rows = [_row(), _row(), _row()[:-1], _row()]
    with pytest.raises(InputFileError, match="frame row 3 has 43 numbers, expected 44") as info:
        read_deepmimic(write(rows))
    assert info.value.line == 7  # '{', 'Loop', '"Frames":', '[', then rows on lines 5, 6, 7


@pytest.mark.parametrize("case, text, fragment", [
    ("not_json", "[[1, 2,", "invalid JSON"),
    ("no_frames_key", '{"Loop": "wrap"}', "Frames"),
    ("zero_frames", '{"Frames": []}', "zero frames"),
    ("row_not_list", '{"Frames": [5]}', "expected 44"),
    ("string_value", None, "non-numeric"),
    ("bool_value", None, "non-numeric"),
    ("nan_value", None, "NaN"),
    ("zero_duration", None, "frame time must be > 0"),
    ("negative_duration", None, "negative frame duration"),
    ("zero_quaternion", None, "zero quaternion"),
])
def test_bad_motion_files(write, case, text, fragment):
    if text is None:
        row = _row()
        if case == "string_value":
            row[5] = "0.5"
        elif case == "bool_value":
            row[5] = True
        elif case == "nan_value":
            row[5] = float("nan")
        elif case == "zero_duration":
            row[0] = 0.0
        elif case == "negative_duration":
            row[0] = -0.1
        elif case == "zero_quaternion":
            row[8:12] = [0.0, 0.0, 0.0, 0.0]
        rows = [row, _row()] if case != "zero_duration" else [row, row]
        text = json.dumps({"Frames": rows})  # writes NaN as the (non-standard) NaN literal
    path = write(text, f"{case}.txt")
    with pytest.raises(InputFileError, match=fragment) as info:
        read_deepmimic(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("mutation, fragment", [
    (lambda j: j[3].update(Type="prismatic"), "unsupported type"),
    (lambda j: j[3].update(Parent=7), "expected an earlier joint"),
    (lambda j: j[3].update(AttachThetaX=0.3), "AttachTheta"),
    (lambda j: j[3].pop("AttachY"), "AttachX/Y/Z"),
    (lambda j: j[4].update(Name="right_hip"), "duplicate joint name"),
])
def test_bad_character_files(tmp_path, mutation, fragment):
    document = json.loads(_character())
    mutation(document["Skeleton"]["Joints"])
    character = tmp_path / "bad_character.txt"
    character.write_text(json.dumps(document))
    motion = tmp_path / "clip.txt"
    motion.write_text(_motion_text([_row()]))
    with pytest.raises(InputFileError, match=fragment) as info:
        read_deepmimic(motion, character)
    assert str(character) in str(info.value)


@settings(max_examples=200, deadline=None)
@given(cut=st.integers(0, 2000), junk=st.text(max_size=8))
def test_mangled_motion_only_ever_raises_input_file_error(tmp_path_factory, cut, junk):
    folder = tmp_path_factory.mktemp("mangled")
    (folder / "humanoid3d_character.txt").write_text(_character())
    text = _motion_text([_row(), _row()])
    cut = cut % len(text)
    path = folder / "m.txt"
    path.write_text(text[:cut] + junk + text[cut + len(junk):])
    try:
        clip = read_deepmimic(path)
    except InputFileError as error:
        assert str(path) in str(error)
    else:
        assert np.all(np.isfinite(clip.positions))


@pytest.mark.parametrize("name, frames, frame_time", SHARED)
def test_shared_clips(shared_motions, name, frames, frame_time):
    folder = shared_motions / "deepmimic"
    clip = read_deepmimic(folder / name, folder / "humanoid3d_character.txt")
    assert clip.num_frames == frames
    assert clip.frame_time == pytest.approx(frame_time, rel=1e-4)
    assert clip.num_joints == 15
    lengths = clip.bone_lengths()
    mean = lengths.mean(axis=0)
    real = mean > 1e-4
    np.testing.assert_allclose(lengths[:, real], np.broadcast_to(mean[real],
                                                                lengths[:, real].shape),
                               rtol=1e-6)
    # No head joint: feet to neck, ~1.3 m standing, more with raised arms.
    height = np.ptp(clip.positions[:, :, 2], axis=1).max()
    assert 1.2 <= height <= 2.0
    assert read_deepmimic(folder / name).num_frames == frames  # default character beside it
