"""Datagram queue, endpoint parsing and the UDP receiver on loopback."""

from __future__ import annotations

import time

import pytest

from cclik_drake.exceptions import ConfigError
from cclik_drake.online.protocol import PoseFrame, parse_pose
from cclik_drake.online.transport import (
    DatagramQueue,
    Endpoint,
    InMemoryPoseSource,
    ReceivedDatagram,
    UdpReceiver,
    UdpSender,
    parse_endpoint,
)


def test_parse_endpoint():
    assert parse_endpoint("127.0.0.1:9870") == Endpoint("127.0.0.1", 9870)
    assert parse_endpoint("[::1]:80") == Endpoint("::1", 80)
    assert str(Endpoint("::1", 80)) == "[::1]:80"
    assert parse_endpoint("127.0.0.1:0", allow_port_zero=True).port == 0
    for bad in ("127.0.0.1", "127.0.0.1:0", ":80", "host:http", "h:70000"):
        with pytest.raises(ConfigError):
            parse_endpoint(bad)


def test_queue_drains_in_order_and_drops_the_oldest_when_full():
    queue = DatagramQueue(capacity=3)
    for i in range(5):
        queue.put(ReceivedDatagram(bytes([i]), float(i)))
    assert queue.overflowed == 2
    assert [d.payload for d in queue.drain()] == [b"\x02", b"\x03", b"\x04"]
    assert queue.drain() == [] and len(queue) == 0


def test_in_memory_source_encodes_frames():
    source = InMemoryPoseSource()
    source.push(PoseFrame(seq=1, t=0.5, joints={"a": (0.0, 0.0, 1.0)}), 2.0)
    (item,) = source.drain()
    assert item.arrival_time == 2.0 and parse_pose(item.payload).seq == 1


def test_udp_receiver_on_loopback_receives_and_stops_quickly():
    queue = DatagramQueue()
    with UdpReceiver(Endpoint("127.0.0.1", 0), queue, poll_interval=0.02) as receiver:
        assert receiver.bound.host == "127.0.0.1" and receiver.bound.port > 0
        with UdpSender(receiver.bound) as sender:
            for i in range(20):
                sender.send(b"datagram %d" % i)
        items = []
        deadline = time.monotonic() + 2.0
        while len(items) < 20 and time.monotonic() < deadline:
            items += queue.drain()
            time.sleep(0.01)
        started = time.monotonic()
    assert time.monotonic() - started < 1.0
    assert [d.payload for d in items] == [b"datagram %d" % i for i in range(20)]
    assert all(a.arrival_time <= b.arrival_time for a, b in zip(items, items[1:], strict=False))


def test_binding_a_busy_port_is_a_config_error():
    queue = DatagramQueue()
    with UdpReceiver(Endpoint("127.0.0.1", 0), queue) as first:
        with pytest.raises(ConfigError, match="cannot listen"):
            UdpReceiver(first.bound, queue).start()
