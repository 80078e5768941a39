"""Wire protocol of online retargeting: JSON pose datagrams in, JSON command datagrams out.

Both directions are UDP, one self-contained JSON object (UTF-8) per datagram, version 1.
A pose datagram may instead be version 2: the same object, with ``"v": 2``, inside an
HMAC-SHA256 envelope (:mod:`cclik_drake.online.authentication`).
The full specification, with examples, is ``docs/online_protocol.md``; in short:

**Pose datagram** (tracker -> ``cclik-drake stream``), one per captured frame::

    {"v": 1, "seq": 812, "t": 13.5333, "units": "m", "up": "z", "rig": "cmu",
     "joints": {"Hips": [0.01, 0.0, 0.98], "Neck": [0.02, 0.0, 1.48], ...}}

* ``v`` (int, required): protocol version, must be :data:`PROTOCOL_VERSION`.
* ``seq`` (int >= 0, required): frame counter of the sender, +1 per captured frame.
* ``t`` (number, required): capture time on the sender's clock [s]. Only differences and
  order matter; frames are ordered by ``t``.
* ``units`` (required): ``"m"``, ``"cm"`` or ``"mm"``.
* ``up`` (required): ``"z"`` (robot convention) or ``"y"`` (mocap convention, converted with
  :data:`Y_UP_TO_Z_UP`: y-up x, y, z become robot y, z, x).
* ``joints`` (object, required, 1-256 entries): joint name -> ``[x, y, z]`` world
  position in ``units``. Joint names are those of a rig with a built-in joint map
  (``cclik_drake.motion.joint_map``), or the eight descriptor names themselves.
* ``rig`` (string, optional): name of the built-in joint map, a hint for the receiver.
* Keys starting with ``x_`` are extensions and ignored; any other key is an error.

**Command datagram** (``cclik-drake stream`` -> robot), one per controller step::

    {"v": 1, "seq": 4000, "t": 20.001, "t_frame": 19.95, "mode": "tracking",
     "joint_names": ["torso_yaw", ...], "q": [...], "qdot": [...], "min_distance": 0.021}

* ``seq``: controller step counter; ``t``: controller time [s] (starts at 0 when streaming
  starts).
* ``t_frame``: ``t`` of the latest pose datagram reflected in ``q`` (``null`` before the
  first one).
* ``joint_names``: present in the first datagram (``seq`` 0) and every
  ``names_every``-th (default 200, once a second at 200 Hz); receivers cache it.
* ``q`` [rad or m], ``qdot`` [rad/s or m/s]: commanded joint positions and velocities,
  ``len(joint_names)`` each, in ``joint_names`` order.
* ``min_distance``: smallest signed distance of the checked collision pairs [m] as
  evaluated by the controller in the step that produced ``q``; ``null`` if unknown.
* ``mode``: the reference state: ``waiting``, ``tracking``, ``resuming`` or ``resting``.

Parsing is strict: any violation (not UTF-8 JSON, duplicate keys, a missing or mistyped
field, a non-finite number, ``NaN``/``Infinity`` literals, an unknown key, a wrong
version) raises :class:`MalformedDatagramError` (or its subclass
:class:`UnsupportedVersionError`); receivers count such datagrams and ignore them.
"""


import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from cclik_drake.exceptions import CclikError, ConfigError

__all__ = [
    "COMMAND_MODES",
    "MAX_DATAGRAM_BYTES",
    "MAX_JOINTS",
    "POSE_VERSIONS",
    "PROTOCOL_VERSION",
    "UNIT_SCALES",
    "UP_AXES",
    "Y_UP_TO_Z_UP",
    "CommandMessage",
    "MalformedDatagramError",
    "PoseFrame",
    "UnsupportedVersionError",
    "encode_command",
    "encode_pose",
    "parse_command",
    "parse_pose",
]

PROTOCOL_VERSION = 1
"""Version of a plain (unauthenticated) datagram's ``v`` field. Version 2 is the same
pose object inside an HMAC envelope (:mod:`cclik_drake.online.authentication`), with
``"v": 2``."""

POSE_VERSIONS: tuple[int, ...] = (1, 2)
"""Versions a pose object may carry (2 only inside a verified envelope)."""

