"""``cclik-drake batch --ray`` on a real local Ray cluster (head on this machine, 2 CPUs).

Skipped when the ``ray`` extra is not installed (``pip install 'cclik-drake[ray]'``;
``make test`` installs it).

Every ``--ray`` batch runs in a child process, as a user runs it from the shell. A Ray
driver changes its process for good: after ``ray.shutdown()`` and the cluster's stop, Ray's
C++ threads (GCS client, core-worker I/O, gRPC: 10 of them) are still running, and Ray's
own handler has replaced Python's ``faulthandler`` for SIGABRT, so a later abort prints
nothing. In the test process that matched the unexplained silent SIGABRTs of the whole
pytest run, minutes later, in unrelated tests (Ray terminates a process whose GCS client
loses its cluster).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("ray", reason="the ray extra is not installed: "
                                  "pip install 'cclik-drake[ray]'")

from cclik_drake.batch.ray_cluster import LocalRayCluster  # noqa: E402
from cclik_drake.cli import main  # noqa: E402

CLIPS = ("cmu/02_05_punch_strike.bvh", "deepmimic/humanoid3d_punch.txt")
ARGS = ["--end", "0.3", "--export", "motion-npz", "--no-progress"]
NUMBERS = ("status", "sha256", "settings_hash", "outputs", "frames", "duration_s",
           "penetrating_frames", "min_clearance_m", "rms_deviation_m")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Start a 2-CPU head, yield its address, stop it."""
    with LocalRayCluster(num_cpus=2) as address:
        yield address


@pytest.fixture()
def library(tmp_path, shared_motions):
    root = tmp_path / "in"
    for name in (*CLIPS, "deepmimic/humanoid3d_character.txt"):
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).symlink_to(shared_motions / name)
    (root / "cmu" / "corrupt.bvh").write_text("HIERARCHY\n")
    return root


def _batch_in_child(*args: str) -> subprocess.CompletedProcess:
    """``cclik-drake batch ARGS`` in a fresh interpreter, its output captured."""
    return subprocess.run([sys.executable, "-m", "cclik_drake.cli", "batch", *args],
                          capture_output=True, text=True, timeout=600, check=False)


def _entries(out):
    data = json.loads((out / "manifest.json").read_text())
    return {e["input"]: e for e in data["clips"]}


def test_ray_gives_the_same_per_clip_results_as_local_workers(cluster, library, tmp_path,
                                                              capsys):
    local, shared, gathered = tmp_path / "local", tmp_path / "ray", tmp_path / "gather"
    assert main(["batch", str(library), "--out", str(local), "--workers", "2", *ARGS]) == 1
    capsys.readouterr()
    for out, extra in ((shared, ()), (gathered, ("--gather",))):
        run = _batch_in_child(str(library), "--out", str(out), "--ray", cluster, *extra, *ARGS)
        assert run.returncode == 1, run.stderr[-2000:]  # one corrupt clip
    expected = _entries(local)
    assert expected["cmu/corrupt.bvh"]["status"] == "failed"
    for out in (shared, gathered):
        entries = _entries(out)
        assert sorted(entries) == sorted(expected)
        for key, entry in entries.items():
            assert {k: entry[k] for k in NUMBERS} == {k: expected[key][k] for k in NUMBERS}
            if entry["status"] == "failed":
                # The error names the user's file, not a copy in a task's scratch folder.
                assert entry["error"] == expected[key]["error"]
                continue
            for name in entry["outputs"]:
                a, b = np.load(local / name), np.load(out / name)
                for field in ("q", "x", "pair_distance", "root_pos", "root_rot", "dof_pos"):
                    if field in a.files:
                        np.testing.assert_array_equal(a[field], b[field])
    # Resume works through Ray too: nothing but the failed clip is run again.
    run = _batch_in_child(str(library), "--out", str(shared), "--ray", cluster, *ARGS)
    assert run.returncode == 1 and "2 already current, 1 run now" in run.stdout, run.stderr


def test_unreachable_cluster_is_a_usage_error(library, tmp_path, capsys):
    code = main(["batch", str(library / CLIPS[0]), "--out", str(tmp_path / "o"),
                 "--ray", "127.0.0.1:1", "--no-progress"])
    assert code == 2
    assert "cannot connect to the Ray cluster" in capsys.readouterr().err
