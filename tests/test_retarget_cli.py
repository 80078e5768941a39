"""``cclik-drake retarget`` end to end: RUN.npz contents, shared clips, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from cclik_drake.cli import main
from cclik_drake.model import load_robot_model
from cclik_drake.run_record import RunRecord

RUN_KEYS = {"t", "q", "joint_names", "task_names", "x_ref", "x", "pair_names",
            "pair_distance", "step_time_s", "method", "model_path", "motion_path", "params"}

SHARED_CLIPS = [
    "cmu/02_05_punch_strike.bvh",
    "cmu/05_02_dance_expressive_arms_pirouette.bvh",
    "cmu/05_04_dance_folding_arms_bending_back.bvh",
    "cmu/131_01_start_walk_stop_cmu_skeleton.bvh",
    "deepmimic/humanoid3d_dance_a.txt",
    "deepmimic/humanoid3d_punch.txt",
]

GOOD_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 50 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 40 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0
0 90 0 0 0 0 0 0 0
"""


def _bad_bvh_variants() -> dict[str, str]:
    lines = GOOD_BVH.splitlines()
    return {
        "truncated": GOOD_BVH[: GOOD_BVH.index("MOTION") + 20],
        "wrong_channel_count": GOOD_BVH.replace("0 90 0 0 0 0 0 0 0\n0 90",
                                                "0 90 0 0 0 0 0\n0 90", 1),
        "non_numeric": GOOD_BVH.replace("0 90 0 0 0 0 0 0 0\n", "0 ninety 0 0 0 0 0 0 0\n", 1),
        "missing_motion": "\n".join(lines[: lines.index("MOTION")]) + "\n",
        "empty_frames": GOOD_BVH.replace("Frames: 2", "Frames: 0").rsplit("0.0333333", 1)[0]
        + "0.0333333\n",
    }


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("retarget") / "RUN.npz"
    assert main(["retarget", "default", "--out", str(out), "--duration", "1.0",
                 "--no-progress"]) == 0
    return out


def test_run_file_has_exactly_the_interface_keys(default_run):
    with np.load(default_run, allow_pickle=False) as data:
        assert RUN_KEYS <= set(data.files)
        n = data["q"].shape[0]
        nq = data["joint_names"].shape[0]
        nt = data["task_names"].shape[0]
        npairs = data["pair_names"].shape[0]
        assert data["q"].shape == (n, nq) and nq == 14 and nt == 8
        assert data["x"].shape == data["x_ref"].shape == (n, nt, 3)
        assert data["pair_distance"].shape == (n, npairs)
        assert data["step_time_s"].shape == (n,)
        assert str(data["method"]) == "constrained_qp"  # the default method
        assert "|" in str(data["pair_names"][0])
    assert not list(default_run.parent.glob(".*tmp*"))  # no temp file left behind


def test_achieved_positions_recomputed_from_q_match_the_file(default_run):
    record = RunRecord.load(default_run)
    _, robot = load_robot_model()
    assert tuple(record.joint_names) == robot.joint_names
    context = robot.plant.CreateDefaultContext()
    names = [str(n) for n in record.task_names]
    for k in range(0, record.num_frames, 37):
        robot.plant.SetPositions(context, record.q[k])
        np.testing.assert_allclose(robot.descriptor_positions(context, names), record.x[k],
                                   atol=1e-9)


