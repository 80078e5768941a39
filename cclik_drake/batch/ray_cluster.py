"""A throw-away local Ray cluster (head on this machine) for tests and the throughput run.

``python -m cclik_drake.batch.ray_cluster --num-cpus 2 --temp-dir DIR`` starts a Ray head
with ``ray.init``, prints its address on one line and keeps it up until its standard
input closes; then ``ray.shutdown()`` stops every process it started. Unlike
``ray stop`` this never touches another user's Ray processes. :class:`LocalRayCluster`
runs it as a context manager.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["LocalRayCluster"]

_READY = "RAY_ADDRESS="


class LocalRayCluster:
    """``with LocalRayCluster(num_cpus=2) as address: ...`` (address ``HOST:PORT``).

    The environment variables the driver needs to connect (``RAY_AUTH_MODE``) are set
    in ``os.environ`` while the cluster is up, and restored afterwards.
    """

    def __init__(self, num_cpus: int = 2, temp_dir: str | os.PathLike[str] | None = None,
                 timeout_s: float = 120.0) -> None:
        self.num_cpus = num_cpus
        self.temp_dir = temp_dir
        self.timeout_s = timeout_s
        self.address: str | None = None
        self._process: subprocess.Popen | None = None
        self._scratch: tempfile.TemporaryDirectory | None = None
        self._saved_env: dict[str, str | None] = {}

    def __enter__(self) -> str:
        if self.temp_dir is None:
            # Ray's socket paths must stay short (AF_UNIX limit): a short /tmp folder.
            self._scratch = tempfile.TemporaryDirectory(prefix="ray", dir="/tmp")
            self.temp_dir = self._scratch.name
        env = dict(os.environ, **_cluster_env())
        self._process = subprocess.Popen(
            [sys.executable, "-m", "cclik_drake.batch.ray_cluster", "--num-cpus",
             str(self.num_cpus), "--temp-dir", str(self.temp_dir)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            text=True, env=env)
        line = self._process.stdout.readline().strip()
        if not line.startswith(_READY):
            self.__exit__(None, None, None)
            raise RuntimeError(f"the local Ray cluster did not start (got {line!r})")
        self.address = line[len(_READY):]
        for key, value in _cluster_env().items():
            self._saved_env[key] = os.environ.get(key)
            os.environ[key] = value
        _reset_ray_auth_state()
        return self.address

    def __exit__(self, *exc) -> None:
        process = self._process
        if process is not None:
            try:
                process.stdin.close()
                process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
            self._process = None
        for key, value in self._saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        self._saved_env.clear()
        _reset_ray_auth_state()
        if self._scratch is not None:
            self._scratch.cleanup()
            self._scratch = None


def _cluster_env() -> dict[str, str]:
    # Ray >= 2.5x requires a token unless disabled; this head serves one test on one
    # machine, so the token set-up (a file shared by every node) is skipped.
    return {"RAY_AUTH_MODE": "disabled", "RAY_USAGE_STATS_ENABLED": "0"}


def _reset_ray_auth_state() -> None:
    """Make an already imported Ray re-read RAY_AUTH_MODE (it caches the mode)."""
    if "ray" not in sys.modules:
        return
    try:  # Ray's own test clusters do the same after setting the variable
        from ray._private.authentication_test_utils import reset_auth_token_state
    except ImportError:  # older Ray: no token authentication, nothing cached
        return
    reset_auth_token_state()


def _serve(num_cpus: int, temp_dir: str) -> None:
    import ray

    Path(temp_dir).mkdir(parents=True, exist_ok=True)
    ray.init(num_cpus=num_cpus, include_dashboard=False, _temp_dir=str(temp_dir),
             _node_ip_address="127.0.0.1", log_to_driver=False, logging_level="ERROR")
    try:
        address = ray.get_runtime_context().gcs_address
        print(f"{_READY}{address}", flush=True)
        sys.stdin.read()  # until the parent closes our stdin
    finally:
        ray.shutdown()


def main(argv: list[str] | None = None) -> int:
    """Run a head until standard input closes."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-cpus", type=int, default=2)
    parser.add_argument("--temp-dir", required=True)
    args = parser.parse_args(argv)
    _serve(args.num_cpus, args.temp_dir)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
