"""``cclik-drake stream`` and ``send`` end to end over 127.0.0.1.

The streamer runs in a subprocess (as deployed); a sender thread here plays the default
clip into it with injected faults, and a collector thread receives its commands.
"""

from __future__ import annotations

import json
import signal
import threading
import time

import numpy as np
import pytest

from cclik_drake.cli import main
from cclik_drake.model import load_robot_model
from cclik_drake.motion.default_motion import default_motion_clip
from cclik_drake.online.latency_bench import CommandCollector, StreamProcess
from cclik_drake.online.protocol import parse_pose
from cclik_drake.online.sender import FaultInjection, play_clip
from cclik_drake.online.transport import DatagramQueue, Endpoint, UdpReceiver, UdpSender
from cclik_drake.systems.robot_kinematics import RobotKinematics

STREAM_SECONDS = 6.0
RATE = 200.0


def test_live_stream_with_faults_gives_collision_free_commands_at_the_controller_rate(
        tmp_path):
    summary_path = tmp_path / "summary.json"
    faults = FaultInjection(drop_probability=0.05, duplicate_probability=0.05,
                            reorder_probability=0.05, garbage_probability=0.05,
                            silences=[[1.5, 1.5]], seed=7)
    with CommandCollector() as collector:
        process = StreamProcess(["--send", str(collector.endpoint), "--duration",
                                 f"{STREAM_SECONDS:g}", "--summary", str(summary_path)])
        try:
            with UdpSender(process.endpoint) as sink:
                report = play_clip(default_motion_clip(duration=4.5), sink, faults=faults)
            code = process.wait(timeout=60.0)
        finally:
            process.kill()
        time.sleep(0.2)
    assert code == 0, "".join(process.stderr_lines[-10:])
    assert "stream finished" in process.stdout
    assert report.sent["garbage"] > 0 and report.sent["duplicate"] > 0
    assert report.sent["reordered"] > 0 and report.dropped > 90  # 1.5 s silence + drops

    messages = [m for _, m in collector.messages]
    expected = STREAM_SECONDS * RATE
    assert abs(len(messages) - expected) <= 0.02 * expected
    seqs = np.array([m.seq for m in messages])
    assert np.all(np.diff(seqs) > 0) and collector.malformed == 0

    summary = json.loads(summary_path.read_text())
    frames = summary["frames"]
    assert frames["malformed"] == report.sent["garbage"]
    assert frames["duplicate"] >= 1 and frames["late"] >= 1 and frames["lost"] >= 1
    assert frames["resumes"] == 2  # the start, and after the silence
    assert summary["commands_sent"] == len(messages)
    # Paced to real time (1.0 on an idle machine, see benchmarks/online_latency.md); the
    # bound is loose because CI machines are shared. The command count above is per
    # controller second, whatever the load.
    assert 0.5 < summary["realtime_factor"] < 1.02

    modes = [m.mode for m in messages]
    first_rest = modes.index("resting")
    assert "tracking" in modes[:first_rest] and "tracking" in modes[first_rest:]
    t_frames = [m.t_frame for m in messages if m.t_frame is not None]
    assert np.all(np.diff(t_frames) >= 0)

    _, robot = load_robot_model()
    names = messages[0].joint_names
    assert names == robot.joint_names
    q = np.array([m.q for m in messages])
    assert np.all(q >= robot.q_lower - 1e-9) and np.all(q <= robot.q_upper + 1e-9)
    distances = [m.min_distance for m in messages]
    assert all(d is not None and d >= 0.0 for d in distances)
    # Independent check of the commanded robot (every 10th command): no penetration.
    robot_diagram, robot = load_robot_model()
    kinematics = RobotKinematics(robot_diagram, robot, ("waist",))
    context = robot_diagram.CreateDefaultContext()
    lowest = np.inf
    for row in q[::10]:
        kinematics.set_positions(context, row)
        pairs = kinematics.pair_distances(context, jacobian_distance=-np.inf)
        lowest = min(lowest, float(np.min(pairs.distance)))
    assert lowest >= 0.0


def test_stream_exits_cleanly_on_ctrl_c():
    process = StreamProcess([])
    try:
        time.sleep(0.5)
        process.process.send_signal(signal.SIGINT)
        code = process.wait(timeout=30.0)
    finally:
        process.kill()
    assert code == 0
    assert "stream interrupted" in process.stdout


def test_send_command_streams_a_clip_to_a_loopback_port(capsys):
    queue = DatagramQueue()
    with UdpReceiver(Endpoint("127.0.0.1", 0), queue) as receiver:
        code = main(["send", "default", "--to", str(receiver.bound), "--rate", "50",
                     "--duration", "0.3", "--garbage", "0.5", "--seed", "1"])
        deadline = time.monotonic() + 2.0
        while len(queue) < 16 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert code == 0 and "send done" in capsys.readouterr().out
    frames = []
    for item in queue.drain():
        try:
            frames.append(parse_pose(item.payload))
        except Exception:  # noqa: BLE001 - garbage datagrams are expected here
            continue
    assert [f.seq for f in frames] == list(range(16))
    assert frames[1].t == pytest.approx(0.02)


@pytest.mark.parametrize("argv", [
    ["stream", "--listen", "nowhere", "--duration", "1"],
    ["stream", "--listen", "127.0.0.1:0", "--duration", "-1"],
    ["stream", "--listen", "127.0.0.1:0", "--rig", "kinect", "--duration", "1"],
    ["send", "default", "--to", "127.0.0.1:0"],
    ["send", "no_such_clip.bvh", "--to", "127.0.0.1:9"],
])
def test_bad_options_fail_with_one_line(argv, capsys):
    assert main(argv) == 2
    assert "error:" in capsys.readouterr().err


def test_interrupting_the_sender_thread_is_prompt():
    stop = threading.Event()
    queue = DatagramQueue()
    with UdpReceiver(Endpoint("127.0.0.1", 0), queue) as receiver, \
            UdpSender(receiver.bound) as sink:
        timer = threading.Timer(0.2, stop.set)
        timer.start()
        started = time.monotonic()
        report = play_clip(default_motion_clip(), sink, loop=True, stop_event=stop)
        timer.join()
    assert report.interrupted and time.monotonic() - started < 1.0


def test_stream_meshcat_opens_framed_on_the_robot(monkeypatch):
    import cclik_drake.replay as replay

    views = []
    monkeypatch.setattr(replay, "set_camera_view", lambda meshcat, view: views.append(view))
    assert main(["stream", "--listen", "127.0.0.1:0", "--meshcat", "--duration", "0.1",
                 "--no-servo"]) == 0
    (view,) = views
    # Looking at the standing robot from in front of it (it faces +x), a metre or two away.
    assert 0.4 < view.target[2] < 1.0 and abs(view.target[0]) < 0.3
    assert view.camera[0] > 0.5 and 1.0 < np.linalg.norm(view.camera - view.target) < 3.0