def test_summary_is_printed(tmp_path, capsys):
    out = tmp_path / "r.npz"
    assert main(["retarget", "default", "--out", str(out), "--duration", "0.3",
                 "--method", "clik", "--tasks", "4", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    for word in ("frames", "penetrating", "minimum signed distance", "RMS", "Step time",
                 "real-time factor"):
        assert word in printed
    assert RunRecord.load(out).x.shape[1] == 4


def test_servo_run_records_measured_state(tmp_path):
    out = tmp_path / "servo.npz"
    assert main(["retarget", "default", "--out", str(out), "--duration", "0.5", "--servo",
                 "--no-progress"]) == 0
    with np.load(out, allow_pickle=False) as data:
        assert data["q_measured"].shape == data["q"].shape
        assert data["pair_distance_measured"].shape == data["pair_distance"].shape
        # The servos track the command closely on a slow start.
        assert np.abs(data["q_measured"] - data["q"]).max() < 0.1


@pytest.mark.parametrize("clip", SHARED_CLIPS)
def test_shared_clip_short_slice_runs_end_to_end(clip, shared_motions, tmp_path):
    out = tmp_path / "run.npz"
    assert main(["retarget", str(shared_motions / clip), "--out", str(out), "--start", "0.2",
                 "--end", "0.7", "--no-progress"]) == 0
    record = RunRecord.load(out)
    assert record.num_frames >= 50
    assert np.all(np.isfinite(record.q))
    assert record.pair_distance.min() >= 0.0  # hybrid keeps every checked pair apart
    assert np.all(record.q <= record.q_upper + 1e-9)
    assert np.all(record.q >= record.q_lower - 1e-9)


@pytest.mark.parametrize("variant", sorted(_bad_bvh_variants()))
def test_bad_bvh_is_a_one_line_error_with_exit_code_2(variant, tmp_path, capsys):
    path = tmp_path / f"{variant}.bvh"
    path.write_text(_bad_bvh_variants()[variant])
    out = tmp_path / "out.npz"
    assert main(["retarget", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(path) in err
    assert "Traceback" not in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [path]  # no partial or temp output


def test_missing_motion_file_and_bad_options(tmp_path, capsys):
    out = tmp_path / "out.npz"
    assert main(["retarget", str(tmp_path / "nope.bvh"), "--out", str(out)]) == 2
    assert "nope.bvh" in capsys.readouterr().err
    assert main(["retarget", "default", "--out", str(out), "--start", "3", "--end", "1"]) == 2
    assert "--end" in capsys.readouterr().err
    assert main(["retarget", "default", "--out", str(out), "--feedback"]) == 2
    for flag, value in (("--duration", "nan"), ("--duration", "0"), ("--start", "nan"),
                        ("--end", "inf"), ("--start", "-1")):
        assert main(["retarget", "default", "--out", str(out), flag, value]) == 2
        assert flag in capsys.readouterr().err
    assert not out.exists()


def test_multi_scenario_file_asks_for_scenario_name(tmp_path, capsys):
    scenarios = tmp_path / "two.yaml"
    scenarios.write_text("A:\n  duration: 0.1\nB:\n  duration: 0.2\n")
    out = tmp_path / "out.npz"
    assert main(["retarget", "default", "--out", str(out), "--scenario", str(scenarios)]) == 2
    err = capsys.readouterr().err
    assert "A, B" in err and "--scenario-name NAME" in err and len(err.splitlines()) == 1
    assert main(["retarget", "default", "--out", str(out), "--scenario", str(scenarios),
                 "--scenario-name", "B", "--no-progress"]) == 0
    assert "0.20 s" in capsys.readouterr().out


def test_unknown_rig_asks_for_a_joint_map(tmp_path, capsys):
    """A valid BVH of a rig without a built-in map is a clear error, not a crash."""
    path = tmp_path / "tiny.bvh"
    path.write_text(GOOD_BVH)
    out = tmp_path / "out.npz"
    assert main(["retarget", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "joint" in err.lower() and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_the_console_entry_ends_retarget_without_teardown_and_keeps_its_output(tmp_path):
    """``python -m cclik_drake.cli`` (the console script's run_console): retarget exits
    with its code after its summary reached a piped stdout and its file is whole; a bad
    input still exits 2 with one line."""
    import subprocess
    import sys

    out = tmp_path / "RUN.npz"
    done = subprocess.run([sys.executable, "-m", "cclik_drake.cli", "retarget", "default",
                           "--end", "0.5", "--out", str(out)], capture_output=True,
                          text=True, check=False, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.rstrip().endswith(f"wrote {out}")
    assert RunRecord.load(out).t.size > 50
    bad = subprocess.run([sys.executable, "-m", "cclik_drake.cli", "retarget",
                          str(tmp_path / "missing.bvh"), "--out", str(tmp_path / "B.npz")],
                         capture_output=True, text=True, check=False, timeout=300)
    assert bad.returncode == 2
    assert len(bad.stderr.strip().splitlines()) == 1 and "missing.bvh" in bad.stderr
