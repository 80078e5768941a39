"""Playing a clip as a pose stream, and the fault injection of the test sender."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.joint_map import BUILTIN_JOINT_MAPS
from cclik_drake.online.protocol import MalformedDatagramError, parse_pose
from cclik_drake.online.sender import (
    FaultInjection,
    clip_frames,
    schedule_datagrams,
    send_schedule,
)
from cclik_drake.online.transport import InMemorySink


def test_frames_follow_the_clip_at_its_rate(default_clip):
    frames = list(clip_frames(default_clip))
    assert len(frames) == default_clip.num_frames
    assert [f.seq for f in frames[:3]] == [0, 1, 2] and frames[-1].t == pytest.approx(12.0)
    assert set(frames[0].joints) == set(default_clip.joint_names)
    assert frames[0].rig == "synthetic"
    np.testing.assert_allclose(frames[100].joints["left_wrist"],
                               default_clip.joint_positions("left_wrist")[100])


def test_resampling_looping_and_y_up(default_clip):
    frames = list(clip_frames(default_clip, rate=120.0, duration=1.0))
    assert len(frames) == 121 and frames[1].t == pytest.approx(1 / 120)
    mid = 0.5 * (default_clip.positions[0] + default_clip.positions[1])
    np.testing.assert_allclose(frames[1].joints["neck"], mid[1], atol=1e-12)
    looped = list(clip_frames(default_clip, loop=True, duration=13.0))
    assert looped[-1].t == pytest.approx(13.0)
    np.testing.assert_allclose(looped[60 * 13].joints["waist"], default_clip.positions[60, 0])
    y_up = next(iter(clip_frames(default_clip, up="y")))
    np.testing.assert_allclose(y_up.positions_m_z_up()["neck"], default_clip.positions[0, 1])


def test_frames_use_the_joint_names_of_the_built_in_map(default_clip):
    cmu = BUILTIN_JOINT_MAPS["cmu"].joints
    clip = MotionClip(joint_names=tuple(cmu[d] for d in default_clip.joint_names) + ("Toe",),
                      parents=default_clip.parents + (0,),
                      positions=np.concatenate([default_clip.positions[:10],
                                                default_clip.positions[:10, :1]], axis=1),
                      frame_time=default_clip.frame_time, rig="cmu")
    frame = next(iter(clip_frames(clip)))
    assert set(frame.joints) == set(cmu.values()) and frame.rig == "cmu"


def test_fault_injection_is_reproducible_and_roughly_as_asked(default_clip):
    faults = FaultInjection(drop_probability=0.1, duplicate_probability=0.1,
                            reorder_probability=0.1, garbage_probability=0.1,
                            silences=[[2.0, 0.5]], seed=3)
    frames = list(clip_frames(default_clip))
    first = list(schedule_datagrams(frames, faults))
    assert first == list(schedule_datagrams(frames, faults))
    kinds = [d.kind for d in first]
    n = len(frames)
    assert kinds.count("silenced") == 30
    for kind in ("dropped", "duplicate", "reordered", "garbage"):
        assert 0.05 * n < kinds.count(kind) < 0.15 * n, kind
    assert all(a.time <= b.time for a, b in zip(first, first[1:], strict=False))
    sent = [d for d in first if d.kind in ("frame", "reordered")]
    assert any(b.t < a.t for a, b in zip(sent, sent[1:], strict=False))  # reordered: late
    assert not any(2.0 <= d.t < 2.5 for d in sent)
    for datagram in first:
        if datagram.kind == "garbage":
            with pytest.raises(MalformedDatagramError):
                parse_pose(datagram.payload)
        elif datagram.kind in ("frame", "duplicate", "reordered"):
            assert parse_pose(datagram.payload).seq == datagram.seq


def test_no_faults_sends_every_frame_once(default_clip):
    frames = list(clip_frames(default_clip, duration=1.0))
    assert [d.kind for d in schedule_datagrams(frames)] == ["frame"] * len(frames)


@pytest.mark.parametrize("bad", [{"drop_probability": 1.5}, {"silences": [[1.0, 0.0]]},
                                 {"silences": [[1.0]]}, {"garbage_probability": math.nan}])
def test_invalid_faults_are_rejected(bad, default_clip):
    with pytest.raises(ConfigError):
        list(schedule_datagrams(clip_frames(default_clip), FaultInjection(**bad)))


def test_send_schedule_is_paced_by_the_wall_clock_and_stoppable(default_clip):
    frames = list(clip_frames(default_clip, rate=100.0, duration=0.2))
    sink = InMemorySink()
    report = send_schedule(schedule_datagrams(frames), sink)
    assert report.sent == {"frame": 21} and not report.interrupted
    assert 0.18 < report.wall_duration < 0.5
    times = [t for t, _ in sink.datagrams]
    assert times[10] - times[0] == pytest.approx(0.1, abs=0.05)
    assert len(report.send_times) == 21
    stop = threading.Event()
    stop.set()
    stopped = send_schedule(schedule_datagrams(frames), InMemorySink(), stop_event=stop)
    assert stopped.interrupted and stopped.sent == {}
