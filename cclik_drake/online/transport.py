"""Datagram transport: a thread-safe queue, a background UDP receiver, and UDP/in-memory sinks.

The streaming diagram never touches a socket from a Drake callback except to *send*: a
:class:`UdpReceiver` thread puts every datagram, stamped with its arrival time
(:func:`wall_clock`), into a :class:`DatagramQueue`, and the
:class:`~cclik_drake.online.live_reference_source.LiveReferenceSource` drains that queue
in its periodic update. Tests inject datagrams with :class:`InMemoryPoseSource` instead.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple, Protocol

from cclik_drake.exceptions import ConfigError
from cclik_drake.online.protocol import MAX_DATAGRAM_BYTES, PoseFrame, encode_pose

if TYPE_CHECKING:
    from cclik_drake.online.authentication import ReceivePolicy

__all__ = [
    "DatagramQueue",
    "DatagramSink",
    "Endpoint",
    "InMemoryPoseSource",
    "InMemorySink",
    "ReceivedDatagram",
    "UdpReceiver",
    "UdpSender",
    "parse_endpoint",
    "wall_clock",
]

_log = logging.getLogger(__name__)

wall_clock: Callable[[], float] = time.perf_counter
"""The clock [s] of every arrival and send timestamp (monotonic, process-wide)."""

_DEFAULT_QUEUE_CAPACITY = 4096  # datagrams; ~30 s of 120 Hz input if nobody drains


class ReceivedDatagram(NamedTuple):
    """One datagram as received.

    Attributes:
        payload: The raw bytes, or an already-built :class:`PoseFrame` (in-memory tests).
        arrival_time: :func:`wall_clock` time at which it arrived [s].
    """

    payload: bytes | PoseFrame
    arrival_time: float


class Endpoint(NamedTuple):
    """A UDP host and port."""

    host: str
    port: int

    def __str__(self) -> str:
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"


def parse_endpoint(text: str, *, allow_port_zero: bool = False) -> Endpoint:
    """Parse ``HOST:PORT`` (``[::1]:PORT`` for IPv6 literals).

    Args:
        text: The endpoint.
        allow_port_zero: Accept port 0 (bind: let the OS choose).

    Raises:
        ConfigError: Not ``HOST:PORT`` or the port is out of range.
    """
    text = text.strip()
    if text.startswith("["):
        host, sep, port = text[1:].partition("]:")
    else:
        host, sep, port = text.rpartition(":")
    if not sep or not host or not port:
        raise ConfigError(f"expected HOST:PORT (e.g. 127.0.0.1:9870 or [::1]:9870), got {text!r}")
    try:
        number = int(port)
    except ValueError:
        raise ConfigError(f"port must be an integer, got {port!r} in {text!r}") from None
    low = 0 if allow_port_zero else 1
    if not low <= number <= 65535:
        raise ConfigError(f"port must be in {low}..65535, got {number}")
    return Endpoint(host, number)


def _address(endpoint: Endpoint, *, passive: bool) -> tuple[int, tuple]:
    """(address family, sockaddr) of an endpoint, resolved once."""
    try:
        infos = socket.getaddrinfo(endpoint.host, endpoint.port, type=socket.SOCK_DGRAM,
                                   flags=socket.AI_PASSIVE if passive else 0)
    except socket.gaierror as error:
        raise ConfigError(f"cannot resolve {endpoint}: {error.strerror}") from None
    family, _, _, _, sockaddr = infos[0]
    return family, sockaddr


class DatagramQueue:
    """A bounded, thread-safe FIFO of :class:`ReceivedDatagram` (producer: any thread).

    When full, the *oldest* datagram is discarded (counted in :attr:`overflowed`): a
    stale pose is worth less than a fresh one.

    Args:
        capacity: Largest number of queued datagrams.
    """

    def __init__(self, capacity: int = _DEFAULT_QUEUE_CAPACITY) -> None:
        if capacity < 1:
            raise ConfigError(f"queue capacity must be >= 1, got {capacity}")
        self._items: deque[ReceivedDatagram] = deque()
        self._capacity = int(capacity)
        self._lock = threading.Lock()
        self.overflowed = 0

    def put(self, item: ReceivedDatagram) -> None:
        """Append one datagram (drops the oldest when full)."""
        with self._lock:
            if len(self._items) >= self._capacity:
                self._items.popleft()
                self.overflowed += 1
            self._items.append(item)

    def drain(self) -> list[ReceivedDatagram]:
        """Remove and return every queued datagram, oldest first (never blocks)."""
        with self._lock:
            items = list(self._items)
            self._items.clear()
        return items

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)


class InMemoryPoseSource(DatagramQueue):
    """A :class:`DatagramQueue` fed by the caller: frames or raw bytes, no sockets."""

    def push(self, payload: bytes | PoseFrame, arrival_time: float | None = None, *,
             encode: bool = True) -> None:
        """Queue one datagram.

        Args:
            payload: Raw datagram bytes, or a frame.
            arrival_time: Arrival time [s] (default: now on :func:`wall_clock`).
            encode: Encode a frame to bytes first, so that parsing is exercised too.
        """
        if isinstance(payload, PoseFrame) and encode:
            payload = encode_pose(payload)
        self.put(ReceivedDatagram(payload, wall_clock() if arrival_time is None
                                  else float(arrival_time)))


class UdpReceiver:
    """Background thread: receive datagrams on ``endpoint`` into ``queue``.

    The thread blocks in ``recvfrom`` with a short timeout so that :meth:`stop` returns
    within about ``poll_interval``. Use as a context manager or call :meth:`start` /
    :meth:`stop`. With a ``policy``, each datagram is screened here, in the receiver
    thread: what it drops (wrong source, no valid HMAC, replay) never reaches the queue,
    and is counted in ``policy.counts``.

    Args:
        endpoint: Where to bind (port 0: the OS picks one, see :attr:`bound`).
        queue: Where datagrams go.
        poll_interval: Socket timeout of the receive loop [s].
        receive_buffer_bytes: ``SO_RCVBUF`` request [bytes] (absorbs bursts).
        policy: Source / authentication filter (None: everything is queued).
    """

    def __init__(self, endpoint: Endpoint, queue: DatagramQueue, *,
                 poll_interval: float = 0.05, receive_buffer_bytes: int = 1 << 20,
                 policy: ReceivePolicy | None = None) -> None:
        self._endpoint = endpoint
        self._queue = queue
        self._policy = policy
        self._poll_interval = float(poll_interval)
        self._buffer = int(receive_buffer_bytes)
        self._socket: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.received = 0
        self.errors = 0

    @property
    def bound(self) -> Endpoint:
        """The bound address (after :meth:`start`)."""
        if self._socket is None:
            raise ConfigError("UdpReceiver is not started")
        name = self._socket.getsockname()
        return Endpoint(str(name[0]), int(name[1]))

    def start(self) -> UdpReceiver:
        """Bind the socket and start the thread.

        Raises:
            ConfigError: The address cannot be resolved or bound (e.g. in use).
        """
        family, sockaddr = _address(self._endpoint, passive=True)
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._buffer)
            sock.bind(sockaddr)
        except OSError as error:
            sock.close()
            raise ConfigError(f"cannot listen on {self._endpoint}: "
                              f"{error.strerror or error}") from None
        sock.settimeout(self._poll_interval)
        self._socket = sock
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"udp-receiver-{self.bound}",
                                        daemon=True)
        self._thread.start()
        _log.info("listening for pose datagrams on %s", self.bound)
        return self

    def _run(self) -> None:
        sock = self._socket
        assert sock is not None
        while not self._stop.is_set():
            try:
                payload, source = sock.recvfrom(MAX_DATAGRAM_BYTES + 1)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    break
                self.errors += 1
                time.sleep(self._poll_interval)  # e.g. ICMP errors; do not spin
                continue
            arrival = wall_clock()
            self.received += 1
            if self._policy is not None:
                payload = self._policy.screen(payload, str(source[0]))
                if payload is None:
                    continue
            self._queue.put(ReceivedDatagram(payload, arrival))

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread (waits at most ``timeout`` [s]) and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                _log.warning("UDP receiver thread did not stop within %.1f s", timeout)
            self._thread = None
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def __enter__(self) -> UdpReceiver:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class DatagramSink(Protocol):
    """Anything that takes outgoing datagrams."""

    def send(self, payload: bytes) -> None:
        """Send one datagram (must not block for long, must not raise on network errors)."""


class UdpSender:
    """Send datagrams to one UDP endpoint; network errors are counted, never raised.

    Args:
        endpoint: The destination.
    """

    def __init__(self, endpoint: Endpoint) -> None:
        family, self._sockaddr = _address(endpoint, passive=False)
        self._endpoint = endpoint
        self._socket = socket.socket(family, socket.SOCK_DGRAM)
        self.sent = 0
        self.errors = 0

    @property
    def endpoint(self) -> Endpoint:
        """The destination."""
        return self._endpoint

    def send(self, payload: bytes) -> None:
        """Send one datagram (errors such as ICMP port unreachable are counted)."""
        try:
            self._socket.sendto(payload, self._sockaddr)
            self.sent += 1
        except OSError as error:
            self.errors += 1
            if self.errors in (1, 10, 100, 1000):
                _log.warning("send to %s failed (%d so far): %s", self._endpoint, self.errors,
                             error.strerror or error)

    def close(self) -> None:
        """Close the socket."""
        self._socket.close()

    def __enter__(self) -> UdpSender:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class InMemorySink:
    """A :class:`DatagramSink` that keeps ``(send time, payload)`` in a list (tests).

    Args:
        capacity: Largest number of datagrams kept (the oldest are dropped).
    """

    def __init__(self, capacity: int = 1_000_000) -> None:
        self.datagrams: deque[tuple[float, bytes]] = deque(maxlen=int(capacity))

    def send(self, payload: bytes) -> None:
        """Record one datagram."""
        self.datagrams.append((wall_clock(), bytes(payload)))
