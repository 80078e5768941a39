"""Who may move the robot: source allow-lists and HMAC-SHA256 datagram envelopes (v2).

``cclik-drake stream`` on a non-loopback address takes commands from the network, so it
must be told whom to trust (``docs/online_protocol.md``, "Authentication"):

* :class:`AllowList` (``--allow HOST[/PREFIX]``): datagrams from other source addresses
  are dropped.
* A shared key (``--key-file``, :func:`load_key`): every pose datagram is a version-2
  **envelope** (:func:`seal` / :func:`open_envelope`)::

      offset  size  field
      0       4     magic b"CCK2" (protocol version 2)
      4       8     session: random bytes drawn by the sender when it starts
      12      8     counter: uint64 big-endian, +1 per datagram sent in the session
      20      8     sent: int64 big-endian, sender's UNIX time [µs]
      28      n     body: the pose object as JSON (UTF-8), its "v" is 2
      28+n    32    tag: HMAC-SHA256(key, bytes 0 .. 28+n)

  A :class:`ReplayGuard` then drops a (session, counter) seen before, one more than
  :data:`REPLAY_WINDOW` behind the session's newest, or a ``sent`` time more than
  ``max_clock_skew`` away from the receiver's clock.

:class:`ReceivePolicy` combines both and classifies each datagram for the
:class:`~cclik_drake.online.transport.UdpReceiver`. Pure Python (``hmac``, ``hashlib``).
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import logging
import os
import re
import socket
import stat
import struct
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import NamedTuple

from cclik_drake.exceptions import ConfigError, InputFileError
from cclik_drake.online.protocol import (
    MAX_DATAGRAM_BYTES,
    MalformedDatagramError,
    PoseFrame,
    parse_pose,
)

__all__ = [
    "BLOCKED_FIELDS",
    "ENVELOPE_OVERHEAD",
    "ENVELOPE_VERSION",
    "MAGIC",
    "MIN_KEY_BYTES",
    "REPLAY_WINDOW",
    "AllowList",
    "AuthenticationError",
    "Envelope",
    "ReceivePolicy",
    "ReplayGuard",
    "SealingSink",
    "is_loopback",
    "load_key",
    "open_envelope",
    "seal",
    "unix_time_us",
]

_log = logging.getLogger(__name__)

ENVELOPE_VERSION = 2
"""Protocol version of an authenticated datagram (its body's ``"v"``)."""

MAGIC = b"CCK2"
"""First four bytes of a v2 datagram (a v1 datagram starts with ``{``)."""

MIN_KEY_BYTES = 16
"""Shortest accepted shared key [bytes] (128 bits)."""

REPLAY_WINDOW = 64
"""Counters this far behind a session's newest are still accepted once (reordering)."""

_HEADER = struct.Struct(">4s8sQq")  # magic, session, counter, sent [µs]
_TAG_BYTES = hashlib.sha256().digest_size
ENVELOPE_OVERHEAD = _HEADER.size + _TAG_BYTES
"""Bytes a v2 envelope adds to the JSON body (28 header + 32 tag)."""

_MAX_SESSIONS = 1024  # replay state kept for this many sender sessions (LRU)

BLOCKED_FIELDS: tuple[str, ...] = ("refused", "unauthenticated", "replayed", "stale")
"""Counters of datagrams dropped before the controller sees them:

* ``refused``: the source address is not in ``--allow``;
* ``unauthenticated``: not a v2 envelope, or its tag does not verify (wrong key,
  tampered), or a v2 envelope with no key configured;
* ``replayed``: a (session, counter) seen before or too far behind (see :class:`ReplayGuard`);
* ``stale``: its ``sent`` time is more than ``max_clock_skew`` off the receiver's clock.
"""


def unix_time_us() -> int:
    """The current UNIX time [µs] (the clock of the ``sent`` field)."""
    return time.time_ns() // 1000


class AuthenticationError(MalformedDatagramError):
    """A datagram is not a v2 envelope that verifies under the key."""


class Envelope(NamedTuple):
    """A verified v2 envelope.

    Attributes:
        session: The sender's 8 random session bytes.
        counter: Datagram counter within the session.
        sent_us: Sender's UNIX time at sealing [µs].
        body: The JSON pose object (bytes).
    """

    session: bytes
    counter: int
    sent_us: int
    body: bytes


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a shared key file: hexadecimal digits, at least :data:`MIN_KEY_BYTES` bytes.

    Whitespace (e.g. the trailing newline of ``openssl rand -hex 32 > key``) is ignored.
    A key file that anybody on the machine may read is accepted with a warning.

    Raises:
        InputFileError: Unreadable, not hexadecimal, or too short.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
        mode = path.stat().st_mode
    except OSError as error:
        raise InputFileError(path, f"cannot read key file: {error.strerror or error}") from None
    text = re.sub(rb"\s+", b"", data)
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        raise InputFileError(path, "key file must hold the key as hexadecimal digits "
                                   "(e.g. made by `openssl rand -hex 32`)") from None
    if len(key) < MIN_KEY_BYTES:
        raise InputFileError(path, f"key is {len(key)} bytes; at least {MIN_KEY_BYTES} bytes "
                                   f"({2 * MIN_KEY_BYTES} hex digits) are required")
    if os.name == "posix" and mode & stat.S_IROTH:
        _log.warning("key file %s is readable by every user; restrict it with "
                     "`chmod 600 %s`", path, path)
    return key


def _tag(key: bytes, signed: bytes) -> bytes:
    return hmac.new(key, signed, hashlib.sha256).digest()


def seal(key: bytes, session: bytes, counter: int, sent_us: int, body: bytes) -> bytes:
    """The v2 datagram carrying ``body`` (layout in the module docstring).

    Raises:
        ConfigError: Bad session length, counter, or a body too long for one datagram.
    """
    if len(session) != 8:
        raise ConfigError(f"session must be 8 bytes, got {len(session)}")
    if not 0 <= counter < 1 << 64:
        raise ConfigError(f"counter must be a uint64, got {counter}")
    if len(body) + ENVELOPE_OVERHEAD > MAX_DATAGRAM_BYTES:
        raise ConfigError(f"body of {len(body)} bytes does not fit one datagram")
    signed = _HEADER.pack(MAGIC, session, counter, sent_us) + bytes(body)
    return signed + _tag(key, signed)


def open_envelope(key: bytes, datagram: bytes) -> Envelope:
    """Verify a v2 datagram (constant-time tag comparison) and split it.

    Raises:
        AuthenticationError: Not a v2 envelope, or the tag does not verify.
    """
    data = bytes(datagram)
    if len(data) < ENVELOPE_OVERHEAD or data[:4] != MAGIC:
        raise AuthenticationError("not a v2 (authenticated) datagram")
    signed, tag = data[:-_TAG_BYTES], data[-_TAG_BYTES:]
    if not hmac.compare_digest(_tag(key, signed), tag):
        raise AuthenticationError("HMAC tag does not verify (wrong key or altered)")
    _, session, counter, sent_us = _HEADER.unpack_from(signed)
    return Envelope(session, counter, sent_us, signed[_HEADER.size:])


class SealingSink:
    """A datagram sink that seals every payload into a v2 envelope, then forwards it.

    One instance is one session: fresh random session bytes, counter from 0.

    Args:
        sink: Where the sealed datagrams go (anything with ``send(bytes)``).
        key: The shared key.
        clock: UNIX time [µs] for the ``sent`` field.
    """

    def __init__(self, sink, key: bytes, *,
                 clock: Callable[[], int] = unix_time_us) -> None:
        if len(key) < MIN_KEY_BYTES:
            raise ConfigError(f"key must be at least {MIN_KEY_BYTES} bytes")
        self._sink = sink
        self._key = bytes(key)
        self._clock = clock
        self.session = os.urandom(8)
        self.counter = 0

    def seal(self, payload: bytes) -> bytes:
        """The next datagram of this session carrying ``payload``."""
        sealed = seal(self._key, self.session, self.counter, self._clock(), payload)
        self.counter += 1
        return sealed

    def send(self, payload: bytes) -> None:
        """Seal ``payload`` and send it."""
        self._sink.send(self.seal(payload))


class ReplayGuard:
    """Accept each (session, counter) once, within a sliding window, and fresh ``sent``.

    Per session it keeps the newest counter and a :data:`REPLAY_WINDOW`-bit map of
    the counters below it (as IPsec's anti-replay window, RFC 4303 §3.4.3): a counter
    above the newest is accepted and moves the window; one inside the window is
    accepted if not seen yet; anything else is a replay. Sessions are forgotten least
    recently used first beyond 1024, and once their newest ``sent`` time is older than
    ``max_clock_skew`` (their datagrams would then be stale anyway).

    Args:
        max_clock_skew: Largest accepted ``|sent - now|`` [s]; 0 disables the check.
        clock: The receiver's UNIX time [µs].
    """

    def __init__(self, max_clock_skew: float, *,
                 clock: Callable[[], int] = unix_time_us) -> None:
        if not max_clock_skew >= 0:
            raise ConfigError(f"max_clock_skew must be >= 0 s, got {max_clock_skew}")
        self._skew_us = int(round(max_clock_skew * 1e6))
        self._clock = clock
        # session -> [newest counter, bitmap of counters newest-1 .. newest-64, newest sent]
        self._sessions: OrderedDict[bytes, list[int]] = OrderedDict()

    def check(self, envelope: Envelope) -> str:
        """``"ok"`` (and remembered), ``"replayed"`` or ``"stale"``. Verified input only."""
        now = self._clock()
        if self._skew_us and abs(envelope.sent_us - now) > self._skew_us:
            return "stale"
        entry = self._sessions.get(envelope.session)
        counter = envelope.counter
        if entry is None:
            self._forget_old(now)
            self._sessions[envelope.session] = [counter, 0, envelope.sent_us]
            return "ok"
        newest, bitmap, _ = entry
        if counter > newest:
            shift = counter - newest
            bitmap = ((bitmap << shift) | (1 << (shift - 1))) if shift <= REPLAY_WINDOW else 0
            entry[0], entry[1] = counter, bitmap & ((1 << REPLAY_WINDOW) - 1)
        else:
            offset = newest - counter  # 0 is the newest itself
            if offset == 0 or offset > REPLAY_WINDOW or bitmap >> (offset - 1) & 1:
                return "replayed"
            entry[1] = bitmap | (1 << (offset - 1))
        entry[2] = max(entry[2], envelope.sent_us)
        self._sessions.move_to_end(envelope.session)
        return "ok"

    def _forget_old(self, now: int) -> None:
        if self._skew_us:
            for session in [s for s, e in self._sessions.items() if e[2] < now - self._skew_us]:
                del self._sessions[session]
        while len(self._sessions) >= _MAX_SESSIONS:
            self._sessions.popitem(last=False)


def _normalise(address: ipaddress.IPv4Address | ipaddress.IPv6Address):
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        return address.ipv4_mapped
    return address


class AllowList:
    """Source addresses allowed to send: ``HOST[/PREFIX]`` entries.

    ``HOST`` is an IPv4/IPv6 literal (optionally with a prefix length, e.g.
    ``192.168.10.0/24``) or a host name, resolved once here to all its addresses.

    Raises:
        ConfigError: An entry is neither a network nor a resolvable host name.
    """

    def __init__(self, entries: Iterable[str]) -> None:
        self.entries = tuple(str(e).strip() for e in entries)
        networks = []
        for entry in self.entries:
            try:
                networks.append(ipaddress.ip_network(entry, strict=False))
                continue
            except ValueError:
                if "/" in entry or not entry:
                    raise ConfigError(f"--allow {entry!r}: expected HOST or ADDRESS/PREFIX "
                                      "(e.g. 192.168.10.7 or 192.168.10.0/24)") from None
            try:
                infos = socket.getaddrinfo(entry, None, type=socket.SOCK_DGRAM)
            except socket.gaierror as error:
                raise ConfigError(f"--allow {entry!r}: cannot resolve host name: "
                                  f"{error.strerror}") from None
            for info in infos:
                address = _normalise(ipaddress.ip_address(info[4][0].split("%")[0]))
                networks.append(ipaddress.ip_network(address))
        self.networks = tuple(networks)

    def __bool__(self) -> bool:
        return bool(self.networks)

    def allows(self, host: str) -> bool:
        """Whether the source address ``host`` (as ``recvfrom`` gives it) is allowed."""
        try:
            address = _normalise(ipaddress.ip_address(host.split("%")[0]))
        except ValueError:
            return False
        return any(address in network for network in self.networks
                   if network.version == address.version)


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a listen address) resolves to a loopback address only."""
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_DGRAM,
                                   flags=socket.AI_PASSIVE)
    except socket.gaierror as error:
        raise ConfigError(f"cannot resolve {host!r}: {error.strerror}") from None
    return all(_normalise(ipaddress.ip_address(i[4][0].split("%")[0])).is_loopback
               for i in infos)


class ReceivePolicy:
    """What a receiver accepts: sources (``allow``) and/or v2 envelopes under ``key``.

    Without a key, v1 datagrams pass (``StreamConfig.validate`` then requires a
    loopback listen address or ``allow``); a v2 datagram cannot be verified and is
    counted ``unauthenticated``. With a key, only v2 envelopes that verify, are not
    replays and are fresh pass; their body is parsed here (a bad body is passed on as
    raw bytes, which the reference then counts as malformed).

    Args:
        allow: Allowed sources (None or empty: any source).
        key: Shared key (None: no authentication).
        max_clock_skew: See :class:`ReplayGuard` [s].

    Attributes:
        counts: Dropped datagrams per :data:`BLOCKED_FIELDS` entry.
    """

    def __init__(self, *, allow: AllowList | None = None, key: bytes | None = None,
                 max_clock_skew: float = 60.0) -> None:
        self.allow = allow if allow else None
        self.key = bytes(key) if key is not None else None
        if self.key is not None and len(self.key) < MIN_KEY_BYTES:
            raise ConfigError(f"key must be at least {MIN_KEY_BYTES} bytes")
        self._guard = ReplayGuard(max_clock_skew)
        self.counts = dict.fromkeys(BLOCKED_FIELDS, 0)
        self._warned_v2 = False

    @property
    def active(self) -> bool:
        """Whether anything is filtered."""
        return self.allow is not None or self.key is not None

    def screen(self, payload: bytes, source: str) -> bytes | PoseFrame | None:
        """What to queue for a datagram from ``source``, or None (dropped and counted)."""
        if self.allow is not None and not self.allow.allows(source):
            self.counts["refused"] += 1
            return None
        if self.key is None:
            if payload[:4] == MAGIC:
                self.counts["unauthenticated"] += 1
                if not self._warned_v2:
                    self._warned_v2 = True
                    _log.warning("dropping v2 (authenticated) datagrams from %s: this "
                                 "receiver has no --key-file", source)
                return None
            return payload
        try:
            envelope = open_envelope(self.key, payload)
        except AuthenticationError:
            self.counts["unauthenticated"] += 1
            return None
        verdict = self._guard.check(envelope)
        if verdict != "ok":
            self.counts[verdict] += 1
            if verdict == "stale" and self.counts["stale"] == 1:
                _log.warning("dropping datagrams sent %.1f s off this clock (max clock "
                             "skew): synchronise the clocks (NTP)",
                             (envelope.sent_us - unix_time_us()) / 1e6)
            return None
        try:
            return parse_pose(envelope.body, version=ENVELOPE_VERSION)
        except MalformedDatagramError:
            return envelope.body

