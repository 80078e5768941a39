"""Batch building blocks without Drake runs: discovery, manifest, quaternion continuity."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cclik_drake.batch.discovery import discover_inputs, output_stems
from cclik_drake.batch.exports import (
    BaseTrajectory,
    continuous_quaternions,
    csv_text,
    motion_npz_arrays,
)
from cclik_drake.batch.manifest import MANIFEST_NAME, Manifest, file_sha256, write_summary
from cclik_drake.batch.worker import sweep_temporaries
from cclik_drake.exceptions import ConfigError


@pytest.fixture()
def tree(tmp_path):
    root = tmp_path / "lib"
    for name in ("cmu/a.bvh", "cmu/deep/b.bvh", "dm/c.txt", "dm/humanoid3d_character.txt",
                 "dm/c.json", "notes.md", ".hidden/d.bvh", "cmu/.e.bvh", "x/a.txt",
                 "x/a.bvh"):
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("x\n")
    return root


def test_folder_is_searched_recursively_and_keys_mirror_the_tree(tree):
    keys = [c.key for c in discover_inputs([str(tree)])]
    assert keys == ["cmu/a.bvh", "cmu/deep/b.bvh", "dm/c.txt", "x/a.bvh", "x/a.txt"]
    stems = output_stems(discover_inputs([str(tree)]))
    assert stems["cmu/a.bvh"] == "cmu/a"
    assert stems["x/a.bvh"] == "x/a.bvh" and stems["x/a.txt"] == "x/a.txt"  # same stem


def test_files_globs_and_the_output_folder(tree):
    clips = discover_inputs([str(tree / "dm" / "c.json"), str(tree / "cmu" / "a.bvh")])
    assert [c.key for c in clips] == ["cmu/a.bvh", "dm/c.json"]  # root: common folder
    assert [c.key for c in discover_inputs([str(tree / "cmu" / "*.bvh")])] == ["a.bvh"]
    assert [c.key for c in discover_inputs([str(tree / "**" / "*.bvh")])] == [
        "cmu/a.bvh", "cmu/deep/b.bvh", "x/a.bvh"]
    keys = [c.key for c in discover_inputs([str(tree)], exclude=tree / "cmu")]
    assert keys == ["dm/c.txt", "x/a.bvh", "x/a.txt"]
    single = discover_inputs([str(tree / "cmu" / "a.bvh")])
    assert single[0].key == "a.bvh" and single[0].path.is_absolute()


def test_bad_inputs_are_usage_errors(tree, tmp_path):
    with pytest.raises(ConfigError, match="no such file or folder"):
        discover_inputs([str(tmp_path / "missing.bvh")])
    with pytest.raises(ConfigError, match="glob matches no motion file"):
        discover_inputs([str(tmp_path / "*.nothing")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="no motion clips"):
        discover_inputs([str(tmp_path / "empty")])


def test_manifest_round_trip_resume_check_and_bad_file(tmp_path):
    clip = tmp_path / "a.bvh"
    clip.write_bytes(b"abc")
    assert file_sha256(clip) == \
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"  # SHA-256 "abc"
    out = tmp_path / "out"
    manifest = Manifest(out, {"command": "c"})
    (out / "a.npz").parent.mkdir(parents=True)
    (out / "a.npz").write_bytes(b"x")
    manifest.update({"input": "a.bvh", "sha256": "h", "settings_hash": "s",
                     "status": "done", "outputs": ["a.npz"], "wall_time_s": float("nan")})
    manifest.update({"input": "b.bvh", "status": "failed", "error": "bad", "outputs": []})
    data = json.loads((out / MANIFEST_NAME).read_text())  # NaN written as null
    assert data["counts"] == {"done": 1, "failed": 1}
    assert [e["input"] for e in data["clips"]] == ["a.bvh", "b.bvh"]
    again = Manifest(out, {})
    again.load()
    assert again.is_current("a.bvh", "h", "s", out)
    assert not again.is_current("a.bvh", "other", "s", out)
    assert not again.is_current("a.bvh", "h", "other", out)
    assert not again.is_current("b.bvh", None, None, out)
    (out / "a.npz").unlink()
    assert not again.is_current("a.bvh", "h", "s", out)  # output gone: redo
    summary = write_summary(again, ["a.bvh", "b.bvh", "c.bvh"], out, command="cmd").read_text()
    assert "1 of 3 clips done, 1 failed, 1 not run" in summary
    assert "- `b.bvh`: bad" in summary
    (out / MANIFEST_NAME).write_text("{not json")
    with pytest.raises(ConfigError, match="unreadable manifest"):
        Manifest(out, {}).load()
    (out / MANIFEST_NAME).write_text(json.dumps({"format": "other"}))
    with pytest.raises(ConfigError, match="not a cclik_drake.batch/1 manifest"):
        Manifest(out, {}).load()


def test_sweep_removes_only_atomic_temporaries(tmp_path):
    keep = [tmp_path / "a.npz", tmp_path / ".profile", tmp_path / ".a.npz.notes"]
    gone = [tmp_path / ".a.npz.k2j_3x.npz", tmp_path / "sub" / ".b.csv.abc123.tmp"]
    for path in keep + gone:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("x")
    assert sorted(sweep_temporaries(tmp_path)) == sorted(gone)
    assert all(p.exists() for p in keep)


def test_continuous_quaternions_remove_sign_flips_only():
    rng = np.random.default_rng(3)
    rotations = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.2, (50, 3)), axis=0))
    quat = rotations.as_quat(scalar_first=True)
    flipped = quat * rng.choice([-1.0, 1.0], size=(50, 1))
    fixed = continuous_quaternions(flipped)
    assert fixed[0, 0] >= 0
    assert np.all(np.sum(fixed[1:] * fixed[:-1], axis=1) >= 0)
    # Same rotations as before.
    np.testing.assert_allclose(Rotation.from_quat(fixed, scalar_first=True).as_matrix(),
                               rotations.as_matrix(), atol=1e-12)


def _base(n: int) -> BaseTrajectory:
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return BaseTrajectory(body="torso", position=np.zeros((n, 3)), quaternion_wxyz=quat,
                          base_joints=("bx",), dof_names=("j1", "j2"),
                          dof_index=np.array([1, 2]), dof_units=("rad", "m"))


def test_motion_npz_and_csv_layout():
    t = np.arange(4) / 50.0
    q = np.arange(12, dtype=float).reshape(4, 3)
    arrays = motion_npz_arrays(t, q, _base(4))
    assert float(arrays["fps"]) == pytest.approx(50.0)
    np.testing.assert_array_equal(arrays["dof_pos"], q[:, 1:])
    np.testing.assert_array_equal(arrays["root_rot"][0], [0, 0, 0, 1])  # xyzw
    assert all(a.dtype != object for a in arrays.values())
    text = csv_text(t, q, _base(4))
    header = text.splitlines()[0].split(",")
    assert header[:8] == ["time_s", "root_x_m", "root_y_m", "root_z_m", "root_qw", "root_qx",
                          "root_qy", "root_qz"]
    assert header[8:] == ["j1_rad", "j2_m"]
    with pytest.raises(ConfigError, match="not uniformly spaced"):
        motion_npz_arrays(np.array([0.0, 0.1, 0.3]), q[:3], _base(3))