MAX_DATAGRAM_BYTES = 65507
"""Largest UDP payload over IPv4 [bytes]; longer datagrams cannot exist."""

MAX_JOINTS = 256
"""Largest number of joints a pose datagram may carry."""

UNIT_SCALES: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Accepted ``units`` values and their size in metres."""

UP_AXES: tuple[str, ...] = ("z", "y")
"""Accepted ``up`` values."""

COMMAND_MODES: tuple[str, ...] = ("waiting", "tracking", "resuming", "resting")
"""Values of a command datagram's ``mode`` field."""

# Same matrix as cclik_drake.motion.bvh.Y_UP_TO_Z_UP, repeated so that the protocol does
# not import the motion package (which imports pydrake).
Y_UP_TO_Z_UP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""``p_robot = Y_UP_TO_Z_UP @ p_mocap`` for ``"up": "y"`` (a proper rotation)."""
Y_UP_TO_Z_UP.setflags(write=False)

_POSE_REQUIRED = ("v", "seq", "t", "units", "up", "joints")
_POSE_OPTIONAL = ("rig",)
_COMMAND_REQUIRED = ("v", "seq", "t", "t_frame", "q", "qdot", "min_distance")
_COMMAND_OPTIONAL = ("joint_names", "mode")


class MalformedDatagramError(CclikError):
    """A datagram violates the protocol; receivers count it and carry on.

    Attributes:
        reason: What is wrong, one line.
    """

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"malformed datagram: {reason}")


class UnsupportedVersionError(MalformedDatagramError):
    """A well-formed datagram of a protocol version this receiver does not speak."""


@dataclass(frozen=True, eq=False)  # array-like fields: compare explicitly in tests
class PoseFrame:
    """One captured human pose, as carried by a pose datagram.

    Attributes:
        seq: Sender frame counter (>= 0).
        t: Capture time on the sender's clock [s].
        joints: Joint name -> (x, y, z) position in ``units``, ``up`` convention.
        units: ``"m"``, ``"cm"`` or ``"mm"``.
        up: ``"z"`` or ``"y"``.
        rig: Built-in joint map name hint, or None.
    """

    seq: int
    t: float
    joints: Mapping[str, tuple[float, float, float]]
    units: str = "m"
    up: str = "z"
    rig: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.seq, bool) or not isinstance(self.seq, int) or self.seq < 0:
            raise MalformedDatagramError(f"seq must be an integer >= 0, got {self.seq!r}")
        t = _finite(self.t, "t")
        if self.units not in UNIT_SCALES:
            raise MalformedDatagramError(
                f"units must be one of {sorted(UNIT_SCALES)}, got {self.units!r}")
        if self.up not in UP_AXES:
            raise MalformedDatagramError(f"up must be one of {list(UP_AXES)}, got {self.up!r}")
        if self.rig is not None and (not isinstance(self.rig, str) or not self.rig):
            raise MalformedDatagramError(f"rig must be a non-empty string, got {self.rig!r}")
        if not isinstance(self.joints, Mapping):
            raise MalformedDatagramError("joints must be an object {name: [x, y, z]}")
        if not 1 <= len(self.joints) <= MAX_JOINTS:
            raise MalformedDatagramError(
                f"joints must hold 1 to {MAX_JOINTS} entries, got {len(self.joints)}")
        joints = {}
        for name, value in self.joints.items():
            if not isinstance(name, str) or not name:
                raise MalformedDatagramError(f"joint names must be non-empty strings: {name!r}")
            if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
                raise MalformedDatagramError(f"joint {name!r} must be [x, y, z]")
            if len(value) != 3:
                raise MalformedDatagramError(
                    f"joint {name!r} must have 3 coordinates, got {len(value)}")
            joints[name] = tuple(_finite(c, f"joint {name!r}") for c in value)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "joints", joints)

    def positions_m_z_up(self) -> dict[str, np.ndarray]:
        """Joint name -> (3,) position in the robot convention: metres, z up."""
        scale = UNIT_SCALES[self.units]
        rotation = Y_UP_TO_Z_UP if self.up == "y" else None
        out = {}
        for name, value in self.joints.items():
            p = scale * np.asarray(value, dtype=np.float64)
            out[name] = rotation @ p if rotation is not None else p
        return out


@dataclass(frozen=True, eq=False)
class CommandMessage:
    """One controller step's joint command, as carried by a command datagram.

    Attributes:
        seq: Controller step counter (>= 0).
        t: Controller time [s].
        t_frame: ``t`` of the latest pose reflected in ``q`` [s], or None before any.
        q: Commanded joint positions [rad or m].
        qdot: Commanded joint velocities [rad/s or m/s].
        min_distance: Smallest checked-pair signed distance [m], or None if unknown.
        joint_names: Names of the joints in ``q`` order, or None (cached by receivers).
        mode: Reference state, one of :data:`COMMAND_MODES`, or None.
    """

    seq: int
    t: float
    t_frame: float | None
    q: tuple[float, ...]
    qdot: tuple[float, ...]
    min_distance: float | None = None
    joint_names: tuple[str, ...] | None = None
    mode: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.seq, bool) or not isinstance(self.seq, int) or self.seq < 0:
            raise MalformedDatagramError(f"seq must be an integer >= 0, got {self.seq!r}")
        object.__setattr__(self, "t", _finite(self.t, "t"))
        if self.t_frame is not None:
            object.__setattr__(self, "t_frame", _finite(self.t_frame, "t_frame"))
        q = _finite_list(self.q, "q")
        qdot = _finite_list(self.qdot, "qdot")
        if len(q) != len(qdot):
            raise MalformedDatagramError(f"q has {len(q)} entries but qdot {len(qdot)}")
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "qdot", qdot)
        if self.min_distance is not None:
            object.__setattr__(self, "min_distance",
                               _finite(self.min_distance, "min_distance"))
        if self.joint_names is not None:
            names = self.joint_names
            if isinstance(names, str) or not isinstance(names, Sequence) or not all(
                    isinstance(n, str) and n for n in names):
                raise MalformedDatagramError("joint_names must be a list of non-empty strings")
            if len(names) != len(q):
                raise MalformedDatagramError(
                    f"joint_names has {len(names)} entries but q {len(q)}")
            object.__setattr__(self, "joint_names", tuple(names))
        if self.mode is not None and self.mode not in COMMAND_MODES:
            raise MalformedDatagramError(
                f"mode must be one of {list(COMMAND_MODES)}, got {self.mode!r}")


def _finite(value, what: str) -> float:
    """``value`` as a finite float; bools and non-numbers are errors."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise MalformedDatagramError(f"{what} must be a number, got {type(value).__name__}")
    out = float(value)
    if not math.isfinite(out):
        raise MalformedDatagramError(f"{what} must be finite, got {value!r}")
    return out


