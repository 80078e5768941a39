"""``cclik-drake batch --ray`` on a real local Ray cluster (head on this machine, 2 CPUs).

Skipped when the ``ray`` extra is not installed (``pip install 'cclik-drake[ray]'``;
``make test`` installs it).
"""

from __future__ import annotations

import json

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


def _entries(out):
    data = json.loads((out / "manifest.json").read_text())
    return {e["input"]: e for e in data["clips"]}


def test_ray_gives_the_same_per_clip_results_as_local_workers(cluster, library, tmp_path,
                                                              capsys):
    local, shared, gathered = tmp_path / "local", tmp_path / "ray", tmp_path / "gather"
    assert main(["batch", str(library), "--out", str(local), "--workers", "2", *ARGS]) == 1
    assert main(["batch", str(library), "--out", str(shared), "--ray", cluster, *ARGS]) == 1
    assert main(["batch", str(library), "--out", str(gathered), "--ray", cluster, "--gather",
                 *ARGS]) == 1
    capsys.readouterr()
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
    assert main(["batch", str(library), "--out", str(shared), "--ray", cluster, *ARGS]) == 1
    assert "2 already current, 1 run now" in capsys.readouterr().out


def test_unreachable_cluster_is_a_usage_error(library, tmp_path, capsys):
    code = main(["batch", str(library / CLIPS[0]), "--out", str(tmp_path / "o"),
                 "--ray", "127.0.0.1:1", "--no-progress"])
    assert code == 2
    assert "cannot connect to the Ray cluster" in capsys.readouterr().err
