"""The Ray backend: one Ray task per clip on an existing cluster (``--ray ADDRESS``).

Ray is an optional extra (``pip install 'cclik-drake[ray]'``). Each task runs
:func:`cclik_drake.batch.worker.retarget_clip` with one CPU; a Ray worker process is
replaced after ``clips_per_worker`` tasks (``max_calls``), so memory stays flat. At most
``2 x cluster CPUs`` tasks are in flight, so the driver never holds more than that many
results (or, with ``--gather``, output files) at once.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

from cclik_drake.batch.worker import failure, one_line_error, retarget_clip
from cclik_drake.exceptions import ConfigError

__all__ = ["import_ray", "ray_task_round_trip", "run_ray"]

_INSTALL_HINT = "install the extra: pip install 'cclik-drake[ray]'"


def import_ray():
    """Import Ray, or raise ConfigError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--ray needs Ray, which is not installed; {_INSTALL_HINT}") \
            from None
    return ray


def _check_reachable(address: str, timeout_s: float = 10.0) -> None:
    """Fail fast on a ``HOST:PORT`` nobody listens on (``ray.init`` retries for minutes)."""
    target = address.removeprefix("ray://")
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit() or not host:
        return  # "auto", "local" or a form Ray resolves itself
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConfigError(f"--ray {address}: cannot connect to the Ray cluster: "
                          f"{exc.strerror or exc}") from None


def _connect(ray, address: str) -> bool:
    """Connect to ``address``; True when this call initialised Ray (so must shut it down)."""
    if ray.is_initialized():
        return False
    _check_reachable(address)
    try:
        ray.init(address=address, log_to_driver=False, logging_level="ERROR",
                 configure_logging=True)
    except Exception as exc:  # noqa: BLE001 - Ray raises ConnectionError, RuntimeError...
        raise ConfigError(f"--ray {address}: cannot connect to the Ray cluster: "
                          f"{one_line_error(exc)}") from None
    return True


def run_ray(jobs: Iterator[dict[str, Any]], *, address: str, clips_per_worker: int,
            on_result: Callable[[dict[str, Any], dict[str, Any]], None],
            on_abort: Callable[[dict[str, Any]], None] | None = None,
            on_connected: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run ``jobs`` as Ray tasks on the cluster at ``address``.

    Args:
        jobs: The clips' jobs (see :func:`~cclik_drake.batch.worker.retarget_clip`).
        address: Ray address (``auto``, ``HOST:PORT``, ``ray://HOST:10001``).
        clips_per_worker: Tasks per Ray worker process before it is replaced.
        on_result: Called with ``(job, result)`` as each task finishes.
        on_abort: Called for each job in flight when the driver is interrupted.
        on_connected: Called with the cluster's CPU count once connected.

    Returns:
        ``{"cpus": ..., "nodes": ..., "connect_s": ...}`` of the cluster used.
    """
    ray = import_ray()
    started = time.perf_counter()
    owned = _connect(ray, address)
    try:
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        nodes = len([n for n in ray.nodes() if n.get("Alive")])
        info = {"cpus": cpus, "nodes": nodes, "connect_s": time.perf_counter() - started}
        if on_connected is not None:
            on_connected(cpus)
        task = ray.remote(num_cpus=1, max_calls=max(1, clips_per_worker),
                          max_retries=1)(retarget_clip)
        limit = 2 * cpus
        in_flight: dict[Any, dict[str, Any]] = {}
        pending = iter(jobs)
        exhausted = False
        try:
            while True:
                while not exhausted and len(in_flight) < limit:
                    job = next(pending, None)
                    if job is None:
                        exhausted = True
                        break
                    in_flight[task.remote(job)] = job
                if not in_flight:
                    break
                ready, _ = ray.wait(list(in_flight), num_returns=1)
                for ref in ready:
                    job = in_flight.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as exc:  # noqa: BLE001 - worker died, node lost...
                        if on_abort is not None:
                            on_abort(job)
                        result = failure(job["key"], f"Ray task failed: {one_line_error(exc)}")
                    on_result(job, result)
        except BaseException:
            for ref, job in in_flight.items():
                ray.cancel(ref, force=True)
                if on_abort is not None:
                    on_abort(job)
            raise
        return info
    finally:
        if owned:
            ray.shutdown()


def ray_task_round_trip(address: str, count: int = 20) -> float:
    """Mean round trip of an empty Ray task on the cluster [s] (scheduling overhead)."""
    ray = import_ray()
    owned = _connect(ray, address)
    try:
        noop = ray.remote(num_cpus=1)(_noop)
        ray.get(noop.remote())  # warm a worker
        started = time.perf_counter()
        for _ in range(count):
            ray.get(noop.remote())
        return (time.perf_counter() - started) / count
    finally:
        if owned:
            ray.shutdown()


def _noop() -> int:
    return 0
