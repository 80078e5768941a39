"""Latency and real-time benchmark of ``cclik-drake stream`` on loopback.

Run::

    python -m cclik_drake.online.latency_bench --out benchmarks

It starts ``cclik-drake stream`` in a subprocess (``--listen 127.0.0.1:0``), plays the
embedded default motion into it for ``--duration`` seconds from this process (60 Hz,
looped), receives the command datagrams in a thread, and writes
``OUT/online_latency.json`` and ``OUT/online_latency.md``:

* **end-to-end latency**: for every pose frame reflected in a command, the time from its
  ``sendto`` here to the receipt here of the first command whose ``t_frame`` is that
  frame (both on this process's monotonic clock): UDP out, the receiver thread, the
  queue, the controller step and UDP back;
* **in-controller latency**: arrival (receiver thread) to the send of that command, as
  measured inside the streamer;
* **step time** of the controller (``ConstrainedClik`` counters) and its share of the
  controller period (5 ms at 200 Hz);
* **real-time factor** (controller time / wall time) and the command rate.

The reference filter's own delay (``2ζ/ω``, 37.5 ms at 6 Hz) comes on top of these
transport figures; it is reported separately.

:class:`CommandCollector` and :class:`StreamProcess` are reused by the end-to-end tests.
"""

import argparse
import json
import logging
import math
import os
import platform
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cclik_drake.core.methods import DEFAULT_METHOD
from cclik_drake.exceptions import ConfigError
from cclik_drake.online.protocol import CommandMessage, MalformedDatagramError, parse_command
from cclik_drake.online.transport import Endpoint, wall_clock

__all__ = ["CommandCollector", "StreamProcess", "end_to_end_latencies", "main", "run_bench"]

_log = logging.getLogger(__name__)

_READY = re.compile(r"listening on udp://(\S+):(\d+)")


