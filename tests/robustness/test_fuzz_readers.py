"""Property-based tests of the BVH and DeepMimic readers.

* Malformed input (token deletions, duplications and replacements of a valid file,
  truncation, random bytes): the reader returns a clip or raises ``InputFileError``,
  never anything else, and a returned clip is finite.
* Random *valid* files (random hierarchies, channel orders, joint types and values):
  the reader returns a clip with finite positions whose bone lengths are constant over
  the frames and equal to the file's offsets.

Each test's example count is bounded (all of them together run in well under 30 s).
"""

from __future__ import annotations

import json
import math
import os
import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cclik_drake.exceptions import InputFileError
from cclik_drake.motion.bvh import parse_bvh
from cclik_drake.motion.reading import read_motion
from tests.robustness.samples import GOOD_BVH, GOOD_DEEPMIMIC, deepmimic_character

# Examples per test; raise CCLIK_FUZZ_EXAMPLES for a longer local fuzzing campaign.
_EXAMPLES = int(os.environ.get("CCLIK_FUZZ_EXAMPLES", "250"))
_SETTINGS = settings(max_examples=_EXAMPLES, deadline=None,
                     suppress_health_check=[HealthCheck.too_slow])

# Tokens a mutation may insert: structure words, odd numbers, junk.
_BVH_TOKENS = ["{", "}", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION",
               "HIERARCHY", "Frames:", "Frame", "Time:", "0", "1", "-1", "3", "6", "7",
               "12", "nan", "inf", "-inf", "1e308", "-1e308", "1e-320", "Xrotation",
               "Yposition", "Zrotation", "x", "", "\n", "\t", "\x00", "\u00e9", "\x7f",
               "99999999999999999999999", "0.0333333", "-0.0333333", "Hips", "Spine"]
_JSON_TOKENS = ["[", "]", "{", "}", ",", ":", '"Frames"', '"Loop"', "0", "1", "-1", "0.0",
                "1e308", "-1e308", "NaN", "Infinity", "-Infinity", "null", "true", '"x"',
                "[]", "{}", "[[1]]", "\n", "\x00", "\u00e9", "9" * 400]


