"""``cclik-drake batch`` end to end on short slices of real clips (local workers)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cclik_drake.batch.runner import BatchOptions, run_batch
from cclik_drake.cli import main
from cclik_drake.run_record import RunRecord
from cclik_drake.scenario import Scenario

END = ["--end", "0.4"]  # 0.4 s of each clip: ~80 frames
BVH = "cmu/02_05_punch_strike.bvh"
TXT = "deepmimic/humanoid3d_punch.txt"


@pytest.fixture()
def library(tmp_path, shared_motions):
    """Two real clips (links) in a tree, the DeepMimic character, and a corrupt BVH."""
    root = tmp_path / "in"
    for name in (BVH, TXT, "deepmimic/humanoid3d_character.txt"):
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).symlink_to(shared_motions / name)
    (root / "cmu" / "corrupt.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    return root


def _manifest(out):
    return json.loads((out / "manifest.json").read_text())


def _entries(out):
    return {e["input"]: e for e in _manifest(out)["clips"]}


def _no_temporaries(out):
    return [p for p in out.rglob(".*")]


def test_batch_resume_corrupt_file_and_exports(library, tmp_path, capsys):
    out = tmp_path / "lib"
    args = ["batch", str(library), "--out", str(out), *END, "--workers", "2",
            "--export", "csv", "--export", "motion-npz", "--no-progress"]
    assert main(args) == 1  # the corrupt clip failed, the rest finished
    assert "3 clips: 2 done, 1 failed" in capsys.readouterr().out
    entries = _entries(out)
    assert sorted(entries) == sorted(["cmu/corrupt.bvh", BVH, TXT])
    bad = entries["cmu/corrupt.bvh"]
    assert bad["status"] == "failed" and "corrupt.bvh" in bad["error"]
    assert "\n" not in bad["error"] and bad["outputs"] == []
    for key in (BVH, TXT):
        entry = entries[key]
        assert entry["status"] == "done" and entry["frames"] > 70
        assert entry["sha256"] and len(entry["settings_hash"]) == 64
        assert entry["settings"]["end"] == 0.4 and entry["settings"]["method"]
        assert entry["outputs"][0] == key.rsplit(".", 1)[0] + ".npz"  # mirrors the tree
        record = RunRecord.load(out / entry["outputs"][0])
        assert record.num_frames == entry["frames"]
        assert entry["penetrating_frames"] == int(np.sum(np.any(record.pair_distance < 0, 1)))
        assert entry["min_clearance_m"] == pytest.approx(float(record.pair_distance.min()))
        dev = np.linalg.norm(record.x - record.x_ref, axis=-1)
        assert entry["rms_deviation_m"] == pytest.approx(float(np.sqrt(np.mean(dev ** 2))))
        assert entry["wall_time_s"] > 0
    summary = (out / "summary.md").read_text()
    assert "2 of 3 clips done, 1 failed" in summary and "`cmu/corrupt.bvh`" in summary
    assert not _no_temporaries(out)

    # Exports: the base pose from the plant against the model's documented chain
    # (world -> x, y, z prismatic -> roll, pitch, yaw, R = Rx Ry Rz; torso at z 0.78).
    record = RunRecord.load(out / "cmu" / "02_05_punch_strike.npz")
    names = list(record.joint_names)
    col = {n: names.index(n) for n in names}
    data = np.load(out / "cmu" / "02_05_punch_strike.motion.npz", allow_pickle=False)
    assert set(data.files) >= {"fps", "root_pos", "root_rot", "dof_pos", "joint_names"}
    assert float(data["fps"]) == pytest.approx(1.0 / np.median(np.diff(record.t)))
    expected_pos = np.column_stack([record.q[:, col["torso_x"]], record.q[:, col["torso_y"]],
                                    0.78 + record.q[:, col["torso_z"]]])
    np.testing.assert_allclose(data["root_pos"], expected_pos, atol=1e-9)
    angles = record.q[:, [col["torso_roll"], col["torso_pitch"], col["torso_yaw"]]]
    expected_rot = Rotation.from_euler("XYZ", angles).as_matrix()  # intrinsic: Rx Ry Rz
    assert str(data["root_rot_order"]) == "xyzw"
    np.testing.assert_allclose(Rotation.from_quat(data["root_rot"]).as_matrix(), expected_rot,
                               atol=1e-9)
    dof = [n for n in names if not n.startswith("torso_")]
    assert list(data["joint_names"]) == dof
    np.testing.assert_array_equal(data["dof_pos"], record.q[:, [col[n] for n in dof]])
    table = np.loadtxt(out / "cmu" / "02_05_punch_strike.csv", delimiter=",", skiprows=1)
    header = (out / "cmu" / "02_05_punch_strike.csv").read_text().splitlines()[0].split(",")
    assert header[8:] == [f"{n}_rad" for n in dof]
    np.testing.assert_allclose(table[:, 0], record.t, atol=1e-9)
    np.testing.assert_allclose(table[:, 1:4], expected_pos, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(table[:, 8:], data["dof_pos"], rtol=1e-8, atol=1e-9)

    # Rerun: the done clips are skipped (only the failed one is retried).
    before = {k: (out / e["outputs"][0]).stat().st_mtime_ns for k, e in entries.items()
              if e["outputs"]}
    assert main(args) == 1
    assert "2 already current, 1 run now" in capsys.readouterr().out
    assert before == {k: (out / _entries(out)[k]["outputs"][0]).stat().st_mtime_ns
                      for k in before}
    # Without the corrupt file: exit 0 and nothing redone.
    (library / "cmu" / "corrupt.bvh").unlink()
    assert main(args) == 0
    assert "2 done, 0 failed, 2 already current, 0 run now" in capsys.readouterr().out
    # Changed settings redo every clip.
    assert main([*args[:-1], "--set", "reference.cutoff_hz=5", "--no-progress"]) == 0
    assert "0 already current, 2 run now" in capsys.readouterr().out


def test_changed_input_is_redone_and_usage_errors(library, tmp_path, capsys):
    out = tmp_path / "one"
    clip = tmp_path / "clip.bvh"
    clip.write_bytes((library / BVH).read_bytes())
    args = ["batch", str(clip), "--out", str(out), *END, "--workers", "1", "--no-progress"]
    assert main(args) == 0
    with clip.open("a") as handle:
        handle.write("\n")
    assert main(args) == 0
    assert "0 already current, 1 run now" in capsys.readouterr().out
    assert main(["batch", str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert main(["batch", str(clip), "--out", str(out), "--workers", "0"]) == 2
    assert main(["batch", str(clip), "--out", str(out), "--gather"]) == 2
    (out / "manifest.json").write_text("[")
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "no such file or folder" in err and "--workers must be >= 1" in err
    assert "--gather needs --ray" in err and "unreadable manifest" in err


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes (POSIX)")
def test_killed_worker_is_recorded_and_leaves_no_partial_file(library, tmp_path):
    out = tmp_path / "lib"
    fifo = tmp_path / "joint_map.yaml"
    os.mkfifo(fifo)  # the worker blocks reading it until we kill the worker
    out.mkdir()
    stale = out / ".old.npz.abc123.npz"  # left by an earlier killed run
    stale.write_bytes(b"partial")
    partial = out / ".02_05_punch_strike.npz.k9x2_1.npz"
    scenario = Scenario()
    scenario.reference.end = 0.4
    scenario.joint_map = str(fifo)
    options = BatchOptions(inputs=[str(library / BVH)], out=out, scenario=scenario, workers=1)
    result = {}
    thread = threading.Thread(target=lambda: result.update(r=run_batch(options)))
    thread.start()
    import multiprocessing

    deadline = time.monotonic() + 120
    workers = []
    while not workers and time.monotonic() < deadline:
        workers = multiprocessing.active_children()
        time.sleep(0.2)
    assert workers, "no worker process started"
    writer = None
    while writer is None and time.monotonic() < deadline:
        try:  # succeeds once a reader has the pipe open: the worker is blocked in it
            writer = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        except OSError:
            time.sleep(0.2)
    assert writer is not None, "the worker never opened the joint map"
    partial.write_bytes(b"half a file")  # as if the worker had been writing
    os.kill(workers[0].pid, signal.SIGKILL)
    os.close(writer)
    thread.join(120)
    assert not thread.is_alive()
    batch = result["r"]
    assert batch.failed == 1 and batch.done == 0
    entry = _entries(out)["02_05_punch_strike.bvh"]
    assert entry["status"] == "failed" and "worker process died" in entry["error"]
    assert not stale.exists() and not partial.exists()
    assert not _no_temporaries(out)


def test_ctrl_c_keeps_a_valid_manifest_and_no_partial_file(library, tmp_path):
    out = tmp_path / "lib"
    (library / "cmu" / "corrupt.bvh").unlink()
    # Many more clips than the interrupt's latency can finish (a clip of 0.4 s takes well
    # under a second), so that the interrupt lands mid-batch.
    for k in range(20):
        (library / "cmu" / f"copy{k}.bvh").symlink_to(library / BVH)
    # As from a terminal: SIGINT at its default (a test run in the background of a
    # non-interactive shell inherits it ignored, and so would the batch).
    process = subprocess.Popen(
        [sys.executable, "-m", "cclik_drake.cli", "batch", str(library), "--out", str(out),
         *END, "--workers", "1", "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        if (out / "manifest.json").is_file() and _manifest(out)["counts"]["done"] >= 1:
            break
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    data = _manifest(out)
    done = [e for e in data["clips"] if e["status"] == "done"]
    assert 1 <= len(done) < 21  # not all of the 21+ clips
    for entry in done:
        RunRecord.load(out / entry["outputs"][0])  # whole files only
    assert len(list(out.rglob("*.npz"))) == len(done)
    assert not _no_temporaries(out)
    assert "interrupted" in (out / "summary.md").read_text()


def test_a_starting_worker_ignores_ctrl_c():
    """Ctrl-C reaches every process of the group, also a worker still importing: it must
    not die of it (the driver alone decides, and stops its workers)."""
    import multiprocessing

    from cclik_drake.batch.pool import _start, _stop

    worker = _start(multiprocessing.get_context("spawn"))
    deadline = time.monotonic() + 3.0  # the worker's start-up takes about a second
    while time.monotonic() < deadline and worker.process.is_alive():
        os.kill(worker.process.pid, signal.SIGINT)
        time.sleep(0.02)
    assert worker.process.is_alive(), f"worker died, exit code {worker.process.exitcode}"
    _stop(worker, force=False)  # a None job: the worker returns normally
    assert worker.process.exitcode == 0
