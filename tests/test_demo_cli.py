"""Tests of ``cclik-drake demo`` (cclik_drake/cli/demo.py)."""

from __future__ import annotations

import pytest

from cclik_drake import cli
from cclik_drake.cli import demo
from cclik_drake.run_record import RunRecord

PLOTS = ("min_distance.png", "joint_limits.png", "rms_by_method.png",
         "task_deviation_constrained_qp.png", "task_deviation_clik_no_constraints.png")


def test_demo_is_registered():
    args = cli.build_parser().parse_args(["demo"])
    assert args.func is demo.run
    assert args.motion == "default" and args.out == "demo_output"
    assert args.html is None and not args.no_meshcat and not args.no_servo


def test_demo_writes_runs_plots_and_replay(tmp_path, capsys):
    out = tmp_path / "demo"
    assert cli.main(["demo", "--out", str(out), "--duration", "1.5"]) == 0
    printed = capsys.readouterr().out
    assert "Meshcat: http" in printed
    assert "Method 'constrained_qp'" in printed and "Method 'clik'" in printed
    assert str(out / "replay.html") in printed
    for name in ("RUN.npz", "RUN_clik.npz", "replay.html", *PLOTS):
        assert (out / name).is_file(), name
    record = RunRecord.load(out / "RUN.npz")
    assert record.method == "constrained_qp"
    assert record.q_measured is not None and record.q_measured.shape == record.q.shape
    assert record.duration == pytest.approx(1.5, abs=0.01)
    assert RunRecord.load(out / "RUN_clik.npz").method == "clik"
    html = (out / "replay.html").read_text()
    assert html.lstrip().lower().startswith("<!doctype html>")
    assert "set_animation" in html or "base64" in html
    # Opens on the robot: a camera target is exported, and the follow script
    # names a body the animation moves.
    import base64
    import json
    import re

    payloads = [base64.b64decode(c) for c in re.findall(
        r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)]
    assert any(b"set_target" in p for p in payloads)
    follow = json.loads(re.search(r"const follow = (\{.*?\});", html).group(1))
    animation = next(p for p in payloads if b"set_animation" in p)
    assert ("/" + "/".join(follow["path"])).encode() in animation


def test_demo_without_meshcat_or_servo(tmp_path, capsys):
    out = tmp_path / "quick"
    html = tmp_path / "never.html"
    argv = ["demo", "--out", str(out), "--duration", "1.0", "--no-meshcat", "--no-servo",
            "--tasks", "4", "--html", str(html)]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "Meshcat: http" not in printed and "--no-meshcat" in printed
    assert not html.exists() and not (out / "replay.html").exists()
    record = RunRecord.load(out / "RUN.npz")
    assert record.q_measured is None and record.task_names.shape == (4,)
    assert (out / "RUN_clik.npz").is_file() and (out / "min_distance.png").is_file()


def test_demo_custom_html_path_and_method(tmp_path, capsys):
    out = tmp_path / "o"
    html = tmp_path / "elsewhere" / "show.html"
    argv = ["demo", "--out", str(out), "--duration", "0.5", "--no-servo", "--method", "clik",
            "--html", str(html)]
    assert cli.main(argv) == 0
    assert html.is_file() and not (out / "replay.html").exists()
    assert RunRecord.load(out / "RUN.npz").method == "clik"
    assert (out / "RUN_clik.npz").is_file()
    capsys.readouterr()


def test_demo_bad_motion_exits_two_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "never"
    missing = tmp_path / "missing.bvh"
    assert cli.main(["demo", "--out", str(out), "--motion", str(missing)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err.startswith("cclik-drake demo: error:") and "missing.bvh" in err
    assert len(err.splitlines()) == 1
    assert "Meshcat: http" not in captured.out
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_demo_contradicting_servo_flags_exit_two(tmp_path, capsys):
    assert cli.main(["demo", "--out", str(tmp_path / "x"), "--servo", "--no-servo"]) == 2
    assert "--no-servo" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
