"""Tests of cclik_drake.motion.asf_amc on a hand-written two-bone skeleton."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cclik_drake.exceptions import ConfigError, InputFileError
from cclik_drake.motion.asf_amc import DEFAULT_AMC_FRAME_TIME, read_asf_amc

ASF = """\
# A root and two bones: 'upper' 10 units along y, 'lower' 5 units along x whose local
# frame is turned 90 deg about z (so its rx dof turns about the world y axis).
:version 1.10
:name test
:units
  mass 1.0
  length 1.0
  angle deg
:documentation
  hand written
:root
  order TX TY TZ RX RY RZ
  axis XYZ
  position 0 0 0
  orientation 0 0 0
:bonedata
  begin
    id 1
    name upper
    direction 0 1 0
    length 10
    axis 0 0 0 XYZ
    dof rx ry rz
    limits (-180.0 180.0)
           (-180.0 180.0)
           (-180.0 180.0)
  end
  begin
    id 2
    name lower
    direction 2 0 0
    length 5
    axis 0 0 90 XYZ
    dof rx
    limits (-180.0 180.0)
  end
:hierarchy
  begin
    root upper
    upper lower
  end
"""

AMC = """\
#!OML:ASF test.asf
:FULLY-SPECIFIED
:DEGREES
1
root 1 2 3 0 0 0
upper 0 0 0
lower 0
2
root 1 2 3 0 0 0
upper 0 0 0
lower 90
3
root 0 0 0 0 0 90
upper 0 0 0
lower 90
4
root 0 0 0 0 0 0
upper 0 0 90
lower 0
5
root 0 0 0 90 0 90
upper 0 0 0
lower 0
"""

# Expected (root, upper end, lower end) per frame, file units and y-up axes.
EXPECTED = [
    [(1, 2, 3), (1, 12, 3), (6, 12, 3)],
    # L = C Rx(90) C^-1 with C = Rz(90) is Ry(90): (5, 0, 0) -> (0, 0, -5).
    [(1, 2, 3), (1, 12, 3), (1, 12, -2)],
    # Root Rz(90): upper (0, 10, 0) -> (-10, 0, 0); lower Rz(90) Ry(90) (5, 0, 0) = (0, 0, -5).
    [(0, 0, 0), (-10, 0, 0), (-10, 0, -5)],
    # Upper rz 90 turns both bones: lower (5, 0, 0) -> (0, 5, 0).
    [(0, 0, 0), (-10, 0, 0), (-10, 5, 0)],
    # Root RX 90, RZ 90 with axis XYZ is Rz(90) Rx(90): (0, 10, 0) -> (0, 0, 10) and
    # (5, 0, 0) -> (0, 5, 0) (Rx Rz would give (-10, 0, 0) and (0, 0, 5)).
    [(0, 0, 0), (0, 0, 10), (0, 5, 10)],
]


def _robot(p) -> np.ndarray:
    x, y, z = p
    return np.array([z, x, y], dtype=float)


@pytest.fixture
def files(tmp_path):
    def write(asf: str = ASF, amc: str = AMC):
        asf_path, amc_path = tmp_path / "test.asf", tmp_path / "test.amc"
        asf_path.write_text(asf)
        amc_path.write_text(amc)
        return asf_path, amc_path
    return write


def test_positions_by_hand(files):
    clip = read_asf_amc(*files(), length_scale=0.01)
    assert clip.joint_names == ("root", "upper", "lower")
    assert clip.parents == (-1, 0, 1)
    assert clip.rig == "asf"
    assert clip.num_frames == len(EXPECTED)
    assert clip.frame_time == pytest.approx(DEFAULT_AMC_FRAME_TIME)
    for frame, points in enumerate(EXPECTED):
        for joint, p in enumerate(points):
            np.testing.assert_allclose(clip.positions[frame, joint], 0.01 * _robot(p),
                                       atol=1e-12, err_msg=f"frame {frame} joint {joint}")


def test_length_units(files):
    inch = read_asf_amc(*files())
    np.testing.assert_allclose(inch.positions[0, 1], 0.0254 * _robot((1, 12, 3)))
    cmu = read_asf_amc(*files(asf=ASF.replace("length 1.0", "length 0.45")))
    np.testing.assert_allclose(cmu.positions[0, 1], 0.0254 / 0.45 * _robot((1, 12, 3)))


def test_radians_and_frame_time(files):
    amc = AMC.replace(":DEGREES", ":RADIANS").replace("lower 90", f"lower {np.pi / 2}")
    clip = read_asf_amc(*files(amc=amc), length_scale=0.01, frame_time=0.01)
    assert clip.frame_time == 0.01
    np.testing.assert_allclose(clip.positions[1, 2], 0.01 * _robot((1, 12, -2)), atol=1e-12)


@pytest.mark.parametrize("kwargs", [{"frame_time": 0.0}, {"length_scale": -1.0}])
def test_bad_keywords(files, kwargs):
    with pytest.raises(ConfigError):
        read_asf_amc(*files(), **kwargs)


@pytest.mark.parametrize("which, old, new, fragment", [
    ("amc", "lower 90\n3", "lower\n3", "has 0 values, expected 1"),
    ("amc", "upper 0 0 90", "upper 0 zero 90", "non-numeric"),
    ("amc", "upper 0 0 90", "upper 0 nan 90", "non-finite"),
    ("amc", "lower 0\n5", "elbow 0\n5", "not in the ASF skeleton"),
    ("amc", "5\nroot 0 0 0 90 0 90\n", "5\n", "missing bones"),
    ("amc", AMC, ":FULLY-SPECIFIED\n", "zero frames"),
    ("amc", "1\nroot", "root", "frame number"),
    ("asf", ":hierarchy", ":nohierarchy", "missing :hierarchy"),
    ("asf", "    dof rx\n", "    dof tx\n", "unsupported dof"),
    ("asf", "upper lower", "upper lower elbow", "unknown bone"),
    ("asf", "    length 5\n", "    length five\n", "expected numbers"),
    ("asf", "axis 0 0 90 XYZ", "axis 0 0 90 XXY", "axis order"),
    ("asf", "    root upper\n", "    root\n", "not in the hierarchy"),
    ("asf", "name lower", "name upper", "duplicate bone"),
    ("asf", ASF[ASF.index("    dof rx\n"):], "    dof rx\n", "truncated bonedata"),
])
def test_bad_files(files, which, old, new, fragment):
    source = ASF if which == "asf" else AMC
    assert old in source
    mangled = source.replace(old, new)
    asf_path, amc_path = files(**{which: mangled})
    with pytest.raises(InputFileError, match=fragment) as info:
        read_asf_amc(asf_path, amc_path)
    assert str(asf_path if which == "asf" else amc_path) in str(info.value)


def test_missing_files(tmp_path, files):
    asf_path, amc_path = files()
    with pytest.raises(InputFileError, match="no such file"):
        read_asf_amc(tmp_path / "none.asf", amc_path)
    with pytest.raises(InputFileError, match="directory"):
        read_asf_amc(asf_path, tmp_path)


@settings(max_examples=200, deadline=None)
@given(which=st.sampled_from(["asf", "amc"]), cut=st.integers(0, 10_000),
       length=st.integers(0, 10), junk=st.text(max_size=10))
def test_mangled_files_only_ever_raise_input_file_error(tmp_path_factory, which, cut, length,
                                                        junk):
    folder = tmp_path_factory.mktemp("mangled")
    texts = {"asf": ASF, "amc": AMC}
    text = texts[which]
    cut = cut % len(text)
    texts[which] = text[:cut] + junk + text[cut + length:]
    (folder / "t.asf").write_text(texts["asf"])
    (folder / "t.amc").write_text(texts["amc"])
    try:
        clip = read_asf_amc(folder / "t.asf", folder / "t.amc")
    except InputFileError as error:
        assert str(folder) in str(error)
    else:
        assert np.all(np.isfinite(clip.positions))