def _finite_list(values, what: str) -> tuple[float, ...]:
    if isinstance(values, str | bytes) or not isinstance(values, Sequence | np.ndarray):
        raise MalformedDatagramError(f"{what} must be a list of numbers")
    return tuple(_finite(v, f"{what}[{i}]") for i, v in enumerate(values))


def _reject_constant(name: str):
    raise MalformedDatagramError(f"non-finite literal {name} is not allowed")


def _unique_object(pairs: list[tuple[str, object]]) -> dict:
    out = {}
    for key, value in pairs:
        if key in out:
            raise MalformedDatagramError(f"duplicate key {key!r}")
        out[key] = value
    return out


def _load_object(data: bytes | bytearray | memoryview) -> dict:
    """Decode one datagram into a JSON object, strictly."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MalformedDatagramError(f"datagram must be bytes, got {type(data).__name__}")
    if len(data) == 0:
        raise MalformedDatagramError("empty datagram")
    if len(data) > MAX_DATAGRAM_BYTES:
        raise MalformedDatagramError(f"datagram of {len(data)} bytes exceeds "
                                     f"{MAX_DATAGRAM_BYTES}")
    try:
        text = bytes(data).decode("utf-8")
    except UnicodeDecodeError:
        raise MalformedDatagramError("not UTF-8 text") from None
    try:
        document = json.loads(text, parse_constant=_reject_constant,
                              object_pairs_hook=_unique_object)
    except MalformedDatagramError:
        raise
    except (ValueError, RecursionError) as error:
        raise MalformedDatagramError(f"not JSON: {str(error).splitlines()[0]}") from None
    if not isinstance(document, dict):
        raise MalformedDatagramError(f"expected a JSON object, got {type(document).__name__}")
    return document


def _check_keys(document: dict, required: Sequence[str], optional: Sequence[str],
                version: int = PROTOCOL_VERSION) -> None:
    if "v" not in document:
        raise MalformedDatagramError("missing field 'v' (protocol version)")
    if isinstance(document["v"], bool) or not isinstance(document["v"], int):
        raise MalformedDatagramError(f"v must be an integer, got {document['v']!r}")
    if document["v"] != version:
        raise UnsupportedVersionError(
            f"protocol version {document['v']} unsupported here; expected v{version}")
    missing = [k for k in required if k not in document]
    if missing:
        raise MalformedDatagramError(f"missing field(s) {missing}")
    allowed = set(required) | set(optional)
    unknown = sorted(k for k in document if k not in allowed and not k.startswith("x_"))
    if unknown:
        raise MalformedDatagramError(f"unknown field(s) {unknown}; expected "
                                     f"{sorted(allowed)} (extensions start with 'x_')")


def _pose_version(version: int) -> int:
    if version not in POSE_VERSIONS:
        raise ConfigError(f"pose version must be one of {POSE_VERSIONS}, got {version!r}")
    return version


def encode_pose(frame: PoseFrame, *, version: int = PROTOCOL_VERSION) -> bytes:
    """The pose object of ``frame`` (compact JSON, UTF-8) with ``"v": version``.

    Version 1 is a complete datagram; a version-2 object must be sealed
    (:func:`cclik_drake.online.authentication.seal`).
    """
    document = {"v": _pose_version(version), "seq": frame.seq, "t": frame.t,
                "units": frame.units, "up": frame.up}
    if frame.rig is not None:
        document["rig"] = frame.rig
    document["joints"] = {name: list(p) for name, p in frame.joints.items()}
    return json.dumps(document, separators=(",", ":"), allow_nan=False).encode("utf-8")


def parse_pose(data: bytes | bytearray | memoryview, *,
               version: int = PROTOCOL_VERSION) -> PoseFrame:
    """Parse a pose datagram.

    Args:
        data: The UDP payload (v1), or the body of a verified v2 envelope.
        version: The ``v`` it must carry (2 for an envelope's body).

    Returns:
        The frame (positions still in the datagram's units and up convention; see
        :meth:`PoseFrame.positions_m_z_up`).

    Raises:
        MalformedDatagramError: The datagram violates the protocol (the message says how).
        UnsupportedVersionError: Its version is not ``version``.
    """
    document = _load_object(data)
    _check_keys(document, _POSE_REQUIRED, _POSE_OPTIONAL, _pose_version(version))
    if not isinstance(document["joints"], dict):
        raise MalformedDatagramError("joints must be an object {name: [x, y, z]}")
    for key in ("units", "up"):
        if not isinstance(document[key], str):
            raise MalformedDatagramError(f"{key} must be a string")
    return PoseFrame(seq=document["seq"], t=document["t"], joints=document["joints"],
                     units=document["units"], up=document["up"], rig=document.get("rig"))


def encode_command(message: CommandMessage) -> bytes:
    """The command datagram of ``message`` (compact JSON, UTF-8)."""
    document: dict = {"v": PROTOCOL_VERSION, "seq": message.seq, "t": message.t,
                      "t_frame": message.t_frame}
    if message.mode is not None:
        document["mode"] = message.mode
    if message.joint_names is not None:
        document["joint_names"] = list(message.joint_names)
    document["q"] = list(message.q)
    document["qdot"] = list(message.qdot)
    document["min_distance"] = message.min_distance
    return json.dumps(document, separators=(",", ":"), allow_nan=False).encode("utf-8")


def parse_command(data: bytes | bytearray | memoryview) -> CommandMessage:
    """Parse a command datagram.

    Raises:
        MalformedDatagramError: The datagram violates the protocol.
        UnsupportedVersionError: Its version is not :data:`PROTOCOL_VERSION`.
    """
    document = _load_object(data)
    _check_keys(document, _COMMAND_REQUIRED, _COMMAND_OPTIONAL)
    return CommandMessage(seq=document["seq"], t=document["t"], t_frame=document["t_frame"],
                          q=document["q"], qdot=document["qdot"],
                          min_distance=document["min_distance"],
                          joint_names=document.get("joint_names"), mode=document.get("mode"))
