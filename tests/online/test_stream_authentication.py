"""``stream --allow / --key-file`` end to end over loopback.

The streamer runs in a subprocess as deployed. Pose datagrams that must be dropped
(from a source ``--allow`` does not name, sealed with a wrong key, replayed) are sent
first; only then a correct stream. No command before the correct stream may reflect a
pose, the summary must count every dropped datagram, and the status line must show them.
"""

from __future__ import annotations

import json
import os
import socket
import time

import pytest

from cclik_drake.cli import main
from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.default_motion import default_motion_clip
from cclik_drake.online.authentication import SealingSink
from cclik_drake.online.latency_bench import CommandCollector, StreamProcess
from cclik_drake.online.protocol import encode_pose
from cclik_drake.online.sender import clip_frames, play_clip
from cclik_drake.online.streaming import StreamConfig
from cclik_drake.online.transport import InMemorySink, UdpSender

KEY = bytes(range(100, 132))


def _key_file(path, key: bytes = KEY):
    path.write_text(key.hex() + "\n")
    os.chmod(path, 0o600)
    return path


class _Recorder:
    """A sink that forwards and keeps what it sent (to replay it later)."""

    def __init__(self, sink) -> None:
        self.sink = sink
        self.sent: list[bytes] = []

    def send(self, payload: bytes) -> None:
        self.sent.append(payload)
        self.sink.send(payload)


def _send_from(host: str, endpoint, payloads) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, 0))
        for payload in payloads:
            sock.sendto(payload, (endpoint.host, endpoint.port))
            time.sleep(0.002)


@pytest.mark.parametrize(("argv", "message"), [
    (["--listen", "0.0.0.0:0"], "not a loopback address"),
    (["--listen", "0.0.0.0:0", "--allow", "10.0.0.0/33"], "--allow '10.0.0.0/33'"),
    (["--listen", "0.0.0.0:0", "--key-file", "/no/such/key"], "cannot read key file"),
    (["--listen", "127.0.0.1:0", "--key-file", "SHORT"], "at least 16 bytes"),
    (["--listen", "127.0.0.1:0", "--key-file", "KEY", "--max-clock-skew", "-1"],
     "max_clock_skew"),
])
def test_unsafe_or_bad_listen_options_fail_with_one_line(argv, message, tmp_path, capsys):
    short = tmp_path / "short.key"
    short.write_text("ab" * 8 + "\n")  # 8 bytes
    argv = [str(short) if a == "SHORT" else str(_key_file(tmp_path / "k")) if a == "KEY"
            else a for a in argv]
    assert main(["stream", *argv, "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.strip().count("\n") == 0, err


def test_send_with_a_bad_key_file_fails_with_one_line(tmp_path, capsys):
    assert main(["send", "default", "--to", "127.0.0.1:9", "--key-file",
                 str(tmp_path / "none.key")]) == 2
    err = capsys.readouterr().err
    assert "cannot read key file" in err and err.strip().count("\n") == 0


def test_any_address_is_accepted_once_senders_are_named_or_keyed(tmp_path):
    for extra in ({"allow": ["192.168.10.0/24"]}, {"key_file": str(_key_file(tmp_path / "k"))}):
        config = StreamConfig(listen="0.0.0.0:9870", **extra)
        config.validate()
    with pytest.raises(ConfigError, match="not a loopback address"):
        StreamConfig(listen="0.0.0.0:9870").validate()
    StreamConfig(listen="localhost:9870").validate()  # loopback: v1 without a decision


def test_dropped_datagrams_never_reach_the_controller_and_are_counted(tmp_path):
    key_path = _key_file(tmp_path / "lab.key")
    wrong = tmp_path / "wrong.key"
    _key_file(wrong, bytes(range(32)))
    summary_path = tmp_path / "summary.json"
    clip = default_motion_clip(duration=2.0)
    frames = list(clip_frames(clip, rate=30.0))
    bodies = [encode_pose(f, version=2) for f in frames[:20]]
    with CommandCollector() as collector:
        process = StreamProcess(["--allow", "127.0.0.1", "--key-file", str(key_path),
                                 "--send", str(collector.endpoint), "--duration", "6",
                                 "--summary", str(summary_path)])
        try:
            endpoint = process.endpoint
            # Right key, source not allowed.
            right_key = SealingSink(InMemorySink(), KEY)
            _send_from("127.0.0.2", endpoint, [right_key.seal(b) for b in bodies])
            # Allowed source, wrong key; allowed source, plain v1 (no key).
            wrong_key = SealingSink(InMemorySink(), bytes(range(32)))
            _send_from("127.0.0.1", endpoint, [wrong_key.seal(b) for b in bodies[:10]])
            _send_from("127.0.0.1", endpoint, [encode_pose(f) for f in frames[:10]])
            bad_end = time.perf_counter()  # the clock of CommandCollector's arrivals
            time.sleep(1.0)
            good_start = time.perf_counter()
            with UdpSender(endpoint) as udp:
                recorder = _Recorder(udp)
                report = play_clip(clip, SealingSink(recorder, KEY), rate=30.0, version=2)
            # The correct stream's datagrams, captured and replayed from the allowed source.
            _send_from("127.0.0.1", endpoint, recorder.sent)
            code = process.wait(timeout=60.0)
        finally:
            process.kill()
        time.sleep(0.2)
    assert code == 0, "".join(process.stderr_lines[-10:])
    good = report.sent["frame"]
    summary = json.loads(summary_path.read_text())
    assert summary["blocked"] == {"refused": 20, "unauthenticated": 20, "replayed": good,
                                  "stale": 0}
    # Only the correct stream reached the reference.
    assert summary["frames"]["received"] == good
    assert summary["frames"]["accepted"] == good
    status = [line for line in process.stderr_lines if "blocked src" in line]
    assert status and f"blocked src 20 auth 20 replay {good} stale 0" in status[-1]
    assert "20 from other sources, 20 unauthenticated" in process.stdout
    before = [m for arrival, m in collector.messages if arrival < good_start]
    after = [m for arrival, m in collector.messages if arrival >= good_start]
    # The controller ran for a while after the dropped datagrams, and none moved it.
    assert sum(arrival > bad_end + 0.2 for arrival, _ in collector.messages
               if arrival < good_start) > 10
    assert all(m.mode == "waiting" and m.t_frame is None for m in before)
    assert any(m.t_frame is not None and m.mode in ("resuming", "tracking") for m in after)



def test_send_key_file_sends_v2_datagrams_the_receiver_accepts(tmp_path, capsys):
    from cclik_drake.online.authentication import ReceivePolicy, load_key
    from cclik_drake.online.protocol import PoseFrame
    from cclik_drake.online.transport import DatagramQueue, Endpoint, UdpReceiver

    key_path = _key_file(tmp_path / "lab.key")
    policy = ReceivePolicy(key=load_key(key_path))
    queue = DatagramQueue()
    with UdpReceiver(Endpoint("127.0.0.1", 0), queue, policy=policy) as receiver:
        code = main(["send", "default", "--to", str(receiver.bound), "--rate", "50",
                     "--duration", "0.3", "--key-file", str(key_path)])
        deadline = time.monotonic() + 2.0
        while len(queue) < 16 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert code == 0 and "v2 HMAC-SHA256" in capsys.readouterr().out
    frames = [item.payload for item in queue.drain()]
    assert all(isinstance(f, PoseFrame) for f in frames)
    assert [f.seq for f in frames] == list(range(16))
    assert policy.counts == {"refused": 0, "unauthenticated": 0, "replayed": 0, "stale": 0}
