"""Pose and command datagrams: round trips, conversions and strict rejection."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cclik_drake.exceptions import CclikError
from cclik_drake.online.protocol import (
    MAX_DATAGRAM_BYTES,
    PROTOCOL_VERSION,
    Y_UP_TO_Z_UP,
    CommandMessage,
    MalformedDatagramError,
    PoseFrame,
    UnsupportedVersionError,
    encode_command,
    encode_pose,
    parse_command,
    parse_pose,
)

JOINTS = {"waist": (0.0, 0.0, 1.0), "neck": (0.01, -0.02, 1.5), "left_wrist": (0.3, 0.2, 1.1)}


def _pose_document(**changes) -> dict:
    document = {"v": 1, "seq": 7, "t": 0.125, "units": "m", "up": "z",
                "joints": {k: list(v) for k, v in JOINTS.items()}}
    document.update(changes)
    return document


def _bytes(document) -> bytes:
    return json.dumps(document).encode()


def test_pose_round_trip_is_exact():
    frame = PoseFrame(seq=3, t=1.0 / 3.0, joints=JOINTS, rig="synthetic")
    back = parse_pose(encode_pose(frame))
    assert (back.seq, back.t, back.units, back.up, back.rig) == (3, 1.0 / 3.0, "m", "z",
                                                                  "synthetic")
    assert back.joints == {k: tuple(v) for k, v in JOINTS.items()}
    assert json.loads(encode_pose(frame))["v"] == PROTOCOL_VERSION


def test_command_round_trip_with_and_without_names():
    message = CommandMessage(seq=200, t=1.001, t_frame=0.95, q=[0.1, -0.2], qdot=[0.0, 1.5],
                             min_distance=0.021, joint_names=["a", "b"], mode="tracking")
    back = parse_command(encode_command(message))
    assert (back.seq, back.t, back.t_frame, back.q, back.qdot, back.min_distance,
            back.joint_names, back.mode) == (200, 1.001, 0.95, (0.1, -0.2), (0.0, 1.5), 0.021,
                                             ("a", "b"), "tracking")
    bare = parse_command(encode_command(CommandMessage(seq=1, t=0.0, t_frame=None, q=[0.0],
                                                       qdot=[0.0], min_distance=None)))
    assert bare.t_frame is None and bare.min_distance is None and bare.joint_names is None


def test_units_and_y_up_are_converted_to_metres_z_up():
    p_robot = np.array([0.4, 0.1, 1.2])
    p_mocap_cm = 100.0 * (Y_UP_TO_Z_UP.T @ p_robot)
    frame = parse_pose(_bytes(_pose_document(units="cm", up="y",
                                             joints={"waist": p_mocap_cm.tolist()})))
    np.testing.assert_allclose(frame.positions_m_z_up()["waist"], p_robot, atol=1e-12)
    assert np.isclose(np.linalg.det(Y_UP_TO_Z_UP), 1.0)


def test_extension_keys_are_ignored():
    frame = parse_pose(_bytes(_pose_document(x_tracker="openpose", x_confidence=0.9)))
    assert frame.seq == 7


MALFORMED = {
    "empty": b"",
    "not_utf8": b"\xff\xfe{}",
    "not_json": b"{nope",
    "truncated": _bytes(_pose_document())[:-5],
    "array": b"[1, 2]",
    "nan_literal": _bytes(_pose_document()).replace(b'"t": 0.125', b'"t": NaN'),
    "infinity_in_joint": _bytes(_pose_document()).replace(b"1.5", b"Infinity"),
    "duplicate_key": b'{"v": 1, "v": 1, "seq": 1, "t": 0, "units": "m", "up": "z", '
                     b'"joints": {"a": [0, 0, 0]}}',
    "missing_seq": _bytes({k: v for k, v in _pose_document().items() if k != "seq"}),
    "missing_units": _bytes({k: v for k, v in _pose_document().items() if k != "units"}),
    "missing_version": _bytes({k: v for k, v in _pose_document().items() if k != "v"}),
    "bool_version": _bytes(_pose_document(v=True)),
    "negative_seq": _bytes(_pose_document(seq=-1)),
    "float_seq": _bytes(_pose_document(seq=1.5)),
    "string_t": _bytes(_pose_document(t="0.1")),
    "bool_t": _bytes(_pose_document(t=False)),
    "bad_units": _bytes(_pose_document(units="inch")),
    "bad_up": _bytes(_pose_document(up="x")),
    "joints_list": _bytes(_pose_document(joints=[[0, 0, 0]])),
    "no_joints": _bytes(_pose_document(joints={})),
    "two_coordinates": _bytes(_pose_document(joints={"a": [0, 0]})),
    "string_coordinate": _bytes(_pose_document(joints={"a": [0, "0", 0]})),
    "empty_joint_name": _bytes(_pose_document(joints={"": [0, 0, 0]})),
    "too_many_joints": _bytes(_pose_document(joints={f"j{i}": [0, 0, 0] for i in range(300)})),
    "unknown_key": _bytes(_pose_document(tim=0.1)),
    "empty_rig": _bytes(_pose_document(rig="")),
    "oversized": b" " * (MAX_DATAGRAM_BYTES + 1),
}


@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_malformed_pose_datagrams_raise_the_specific_error(name):
    with pytest.raises(MalformedDatagramError) as info:
        parse_pose(MALFORMED[name])
    assert isinstance(info.value, CclikError)
    assert info.value.reason


def test_wrong_version_raises_unsupported_version():
    with pytest.raises(UnsupportedVersionError, match="version 2"):
        parse_pose(_bytes(_pose_document(v=2)))


def test_a_pose_is_not_a_command_and_vice_versa():
    pose = encode_pose(PoseFrame(seq=0, t=0.0, joints=JOINTS))
    command = encode_command(CommandMessage(seq=0, t=0.0, t_frame=None, q=[0.0], qdot=[0.0]))
    with pytest.raises(MalformedDatagramError):
        parse_command(pose)
    with pytest.raises(MalformedDatagramError):
        parse_pose(command)


@pytest.mark.parametrize("changes", [
    {"q": [0.0, 1.0], "qdot": [0.0]},
    {"q": [math.nan], "qdot": [0.0]},
    {"joint_names": ["a", "b"]},
    {"mode": "dancing"},
    {"min_distance": math.inf},
])
def test_invalid_commands_are_rejected(changes):
    fields = dict(seq=0, t=0.0, t_frame=None, q=[0.0], qdot=[0.0])
    fields.update(changes)
    with pytest.raises(MalformedDatagramError):
        CommandMessage(**fields)


def test_encoders_never_write_non_finite_numbers():
    with pytest.raises(MalformedDatagramError):
        PoseFrame(seq=0, t=0.0, joints={"a": (0.0, math.nan, 0.0)})