def _mutations(text: str, pool: list[str], split: str):
    """Strategy: ``text`` with 1-4 token edits, maybe truncated, maybe with random bytes."""

    @st.composite
    def build(draw) -> bytes:
        tokens = re.split(split, text)
        edits = draw(st.lists(st.tuples(
            st.sampled_from(["delete", "duplicate", "replace", "insert", "swap"]),
            st.integers(0, 10**6), st.sampled_from(pool)), min_size=1, max_size=4))
        for op, index, token in edits:
            if not tokens:
                tokens = [token]
                continue
            i = index % len(tokens)
            if op == "delete":
                del tokens[i]
            elif op == "duplicate":
                tokens.insert(i, tokens[i])
            elif op == "replace":
                tokens[i] = token
            elif op == "insert":
                tokens.insert(i, token)
            else:
                j = (index // 7) % len(tokens)
                tokens[i], tokens[j] = tokens[j], tokens[i]
        data = "".join(tokens).encode("utf-8")
        if draw(st.integers(0, 3)) == 0:
            data = data[:draw(st.integers(0, len(data)))]
        if draw(st.integers(0, 3)) == 0:
            at = draw(st.integers(0, len(data)))
            data = data[:at] + draw(st.binary(min_size=1, max_size=16)) + data[at:]
        return data

    return build()


def _check_parses_or_input_file_error(path, **kwargs) -> None:
    try:
        with warnings.catch_warnings():
            # A numpy overflow warning would be a second stderr line on the command line.
            warnings.simplefilter("error", RuntimeWarning)
            clip = read_motion(path, **kwargs)
    except InputFileError as error:
        assert str(path) in str(error)
        assert len(str(error).splitlines()) == 1, str(error)
    else:
        assert clip.num_frames >= 1 and clip.frame_time > 0
        assert np.all(np.isfinite(clip.positions))


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz")
    (path / "humanoid3d_character.txt").write_text(deepmimic_character())
    return path


@_SETTINGS
@given(data=_mutations(GOOD_BVH, _BVH_TOKENS, r"(\s+)"))
def test_mutated_bvh_parses_or_raises_input_file_error(folder, data):
    path = folder / "mutated.bvh"
    path.write_bytes(data)
    _check_parses_or_input_file_error(path)


@_SETTINGS
@given(data=_mutations(GOOD_DEEPMIMIC, _JSON_TOKENS, r"([\[\],:\s])"))
def test_mutated_deepmimic_parses_or_raises_input_file_error(folder, data):
    path = folder / "mutated.txt"
    path.write_bytes(data)
    _check_parses_or_input_file_error(path)


@settings(max_examples=max(1, _EXAMPLES // 2), deadline=None)
@given(data=st.binary(max_size=400), extension=st.sampled_from([".bvh", ".txt", ".json"]))
def test_random_bytes_raise_input_file_error(folder, data, extension):
    path = folder / f"random{extension}"
    path.write_bytes(data)
    _check_parses_or_input_file_error(path)


_ROW_VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(),
                        st.none(), st.booleans(), st.text(max_size=3),
                        st.lists(st.floats(-1, 1), max_size=2))


@_SETTINGS
@given(rows=st.lists(st.lists(_ROW_VALUES, min_size=40, max_size=48), min_size=1, max_size=4),
       extra=st.dictionaries(st.sampled_from(["Loop", "Frames", "x"]), _ROW_VALUES,
                             max_size=2))
def test_structurally_odd_deepmimic_rows(folder, rows, extra):
    """Rows of random length holding NaN, strings, null, booleans and nested lists."""
    path = folder / "rows.txt"
    document = {**extra, "Frames": rows}
    path.write_text(json.dumps(document, allow_nan=True))
    _check_parses_or_input_file_error(path)


# -- random valid files ---------------------------------------------------------------

_ROTATIONS = ["Xrotation", "Yrotation", "Zrotation"]
_POSITIONS = ["Xposition", "Yposition", "Zposition"]
_coordinate = st.floats(-60.0, 60.0, allow_nan=False)
_angle = st.floats(-720.0, 720.0, allow_nan=False)


@st.composite
def _valid_bvh(draw):
    """(text, {joint name: offset length [file units]}) of a random valid BVH."""
    num_joints = draw(st.integers(1, 7))
    parents = [-1] + [draw(st.integers(0, j - 1)) for j in range(1, num_joints)]
    children = {j: [k for k in range(num_joints) if parents[k] == j] for j in range(num_joints)}
    offsets = [draw(st.tuples(_coordinate, _coordinate, _coordinate)) for _ in range(num_joints)]
    channels = []
    for j in range(num_joints):
        if j == 0:  # the root: any subset of the six channels, in any order
            pool = _POSITIONS + _ROTATIONS
            names = draw(st.lists(st.sampled_from(pool), unique=True, max_size=6))
        else:  # rotations only, so bone lengths are fixed by the offsets
            names = draw(st.lists(st.sampled_from(_ROTATIONS), unique=True, max_size=3))
        channels.append(names)
    if not any(channels):
        channels[0] = ["Zrotation"]
    end_sites = {j: draw(st.tuples(_coordinate, _coordinate, _coordinate))
                 for j in range(num_joints) if not children[j] and draw(st.booleans())}
    lengths: dict[str, float] = {}
    order: list[int] = []
    lines = ["HIERARCHY"]

    def write(j: int, depth: int) -> None:
        pad = "  " * depth
        order.append(j)
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} J{j}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(repr(v) for v in offsets[j])}")
        lines.append(f"{pad}  CHANNELS {len(channels[j])} {' '.join(channels[j])}".rstrip())
        if j:
            lengths[f"J{j}"] = math.dist(offsets[j], (0.0, 0.0, 0.0))
        for k in children[j]:
            write(k, depth + 1)
        if j in end_sites:
            lines.extend([f"{pad}  End Site", f"{pad}  {{",
                          f"{pad}    OFFSET {' '.join(repr(v) for v in end_sites[j])}",
                          f"{pad}  }}"])
            lengths[f"J{j}_end"] = math.dist(end_sites[j], (0.0, 0.0, 0.0))
        lines.append(f"{pad}}}")

    write(0, 0)
    num_frames = draw(st.integers(1, 4))
    frame_time = draw(st.floats(1e-3, 0.5))
    lines += ["MOTION", f"Frames: {num_frames}", f"Frame Time: {frame_time!r}"]
    for _ in range(num_frames):
        row = []
        for j in order:
            for name in channels[j]:
                row.append(draw(_coordinate if name.endswith("position") else _angle))
        lines.append(" ".join(repr(v) for v in row))
    return "\n".join(lines) + "\n", lengths, frame_time


