"""The local backend: a pool of spawned worker processes, one clip at a time each.

Hand-rolled on ``multiprocessing`` pipes rather than ``Pool``/``ProcessPoolExecutor``
because a batch must know exactly which clip a dead worker was running (``Pool`` loses
that task and hangs; the executor fails every pending future). Each worker is replaced
after ``clips_per_worker`` clips, so memory stays flat over thousands of clips.
"""

from __future__ import annotations

import multiprocessing
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Any

from cclik_drake.batch.worker import failure, retarget_clip

__all__ = ["run_local"]

_JOIN_TIMEOUT_S = 5.0


def _terminate(signum, frame) -> None:
    # SIGTERM from the driver: unwind so that atomic writes remove their temporaries.
    raise SystemExit(128 + signum)


def _worker_main(conn) -> None:
    """Worker loop: receive a job, send its result; ``None`` ends the worker."""
    # Ctrl-C reaches the whole process group: the driver alone decides (it terminates us).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _terminate)
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        conn.send(retarget_clip(job))


@dataclass
class _Worker:
    process: Any
    conn: Any
    job: dict[str, Any] | None = None
    done: int = 0


def _start(context) -> _Worker:
    parent, child = context.Pipe()
    process = context.Process(target=_worker_main, args=(child,), daemon=True,
                              name="cclik-batch-worker")
    # Ctrl-C reaches the whole process group, also a worker that is still starting (its
    # imports take a second or more), before _worker_main can ignore it. A process that
    # starts with SIGINT ignored keeps it ignored (exec keeps SIG_IGN, and Python then
    # installs no KeyboardInterrupt handler), so it is ignored while the worker starts;
    # it is blocked meanwhile, so that a Ctrl-C of that moment stays pending for the
    # driver instead of being lost. (signal.signal works in the main thread only.)
    main = threading.current_thread() is threading.main_thread()
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        process.start()
    finally:
        if main:
            signal.signal(signal.SIGINT,
                          signal.default_int_handler if previous is None else previous)
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    child.close()
    return _Worker(process=process, conn=parent)


def _stop(worker: _Worker, *, force: bool) -> None:
    if not force:
        try:
            worker.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        worker.process.join(_JOIN_TIMEOUT_S)
    if worker.process.is_alive():
        worker.process.terminate()
        worker.process.join(_JOIN_TIMEOUT_S)
    if worker.process.is_alive():
        worker.process.kill()
        worker.process.join()
    worker.conn.close()


def run_local(jobs: Iterator[dict[str, Any]], *, workers: int, clips_per_worker: int,
              on_result: Callable[[dict[str, Any], dict[str, Any]], None],
              on_abort: Callable[[dict[str, Any]], None] | None = None) -> None:
    """Run ``jobs`` on ``workers`` processes; call ``on_result(job, result)`` for each.

    A worker that dies (killed, crashed) yields a ``failed`` result for its clip and is
    replaced. On ``KeyboardInterrupt`` (or any exception of the driver) every worker is
    terminated, ``on_abort(job)`` is called for each clip that was running (to sweep its
    temporaries), and the exception propagates.
    """
    context = multiprocessing.get_context("spawn")
    pool: list[_Worker] = []
    pending = iter(jobs)
    exhausted = False
    try:
        while True:
            for worker in [w for w in pool if w.job is None and not w.process.is_alive()]:
                pool.remove(worker)  # exited after sending its last result
                _stop(worker, force=True)
            while not exhausted:
                idle = [w for w in pool if w.job is None]
                if not idle and len(pool) < workers:
                    pool.append(_start(context))
                    continue
                if not idle:
                    break
                job = next(pending, None)
                if job is None:
                    exhausted = True
                    break
                idle[0].job = job
                idle[0].conn.send(job)
            busy = [w for w in pool if w.job is not None]
            if not busy:
                break
            ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
            for worker in busy:
                if worker.conn not in ready and worker.process.sentinel not in ready:
                    continue
                job = worker.job
                result = None
                if worker.conn.poll():
                    try:
                        result = worker.conn.recv()
                    except (EOFError, OSError):
                        result = None
                if result is None:
                    if worker.process.is_alive() and worker.conn not in ready:
                        continue
                    worker.process.join(_JOIN_TIMEOUT_S)
                    code = worker.process.exitcode
                    pool.remove(worker)
                    _stop(worker, force=True)
                    if on_abort is not None:
                        on_abort(job)
                    on_result(job, failure(job["key"], "the worker process died "
                                                       f"(exit code {code}) on this clip"))
                    continue
                worker.job = None
                worker.done += 1
                on_result(job, result)
                if worker.done >= clips_per_worker:
                    pool.remove(worker)
                    _stop(worker, force=False)
    except BaseException:
        running = [w.job for w in pool if w.job is not None]
        for worker in pool:
            _stop(worker, force=True)
        pool.clear()
        if on_abort is not None:
            for job in running:
                on_abort(job)
        raise
    finally:
        for worker in pool:
            _stop(worker, force=False)
        sys.stderr.flush()
