"""Online retargeting: a live human pose stream in, collision-free joint commands out.

The paper's method "is based on time-local information and is targeted to real time
control"; this subpackage runs it live:

* :mod:`~cclik_drake.online.protocol`: the UDP/JSON wire format (``docs/online_protocol.md``).
* :mod:`~cclik_drake.online.transport`: datagram queue, background UDP receiver, senders.
* :mod:`~cclik_drake.online.authentication`: source allow-lists, shared keys, the v2
  HMAC-SHA256 envelope and its replay window (``--allow``, ``--key-file``).
* :mod:`~cclik_drake.online.online_reference`: the causal reference pipeline (filter,
  scaling, frame faults, silence -> rest -> resume), pure numpy.
* :mod:`~cclik_drake.online.streaming`: the live diagram and its real-time loop
  (``cclik-drake stream``).
* :mod:`~cclik_drake.online.sender`: plays a mocap clip as a pose stream, with fault
  injection (``cclik-drake send``).
* :mod:`~cclik_drake.online.latency_bench`: the latency / real-time benchmark.

The Drake systems are :class:`cclik_drake.online.live_reference_source.LiveReferenceSource`
and :class:`cclik_drake.online.command_sender.CommandSender`. Only the protocol and the
transport are imported here; import the other modules explicitly.
"""

from cclik_drake.online.protocol import (
    PROTOCOL_VERSION,
    CommandMessage,
    MalformedDatagramError,
    PoseFrame,
    UnsupportedVersionError,
    encode_command,
    encode_pose,
    parse_command,
    parse_pose,
)
from cclik_drake.online.transport import (
    DatagramQueue,
    Endpoint,
    InMemoryPoseSource,
    InMemorySink,
    ReceivedDatagram,
    UdpReceiver,
    UdpSender,
    parse_endpoint,
)

__all__ = [
    "PROTOCOL_VERSION",
    "CommandMessage",
    "DatagramQueue",
    "Endpoint",
    "InMemoryPoseSource",
    "InMemorySink",
    "MalformedDatagramError",
    "PoseFrame",
    "ReceivedDatagram",
    "UdpReceiver",
    "UdpSender",
    "UnsupportedVersionError",
    "encode_command",
    "encode_pose",
    "parse_command",
    "parse_endpoint",
    "parse_pose",
]