@_SETTINGS
@given(sample=_valid_bvh())
def test_random_valid_bvh_has_constant_bone_lengths(sample):
    text, lengths, frame_time = sample
    clip = parse_bvh(text, "random.bvh", unit_scale=0.01)
    assert np.all(np.isfinite(clip.positions))
    assert clip.frame_time == pytest.approx(frame_time)
    bones = clip.bone_lengths()  # (N, J) [m]
    for name, length in lengths.items():
        j = clip.joint_names.index(name)
        np.testing.assert_allclose(bones[:, j], 0.01 * length, atol=1e-9, err_msg=name)


_unit_quaternion = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(
    lambda q: math.hypot(*q) > 1e-2)


@st.composite
def _valid_deepmimic(draw):
    """(character text, motion text, attach lengths [m]) of a random valid DeepMimic pair."""
    num_joints = draw(st.integers(1, 8))
    joints, lengths = [], {}
    for k in range(num_joints):
        attach = draw(st.tuples(*[st.floats(-0.5, 0.5)] * 3)) if k else (0.0, 0.0, 0.0)
        kind = "none" if k == 0 else draw(st.sampled_from(["spherical", "revolute", "fixed"]))
        joints.append({"ID": k, "Name": f"j{k}", "Type": kind,
                       "Parent": -1 if k == 0 else draw(st.integers(0, k - 1)),
                       "AttachX": attach[0], "AttachY": attach[1], "AttachZ": attach[2]})
        if k:
            lengths[f"j{k}"] = math.dist(attach, (0.0, 0.0, 0.0))
    num_frames = draw(st.integers(1, 4))
    duration = draw(st.floats(1e-3, 0.5))
    rows = []
    for f in range(num_frames):
        row = [duration if f < num_frames - 1 or num_frames == 1 else 0.0]
        row += list(draw(st.tuples(*[st.floats(-5.0, 5.0)] * 3)))
        row += list(draw(_unit_quaternion))
        for joint in joints[1:]:
            if joint["Type"] == "spherical":
                row += list(draw(_unit_quaternion))
            elif joint["Type"] == "revolute":
                row.append(draw(st.floats(-10.0, 10.0)))
        rows.append(row)
    character = json.dumps({"Skeleton": {"Joints": joints}})
    return character, json.dumps({"Loop": "none", "Frames": rows}), lengths, duration


@_SETTINGS
@given(sample=_valid_deepmimic())
def test_random_valid_deepmimic_has_constant_bone_lengths(folder, sample):
    character, motion, lengths, duration = sample
    (folder / "character.json").write_text(character)
    (folder / "random.txt").write_text(motion)
    clip = read_motion(folder / "random.txt", character=folder / "character.json")
    assert np.all(np.isfinite(clip.positions))
    assert clip.frame_time == pytest.approx(duration)
    bones = clip.bone_lengths()
    for name, length in lengths.items():
        j = clip.joint_names.index(name)
        np.testing.assert_allclose(bones[:, j], length, atol=1e-9, err_msg=name)
