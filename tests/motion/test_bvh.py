"""Tests of cclik_drake.motion.bvh: parsing, forward kinematics, units, axes, bad files."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from cclik_drake.exceptions import ConfigError, InputFileError
from cclik_drake.motion.bvh import Y_UP_TO_Z_UP, parse_bvh, read_bvh

# Root with translation and rotation, a child 10 cm up (BVH y), an end site 5 cm along z.
THREE_JOINTS = """\
HIERARCHY
ROOT root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT child
  {
    OFFSET 0 10 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 0 5
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.1
1 2 3 0 0 0 0 0 0
1 2 3 90 0 0 0 0 0
0 0 0 0 0 0 90 0 0
"""

# Shared clips: (folder, file, frames, frame time [s], rig), from the README table.
SHARED_BVH = [
    ("05_02_dance_expressive_arms_pirouette.bvh", 562, 1 / 60, "cc"),
    ("05_04_dance_folding_arms_bending_back.bvh", 600, 1 / 60, "cc"),
    ("02_05_punch_strike.bvh", 927, 1 / 60, "cc"),
    ("131_01_start_walk_stop_cmu_skeleton.bvh", 995, 1 / 120, "cmu"),
]


def _robot(p_bvh) -> np.ndarray:
    """BVH (x, y, z) -> robot (z, x, y), the documented conversion."""
    x, y, z = p_bvh
    return np.array([z, x, y], dtype=float)


def _one_rotation_bvh(order: str, values: list[float]) -> str:
    channels = " ".join(f"{axis}rotation" for axis in order)
    row = " ".join(str(v) for v in values)
    return f"""HIERARCHY
ROOT root
{{
  OFFSET 0 0 0
  CHANNELS 3 {channels}
  End Site
  {{
    OFFSET 0 10 0
  }}
}}
MOTION
Frames: 1
Frame Time: 0.01
{row}
"""


def _tall_bvh(height: float) -> str:
    return f"""HIERARCHY
ROOT Hips
{{
  OFFSET 0 0 0
  CHANNELS 3 Xposition Yposition Zposition
  JOINT Head
  {{
    OFFSET 0 {height} 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {{
      OFFSET 0 0 0
    }}
  }}
}}
MOTION
Frames: 1
Frame Time: 0.01
0 0 0 0 0 0
"""


def test_conversion_is_a_proper_rotation():
    np.testing.assert_allclose(Y_UP_TO_Z_UP @ Y_UP_TO_Z_UP.T, np.eye(3))
    assert np.linalg.det(Y_UP_TO_Z_UP) == pytest.approx(1.0)
    np.testing.assert_array_equal(Y_UP_TO_Z_UP @ [0, 1, 0], [0, 0, 1])  # BVH up -> robot up


def test_three_joints_by_hand():
    clip = parse_bvh(THREE_JOINTS, "three.bvh", unit_scale=0.01)
    assert clip.joint_names == ("root", "child", "child_end")
    assert clip.parents == (-1, 0, 1)
    assert clip.num_frames == 3
    assert clip.frame_time == pytest.approx(0.1)
    cm = 0.01
    expected = [
        # Frame 0: translated root, child 10 cm up, end 5 cm further along BVH z.
        [(1, 2, 3), (1, 12, 3), (1, 12, 8)],
        # Frame 1: root Zrotation 90 turns the child offset (0, 10, 0) into (-10, 0, 0).
        [(1, 2, 3), (-9, 2, 3), (-9, 2, 8)],
        # Frame 2: child Xrotation 90 turns the end offset (0, 0, 5) into (0, -5, 0).
        [(0, 0, 0), (0, 10, 0), (0, 5, 0)],
    ]
    for frame, points in enumerate(expected):
        for joint, p in enumerate(points):
            np.testing.assert_allclose(clip.positions[frame, joint], cm * _robot(p),
                                       atol=1e-12)


def test_y_up_becomes_z_up():
    clip = parse_bvh(THREE_JOINTS, unit_scale=0.01)
    up = clip.positions[0, 1] - clip.positions[0, 0]
    np.testing.assert_allclose(up, [0.0, 0.0, 0.10], atol=1e-12)


def test_channel_order_matters_and_is_intrinsic():
    # Z=90 then X=90 (ZXY) versus X=90 then Z=90 (XYZ): R = R_c1 R_c2 R_c3.
    zxy = parse_bvh(_one_rotation_bvh("ZXY", [90, 90, 0]), unit_scale=1.0)
    xyz = parse_bvh(_one_rotation_bvh("XYZ", [90, 0, 90]), unit_scale=1.0)
    # Rz(90) Rx(90) (0, 10, 0) = (0, 0, 10);  Rx(90) Rz(90) (0, 10, 0) = (-10, 0, 0).
    np.testing.assert_allclose(zxy.positions[0, 1], _robot((0, 0, 10)), atol=1e-12)
    np.testing.assert_allclose(xyz.positions[0, 1], _robot((-10, 0, 0)), atol=1e-12)


@pytest.mark.parametrize("order", ["ZYX", "XYZ", "ZXY", "YXZ", "YZX", "XZY"])
def test_channel_order_matches_scipy_intrinsic_euler(order):
    angles = [37.0, -81.0, 122.0]
    clip = parse_bvh(_one_rotation_bvh(order, angles), unit_scale=1.0)
    R = Rotation.from_euler(order, angles, degrees=True).as_matrix()  # upper case: intrinsic
    np.testing.assert_allclose(clip.positions[0, 1], Y_UP_TO_Z_UP @ R @ [0, 10, 0],
                               atol=1e-12)


@pytest.mark.parametrize("height, metres", [(170.0, 1.70), (1.7, 1.7), (1700.0, 1.7),
                                             (60.0, 0.6)])
def test_unit_detection(height, metres):
    clip = parse_bvh(_tall_bvh(height), "tall.bvh")
    np.testing.assert_allclose(clip.positions[0, 1], [0, 0, metres], rtol=1e-12)


@pytest.mark.parametrize("height", [17.0, 5.0, 400.0, 1e5, 0.1])
def test_absurd_units(height):
    with pytest.raises(InputFileError, match="absurd units: skeleton is") as info:
        parse_bvh(_tall_bvh(height), "tall.bvh")
    assert "tall.bvh" in str(info.value)
    clip = parse_bvh(_tall_bvh(height), "tall.bvh", unit_scale=0.5)  # explicit scale is kept
    assert clip.positions[0, 1, 2] == pytest.approx(0.5 * height)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan")])
def test_bad_unit_scale(scale):
    with pytest.raises(ConfigError):
        parse_bvh(THREE_JOINTS, unit_scale=scale)


def test_braces_on_joint_lines_and_two_end_sites():
    text = """HIERARCHY
ROOT Hips {
  OFFSET 0 0 0
  CHANNELS 1 Yrotation
  End Site { OFFSET 1 0 0 }
  End Site { OFFSET 0 0 1 }
}
MOTION
Frames: 1
Frame Time: 0.01
90
"""
    clip = parse_bvh(text, unit_scale=1.0)
    assert clip.joint_names == ("Hips", "Hips_end", "Hips_end2")
    # Ry(90) (1, 0, 0) = (0, 0, -1) and (0, 0, 1) -> (1, 0, 0).
    np.testing.assert_allclose(clip.positions[0, 1], _robot((0, 0, -1)), atol=1e-12)
    np.testing.assert_allclose(clip.positions[0, 2], _robot((1, 0, 0)), atol=1e-12)


def test_read_bvh_from_file(tmp_path):
    path = tmp_path / "three.bvh"
    path.write_text(THREE_JOINTS)
    clip = read_bvh(path, unit_scale=0.01)
    assert clip.source == str(path)
    assert clip.rig == "unknown"


# ----------------------------------------------------------------------------- bad files

def _replace(old: str, new: str) -> str:
    assert old in THREE_JOINTS
    return THREE_JOINTS.replace(old, new)


BAD_BVH = {
    "truncated_hierarchy": (THREE_JOINTS.split("    {\n      OFFSET 0 0 5")[0],
                            "truncated hierarchy"),
    "truncated_frames": (THREE_JOINTS.rsplit("0 0 0 0 0 0 90 0 0", 1)[0], "truncated"),
    "truncated_row": (THREE_JOINTS.rsplit(" 90 0 0\n", 1)[0] + "\n", "expected 9"),
    "channel_count_too_big": (_replace("CHANNELS 3 Xrotation Yrotation Zrotation",
                                       "CHANNELS 4 Xrotation Yrotation Zrotation"),
                              "lists 3 channel names"),
    "channel_count_not_int": (_replace("CHANNELS 3 X", "CHANNELS three X"), "channel count"),
    "unknown_channel": (_replace("Yrotation Zrotation\n", "Yrotation Wrotation\n"),
                        "unknown channel"),
    "row_too_long": (_replace("1 2 3 0 0 0 0 0 0", "1 2 3 0 0 0 0 0 0 0"), "expected 9"),
    "non_numeric_value": (_replace("1 2 3 90 0 0", "1 2 3 ninety 0 0"), "non-numeric"),
    "non_numeric_offset": (_replace("OFFSET 0 10 0", "OFFSET 0 ten 0"), "expected a number"),
    "nan_value": (_replace("1 2 3 90 0 0", "1 2 3 nan 0 0"), "NaN"),
    "inf_value": (_replace("1 2 3 90 0 0", "1 2 3 inf 0 0"), "NaN/inf"),
    "missing_motion": (THREE_JOINTS.split("MOTION")[0], "missing MOTION"),
    "zero_frames": (_replace("Frames: 3", "Frames: 0"), "zero frames"),
    "negative_frame_time": (_replace("Frame Time: 0.1", "Frame Time: -0.1"), "frame time > 0"),
    "zero_frame_time": (_replace("Frame Time: 0.1", "Frame Time: 0"), "frame time > 0"),
    "missing_frame_time": (_replace("Frame Time: 0.1\n", ""), "Frame Time"),
    "frames_not_int": (_replace("Frames: 3", "Frames: many"), "integer frame count"),
    "extra_rows": (THREE_JOINTS + "0 0 0 0 0 0 0 0 0\n", "4 data rows"),
    "duplicate_joint": (_replace("JOINT child", "JOINT root"), "duplicate joint name"),
    "missing_offset": (_replace("  OFFSET 0 10 0\n", ""), "no OFFSET"),
    "no_hierarchy": ("hello world\n", "HIERARCHY"),
    "garbage_token": (_replace("JOINT child", "JIONT child"), "unexpected"),
    "end_site_channels": (_replace("OFFSET 0 0 5", "OFFSET 0 0 5 CHANNELS 1 Xrotation"),
                          "End Site cannot have CHANNELS"),
}


@pytest.mark.parametrize("case", sorted(BAD_BVH))
def test_bad_bvh_raises_input_file_error_with_path(tmp_path, case):
    text, fragment = BAD_BVH[case]
    path = tmp_path / f"{case}.bvh"
    path.write_text(text)
    with pytest.raises(InputFileError) as info:
        read_bvh(path, unit_scale=0.01)
    message = str(info.value)
    assert str(path) in message
    assert fragment in message
    assert "\n" not in message


def test_error_names_the_line(tmp_path):
    path = tmp_path / "nan.bvh"
    path.write_text(_replace("1 2 3 90 0 0", "1 2 3 nan 0 0"))
    with pytest.raises(InputFileError) as info:
        read_bvh(path, unit_scale=0.01)
    assert info.value.line == 20


@settings(max_examples=300, deadline=None)
@given(cut=st.integers(0, len(THREE_JOINTS)), length=st.integers(0, 12),
       junk=st.text(max_size=12))
def test_mangled_bvh_only_ever_raises_input_file_error(cut, length, junk):
    text = THREE_JOINTS[:cut] + junk + THREE_JOINTS[cut + length:]
    try:
        clip = parse_bvh(text, "mangled.bvh", unit_scale=0.01)
    except InputFileError as error:
        assert "mangled.bvh" in str(error)
    else:
        assert np.all(np.isfinite(clip.positions))


@settings(max_examples=100, deadline=None)
@given(cut=st.integers(0, len(THREE_JOINTS)))
def test_truncated_bvh_only_ever_raises_input_file_error(cut):
    with pytest.raises(InputFileError):
        parse_bvh(THREE_JOINTS[:cut].rstrip() + "\n" if cut < len(THREE_JOINTS) - 2 else "",
                  "cut.bvh", unit_scale=0.01)


# ----------------------------------------------------------------------------- shared clips

@pytest.mark.parametrize("name, frames, frame_time, rig", SHARED_BVH)
def test_shared_clip(shared_motions, name, frames, frame_time, rig):
    clip = read_bvh(shared_motions / "cmu" / name)
    assert clip.num_frames == frames
    assert clip.frame_time == pytest.approx(frame_time, rel=1e-4)
    assert clip.rig == rig
    assert np.all(np.isfinite(clip.positions))
    # Rigid bones: each joint keeps its distance from its parent in every frame.
    lengths = clip.bone_lengths()
    mean = lengths.mean(axis=0)
    real = mean > 1e-4
    np.testing.assert_allclose(lengths[:, real], np.broadcast_to(mean[real], lengths[:, real]
                                                                .shape), rtol=1e-6)
    # Units detected (cm for CC, m for classic CMU): a human's height, standing on z ~ 0.
    height = np.ptp(clip.positions[:, :, 2], axis=1).max()
    assert 1.4 <= height <= 2.0
    assert -0.2 < clip.positions[0, :, 2].min() < 0.3


def test_largest_clip_reads_fast(shared_motions):
    read_bvh(shared_motions / "cmu" / "05_02_dance_expressive_arms_pirouette.bvh")  # warm up
    start = time.perf_counter()
    clip = read_bvh(shared_motions / "cmu" / "02_05_punch_strike.bvh")
    elapsed = time.perf_counter() - start
    assert clip.num_joints > 100
    assert elapsed < 2.0, f"reading the 927-frame CC clip took {elapsed:.2f} s"


# ------------------------------------------------------- the compiled reader of the frame rows

def _python_parse(monkeypatch, text: str):
    """parse_bvh with the compiled kernels off (the Python reading of the rows)."""
    from cclik_drake.core import kernels

    with monkeypatch.context() as patch:
        patch.setattr(kernels, "native", None)
        return parse_bvh(text, unit_scale=0.01)


@pytest.mark.parametrize("rows", [
    "1 2 3 0 0 0 0 0 0\n1 2 3 90 0 0 0 0 0\n0 0 0 0 0 0 90 0 0",
    "+1 2.5e0 .3 -0 0 0 0 0 0\n1 2 3 90 0 0 0 0 0\n0 0 0 0 0 0 90 0 1_0",  # Python's float
    "1\t2 3 0 0 0 0 0 0  \n1 2 3 90 0 0 0 0 0\r\n0 0 0 0 0 0 90 0 0\u00a0",
])
def test_compiled_rows_equal_the_python_rows(monkeypatch, rows):
    """The compiled reader gives the Python reader's numbers bit for bit, and hands the
    words std::from_chars does not read ('+1', '1_0', a no-break space) back to it."""
    from cclik_drake.core import kernels

    if not kernels.available:
        pytest.skip("the compiled kernels are off or missing")
    text = THREE_JOINTS.split("Frame Time: 0.1\n")[0] + "Frame Time: 0.1\n" + rows + "\n"
    np.testing.assert_array_equal(parse_bvh(text, unit_scale=0.01).positions,
                                  _python_parse(monkeypatch, text).positions)


def test_compiled_rows_equal_the_python_rows_on_a_shared_clip(monkeypatch, shared_motions):
    text = (shared_motions / "cmu" / "02_05_punch_strike.bvh").read_text()
    np.testing.assert_array_equal(parse_bvh(text).positions,
                                  _python_parse(monkeypatch, text).positions)


@pytest.mark.parametrize("bad, message", [
    ("1 2 3 0 0 0 0 0", "frame row has 8 values, expected 9"),
    ("1 2 3 0 0 0 0 0 0 0", "frame row has 10 values, expected 9"),
    ("1 2 3 0 0 x 0 0 0", "non-numeric value 'x'"),
    ("1 2 3 0 0 1e999 0 0 0", "non-finite value"),
    ("1 2 3 0 0 nan 0 0 0", "non-finite value"),
])
def test_bad_rows_name_the_same_line_either_way(monkeypatch, bad, message):
    text = THREE_JOINTS.replace("1 2 3 90 0 0 0 0 0", bad)
    for parse in (lambda t: parse_bvh(t, unit_scale=0.01),
                  lambda t: _python_parse(monkeypatch, t)):
        with pytest.raises(InputFileError, match=message) as error:
            parse(text)
        assert str(error.value).startswith("<string>:20 ")