class CommandCollector:
    """Receive command datagrams on a loopback port in a thread, with arrival times.

    Args:
        host: Address to bind (default loopback).
        max_messages: Stop keeping messages after this many (bounded memory).
    """

    def __init__(self, host: str = "127.0.0.1", max_messages: int = 1_000_000) -> None:
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # A large buffer: a briefly starved collector thread must not lose commands.
        self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self._socket.bind((host, 0))
        self._socket.settimeout(0.05)
        self._stop = threading.Event()
        self._max = int(max_messages)
        self.messages: list[tuple[float, CommandMessage]] = []
        self.malformed = 0
        self._thread = threading.Thread(target=self._run, name="command-collector",
                                        daemon=True)

    @property
    def endpoint(self) -> Endpoint:
        """The bound loopback endpoint."""
        host, port = self._socket.getsockname()[:2]
        return Endpoint(host, port)

    def start(self) -> "CommandCollector":
        """Start receiving."""
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                payload, _ = self._socket.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                break
            now = wall_clock()
            try:
                message = parse_command(payload)
            except MalformedDatagramError:
                self.malformed += 1
                continue
            if len(self.messages) < self._max:
                self.messages.append((now, message))

    def stop(self) -> None:
        """Stop the thread and close the socket."""
        self._stop.set()
        self._thread.join(2.0)
        self._socket.close()

    def __enter__(self) -> "CommandCollector":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class StreamProcess:
    """``cclik-drake stream`` in a subprocess, listening on a free loopback port.

    Args:
        args: Extra command-line arguments (e.g. ``["--send", "127.0.0.1:5000"]``).
        ready_timeout: Longest wait for the "listening on" line [s].
    """

    def __init__(self, args: Sequence[str], *, ready_timeout: float = 90.0) -> None:
        command = [sys.executable, "-m", "cclik_drake.cli", "stream",
                   "--listen", "127.0.0.1:0", *args]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, env=env)
        self.stderr_lines: list[str] = []
        self._stdout_lines: list[str] = []
        self._ready = threading.Event()
        self.endpoint: Endpoint | None = None
        # One reader per pipe, so that neither can fill up and block the process.
        self._readers = [threading.Thread(target=self._read_stderr, daemon=True),
                         threading.Thread(target=self._read_stdout, daemon=True)]
        for reader in self._readers:
            reader.start()
        deadline = time.monotonic() + ready_timeout
        while not self._ready.wait(0.1):
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.kill()
                raise ConfigError("cclik-drake stream did not start: "
                                  + "".join(self.stderr_lines[-20:]))

    @property
    def stdout(self) -> str:
        """Everything the process wrote to stdout so far."""
        return "".join(self._stdout_lines)

    def _read_stderr(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.stderr_lines.append(line)
            match = _READY.search(line)
            if match and not self._ready.is_set():
                self.endpoint = Endpoint(match.group(1), int(match.group(2)))
                self._ready.set()

    def _read_stdout(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self._stdout_lines.append(line)

    def wait(self, timeout: float) -> int:
        """Wait for the process to exit; returns its exit code.

        Raises:
            subprocess.TimeoutExpired: It did not exit in time (it is then killed).
        """
        try:
            self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        for reader in self._readers:
            reader.join(5.0)
        return self.process.returncode

    def kill(self) -> None:
        """Kill the process (this one only) if it still runs, and reap it."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=10)
        for reader in self._readers:
            reader.join(5.0)
        for pipe in (self.process.stdout, self.process.stderr):
            if pipe is not None:
                pipe.close()


def end_to_end_latencies(send_times: dict[float, float],
                         messages: Sequence[tuple[float, CommandMessage]]) -> np.ndarray:
    """Send-to-receipt latency [s] of each frame, at the first command reflecting it."""
    seen: set[float] = set()
    out = []
    for received_at, message in messages:
        t_frame = message.t_frame
        if t_frame is None or t_frame in seen:
            continue
        seen.add(t_frame)
        sent_at = send_times.get(t_frame)
        if sent_at is not None:
            out.append(received_at - sent_at)
    return np.array(out, dtype=float)


def _percentiles(values: np.ndarray, scale: float = 1e3) -> dict:
    if values.size == 0:
        return {"count": 0}
    return {"count": int(values.size), "median": float(np.median(values) * scale),
            "p90": float(np.percentile(values, 90) * scale),
            "p99": float(np.percentile(values, 99) * scale),
            "max": float(values.max() * scale)}


def run_bench(*, duration: float = 20.0, method: str = DEFAULT_METHOD, send_rate: float = 60.0,
              extra_args: Sequence[str] = (),
              command: str = "python -m cclik_drake.online.latency_bench") -> dict:
    """Run the benchmark once; returns the results as a JSON-ready dict."""
    from cclik_drake.motion.default_motion import default_motion_clip
    from cclik_drake.online.sender import play_clip
    from cclik_drake.online.transport import UdpSender

    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"duration must be > 0 [s], got {duration}")
    tail = 1.0  # [s] the streamer runs on after the last frame
    load_before = os.getloadavg()[0]
    summary_path = Path(os.environ.get("TMPDIR", "/tmp")) / f"cclik_bench_{os.getpid()}.json"
    with CommandCollector() as collector:
        process = StreamProcess(["--send", str(collector.endpoint), "--method", method,
                                 "--duration", f"{duration + tail + 1.0:g}",
                                 "--summary", str(summary_path), *extra_args])
        try:
            with UdpSender(process.endpoint) as sink:
                report = play_clip(default_motion_clip(), sink, rate=send_rate, loop=True,
                                   duration=duration)
            code = process.wait(timeout=duration + 60.0)
        finally:
            process.kill()
        time.sleep(0.1)  # the last datagrams in flight
    if code != 0:
        raise ConfigError(f"cclik-drake stream exited with {code}: "
                          + "".join(process.stderr_lines[-20:]))
    summary = json.loads(summary_path.read_text())
    summary_path.unlink(missing_ok=True)
    messages = collector.messages
    e2e = end_to_end_latencies(report.send_times, messages)
    seqs = np.array([m.seq for _, m in messages])
    receipt = np.array([t for t, _ in messages])
    step = summary["step_time_ms"]
    budget = step["budget"]
    from importlib.metadata import PackageNotFoundError, version

    try:
        drake_version = version("drake")
    except PackageNotFoundError:
        drake_version = "unknown"
    return {
        "command": command,
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "processor": platform.processor() or "unknown",
                    "drake": drake_version,
                    "load_average_1min": {"before": load_before,
                                          "after": os.getloadavg()[0]}},
        "setup": {"motion": "default (embedded synthetic, looped)", "duration_s": duration,
                  "pose_rate_hz": send_rate, "method": method, "controller_rate_hz":
                  1e3 / budget, "transport": "UDP loopback 127.0.0.1, separate processes",
                  "extra_args": list(extra_args)},
        "frames_sent": report.sent.get("frame", 0),
        "end_to_end_latency_ms": _percentiles(e2e),
        "in_controller_latency_ms": summary["latency_ms"],
        "step_time_ms": step,
        "step_budget_use": {"median": step["median"] / budget, "p99": step["p99"] / budget},
        "realtime_factor": summary["realtime_factor"],
        "sim_time_s": summary["sim_time_s"], "wall_time_s": summary["wall_time_s"],
        "commands_received": len(messages),
        "commands_expected": int(round(summary["sim_time_s"] * 1e3 / budget)),
        "command_seq_gaps": int(np.sum(np.diff(seqs) != 1)) if seqs.size > 1 else 0,
        "command_receipt_rate_hz": (float((len(receipt) - 1) / (receipt[-1] - receipt[0]))
                                    if receipt.size > 1 else 0.0),
        "streamer": {"frames": summary["frames"], "queue_overflow": summary["queue_overflow"],
                     "lowest_min_distance_mm": summary["lowest_min_distance_mm"]},
        "filter_delay_ms": 1e3 * 2 * 0.7071067811865476 / (2 * math.pi * 6.0),
    }


def _markdown(result: dict) -> str:
    e2e = result["end_to_end_latency_ms"]
    inner = result["in_controller_latency_ms"]
    step = result["step_time_ms"]
    use = result["step_budget_use"]
    setup = result["setup"]
    machine = result["machine"]

    def f(x, digits=1):
        return "-" if x is None else f"{x:.{digits}f}"

    return "\n".join([
        "# Online retargeting: latency and real-time factor",
        "",
        f"Produced by `{result['command']}` on {result['date']}.",
        "",
        f"Setup: `cclik-drake stream` (method `{setup['method']}`, 8 tasks, "
        f"{setup['controller_rate_hz']:.0f} Hz, servo plant simulated) in one process; "
        f"the embedded default motion sent at {setup['pose_rate_hz']:.0f} Hz for "
        f"{setup['duration_s']:.0f} s from another, over {setup['transport']}. "
        f"Machine: {machine['platform']}, {machine['cpus']} CPUs, Python "
        f"{machine['python']}, Drake {machine['drake']}; 1-minute load average "
        f"{machine['load_average_1min']['before']:.2f} before, "
        f"{machine['load_average_1min']['after']:.2f} after (other work on the machine "
        "competes for the CPUs).",
        "",
        "| quantity | median | p99 | max |",
        "|---|---|---|---|",
        f"| end-to-end latency, pose `sendto` -> first command reflecting it received [ms] "
        f"| {f(e2e.get('median'))} | {f(e2e.get('p99'))} | {f(e2e.get('max'))} |",
        f"| in-controller latency, arrival -> command sent [ms] | {f(inner.get('median'))} "
        f"| {f(inner.get('p99'))} | {f(inner.get('max'))} |",
        f"| controller step time [ms] (budget {step['budget']:.1f} ms) | {f(step['median'], 2)} "
        f"| {f(step['p99'], 2)} | {f(step['max'], 2)} |",
        f"| step-time budget use [-] | {use['median']:.2f} | {use['p99']:.2f} | |",
        "",
        f"* Real-time factor (controller time / wall time): **{result['realtime_factor']:.3f}** "
        f"over {result['sim_time_s']:.1f} s.",
        f"* Commands received: {result['commands_received']} of "
        f"{result['commands_expected']} expected "
        f"({result['command_receipt_rate_hz']:.1f} Hz, {result['command_seq_gaps']} seq gaps).",
        f"* Frames reflected: {e2e.get('count', 0)} of {result['frames_sent']} sent (a frame "
        "superseded by a newer one within the same controller period is never reflected).",
        f"* Lowest `min_distance` sent: {result['streamer']['lowest_min_distance_mm']:.1f} mm.",
        f"* Not included above: the causal reference filter's delay, "
        f"{result['filter_delay_ms']:.1f} ms at 6 Hz (2nd-order Butterworth), plus about half "
        "a pose period for the sample hold.",
        "",
        "Raw numbers: `online_latency.json`.",
        "",
    ])


def main(argv: Sequence[str] | None = None) -> int:
    """Command line of the benchmark; writes ``OUT/online_latency.{json,md}``."""
    parser = argparse.ArgumentParser(
        prog="python -m cclik_drake.online.latency_bench",
        description="Measure end-to-end latency and real-time factor of cclik-drake stream "
                    "on loopback.")
    parser.add_argument("--out", default="benchmarks", help="output folder")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds of motion")
    parser.add_argument("--method", default=DEFAULT_METHOD, help="CLIK method")
    parser.add_argument("--send-rate", type=float, default=60.0, help="pose rate [Hz]")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    command = "python -m cclik_drake.online.latency_bench " + " ".join(
        sys.argv[1:] if argv is None else argv)
    result = run_bench(duration=args.duration, method=args.method, send_rate=args.send_rate,
                       command=command.strip())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from cclik_drake.atomic_io import atomic_write_text

    atomic_write_text(out / "online_latency.json", json.dumps(result, indent=2) + "\n")
    atomic_write_text(out / "online_latency.md", _markdown(result))
    e2e = result["end_to_end_latency_ms"]
    print(f"end-to-end latency median {e2e.get('median', math.nan):.2f} ms, "
          f"p99 {e2e.get('p99', math.nan):.2f} ms; real-time factor "
          f"{result['realtime_factor']:.3f}; wrote {out / 'online_latency.md'}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
