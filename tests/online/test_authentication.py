"""Source allow-lists, shared keys and v2 HMAC envelopes.

Everything runs on loopback: 127.0.0.0/8 gives distinct source addresses (a sender
socket bound to 127.0.0.2 reaches a receiver on 127.0.0.1 with source 127.0.0.2).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import socket
import struct
import time

import pytest

from cclik_drake.exceptions import ConfigError, InputFileError
from cclik_drake.online.authentication import (
    ENVELOPE_OVERHEAD,
    MAGIC,
    REPLAY_WINDOW,
    AllowList,
    AuthenticationError,
    Envelope,
    ReceivePolicy,
    ReplayGuard,
    SealingSink,
    load_key,
    open_envelope,
    seal,
    unix_time_us,
)
from cclik_drake.online.protocol import (
    PoseFrame,
    UnsupportedVersionError,
    encode_pose,
    parse_pose,
)
from cclik_drake.online.transport import DatagramQueue, Endpoint, InMemorySink, UdpReceiver

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
SESSION = b"\x01" * 8


def _frame(seq: int) -> PoseFrame:
    return PoseFrame(seq=seq, t=seq / 60, joints={"waist": (0.0, 0.0, 1.0)})


def _body(seq: int) -> bytes:
    return encode_pose(_frame(seq), version=2)


def test_envelope_layout_matches_the_documented_format():
    body = _body(3)
    datagram = seal(KEY, SESSION, 7, 1_700_000_000_123_456, body)
    assert len(datagram) == len(body) + ENVELOPE_OVERHEAD == len(body) + 60
    assert datagram[:4] == MAGIC == b"CCK2"
    assert datagram[4:12] == SESSION
    assert struct.unpack(">Q", datagram[12:20]) == (7,)
    assert struct.unpack(">q", datagram[20:28]) == (1_700_000_000_123_456,)
    assert datagram[28:-32] == body
    # The tag, computed independently: HMAC-SHA256 over everything before it.
    assert datagram[-32:] == hmac.new(KEY, datagram[:-32], hashlib.sha256).digest()
    assert open_envelope(KEY, datagram) == Envelope(SESSION, 7, 1_700_000_000_123_456, body)


def test_wrong_key_tampering_and_plain_datagrams_do_not_verify():
    datagram = seal(KEY, SESSION, 0, unix_time_us(), _body(0))
    with pytest.raises(AuthenticationError, match="does not verify"):
        open_envelope(OTHER_KEY, datagram)
    for index in (4, 12, 20, 40, len(datagram) - 1):  # session, counter, sent, body, tag
        altered = bytearray(datagram)
        altered[index] ^= 0x01
        with pytest.raises(AuthenticationError):
            open_envelope(KEY, bytes(altered))
    for plain in (encode_pose(_frame(0)), datagram[:ENVELOPE_OVERHEAD - 1], b""):
        with pytest.raises(AuthenticationError, match="not a v2"):
            open_envelope(KEY, plain)


def test_v2_body_is_only_valid_as_v2():
    assert parse_pose(_body(5), version=2).seq == 5
    with pytest.raises(UnsupportedVersionError):
        parse_pose(_body(5))  # a v2 body on its own is not a v1 datagram
    with pytest.raises(UnsupportedVersionError):
        parse_pose(encode_pose(_frame(5)), version=2)


def test_replay_guard_accepts_each_counter_once_within_the_window():
    now = [1_000_000_000]
    guard = ReplayGuard(max_clock_skew=5.0, clock=lambda: now[0])

    def check(counter: int, session: bytes = SESSION, sent: int | None = None) -> str:
        return guard.check(Envelope(session, counter, now[0] if sent is None else sent, b""))

    assert [check(c) for c in (0, 1, 2)] == ["ok"] * 3
    assert check(2) == "replayed" and check(0) == "replayed"
    assert check(10) == "ok"
    assert check(5) == "ok" and check(5) == "replayed"  # reordered: once
    assert check(10 + REPLAY_WINDOW) == "ok"
    assert check(10) == "replayed"  # exactly REPLAY_WINDOW behind, already seen
    assert check(9 + REPLAY_WINDOW) == "ok"
    assert check(9) == "replayed"  # REPLAY_WINDOW + 1 behind the newest
    assert check(0, session=b"\x02" * 8) == "ok"  # another session has its own counters
    assert check(100, sent=now[0] - 6_000_000) == "stale"
    assert check(100, sent=now[0] + 6_000_000) == "stale"
    assert check(100) == "ok"


def test_replay_guard_forgets_sessions_only_once_their_datagrams_are_stale():
    now = [10_000_000_000]
    guard = ReplayGuard(max_clock_skew=1.0, clock=lambda: now[0])
    sent = now[0]
    assert guard.check(Envelope(SESSION, 0, sent, b"")) == "ok"
    now[0] += 2_000_000
    assert guard.check(Envelope(b"\x03" * 8, 0, now[0], b"")) == "ok"  # purges SESSION
    assert guard.check(Envelope(SESSION, 0, sent, b"")) == "stale"  # still refused


def test_allow_list_networks_hosts_and_errors():
    allow = AllowList(["127.0.0.1", "10.1.0.0/16", "::1", "localhost"])
    assert allow.allows("127.0.0.1") and allow.allows("10.1.200.3") and allow.allows("::1")
    assert allow.allows("::ffff:10.1.0.9")  # IPv4-mapped, as a dual-stack socket reports
    assert not allow.allows("127.0.0.2") and not allow.allows("10.2.0.1")
    assert not allow.allows("not an address")
    for bad in ("10.0.0.0/33", "10.0.0.1/x", "", "no-such-host.invalid"):
        with pytest.raises(ConfigError, match="--allow"):
            AllowList([bad])


def _write_key(path, text: str, mode: int = 0o600):
    path.write_text(text)
    os.chmod(path, mode)
    return path


def test_load_key_formats_and_errors(tmp_path, caplog):
    key = _write_key(tmp_path / "lab.key", KEY.hex() + "\n")
    assert load_key(key) == KEY
    spaced = _write_key(tmp_path / "spaced.key", " ".join(KEY.hex()[i:i + 8]
                                                         for i in range(0, 64, 8)))
    assert load_key(spaced) == KEY
    with pytest.raises(InputFileError, match="cannot read key file"):
        load_key(tmp_path / "missing.key")
    with pytest.raises(InputFileError, match="hexadecimal"):
        load_key(_write_key(tmp_path / "raw.key", "not hex at all"))
    with pytest.raises(InputFileError, match="at least 16 bytes"):
        load_key(_write_key(tmp_path / "short.key", "00" * 15))
    assert not caplog.records
    with caplog.at_level(logging.WARNING):
        load_key(_write_key(tmp_path / "open.key", KEY.hex(), 0o644))
    assert "readable by every user" in caplog.text


def test_sealing_sink_numbers_a_fresh_session():
    sink = InMemorySink()
    first, second = SealingSink(sink, KEY), SealingSink(sink, KEY)
    assert first.session != second.session
    first.send(_body(0))
    first.send(_body(0))  # a resend is a new datagram, with the next counter
    envelopes = [open_envelope(KEY, payload) for _, payload in sink.datagrams]
    assert [e.counter for e in envelopes] == [0, 1]
    assert abs(envelopes[0].sent_us - unix_time_us()) < 5e6


def _send_from(host: str, target: Endpoint, payloads: list[bytes]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, 0))
        for payload in payloads:
            sock.sendto(payload, (target.host, target.port))


def _drain_until(queue: DatagramQueue, receiver: UdpReceiver, received: int) -> list:
    items = []
    deadline = time.monotonic() + 3.0
    while receiver.received < received and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.05)
    items += queue.drain()
    return items


def test_receiver_drops_other_sources_wrong_keys_and_replays():
    policy = ReceivePolicy(allow=AllowList(["127.0.0.1"]), key=KEY)
    queue = DatagramQueue()
    sender = SealingSink(InMemorySink(), KEY)
    good = [sender.seal(_body(seq)) for seq in range(3)]
    with UdpReceiver(Endpoint("127.0.0.1", 0), queue, poll_interval=0.02,
                     policy=policy) as receiver:
        target = receiver.bound
        _send_from("127.0.0.2", target, [good[0]])  # right key, source not allowed
        _send_from("127.0.0.1", target, [
            SealingSink(InMemorySink(), OTHER_KEY).seal(_body(10)),  # wrong key
            encode_pose(_frame(11)),  # plain v1 while a key is required
            seal(KEY, SESSION, 0, unix_time_us() - 3_600_000_000, _body(12)),  # an hour old
            good[1], good[1], good[2], good[1]])  # a replay of good[1], twice
        items = _drain_until(queue, receiver, 8)
    assert [item.payload.seq for item in items] == [1, 2]  # parsed in the receiver thread
    assert policy.counts == {"refused": 1, "unauthenticated": 2, "replayed": 2, "stale": 1}


def test_receiver_with_an_allow_list_only_passes_v1_from_allowed_sources():
    policy = ReceivePolicy(allow=AllowList(["127.0.0.3/32", "127.0.0.4"]))
    queue = DatagramQueue()
    with UdpReceiver(Endpoint("127.0.0.1", 0), queue, poll_interval=0.02,
                     policy=policy) as receiver:
        for seq, host in enumerate(("127.0.0.2", "127.0.0.3", "127.0.0.4", "127.0.0.1")):
            _send_from(host, receiver.bound, [encode_pose(_frame(seq))])
        _send_from("127.0.0.3", receiver.bound, [seal(KEY, SESSION, 0, 0, _body(9))])
        items = _drain_until(queue, receiver, 5)
    assert [parse_pose(item.payload).seq for item in items] == [1, 2]
    assert policy.counts["refused"] == 2 and policy.counts["unauthenticated"] == 1
