"""The scripts in examples/ run (briefly, in a subprocess, as a user would run them)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from cclik_drake.paths import PROJECT_ROOT
from cclik_drake.run_record import RunRecord

EXAMPLES = PROJECT_ROOT / "examples"


def _run(script: str, *args: str, cwd=None) -> str:
    result = subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=cwd,
                            capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 0, f"{script} failed:\n{result.stdout}\n{result.stderr}"
    return result.stdout


def test_build_diagram_by_hand(tmp_path):
    dot = tmp_path / "by_hand.dot"
    out = _run("build_diagram_by_hand.py", "--duration", "0.3", "--graphviz", str(dot))
    assert "servo tracking error RMS" in out
    assert "ConstrainedClik" in dot.read_text()


def test_retarget_bvh(tmp_path, shared_motions):
    run = tmp_path / "RUN.npz"
    clip = shared_motions / "cmu" / "02_05_punch_strike.bvh"
    out = _run("retarget_bvh.py", str(clip), "--out", str(run), "--duration", "0.3")
    assert "Method 'constrained_qp'" in out
    record = RunRecord.load(run)
    assert record.duration == pytest.approx(0.3, abs=0.01)
    assert "02_05_punch_strike" in record.motion_path


def test_retarget_bvh_missing_file_fails_cleanly(tmp_path):
    result = subprocess.run([sys.executable, str(EXAMPLES / "retarget_bvh.py"),
                             str(tmp_path / "missing.bvh"), "--out", str(tmp_path / "r.npz")],
                            capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 2
    assert "missing.bvh" in result.stderr and "Traceback" not in result.stderr


def test_compare_methods(tmp_path):
    out = _run("compare_methods.py", "--duration", "0.3", "--out-dir", str(tmp_path / "plots"))
    for method in ("clik", "weighting", "gradient_projection", "virtual_surface", "hybrid"):
        assert method in out
    assert (tmp_path / "plots" / "rms_by_method.png").is_file()
    assert (tmp_path / "plots" / "min_distance.png").is_file()


def test_add_obstacle():
    out = _run("add_obstacle.py", "--duration", "2.0")
    lines = {line.split(":")[0].strip(): line for line in out.splitlines()}
    assert "clik" in lines and "hybrid" in lines
    # The unconstrained jab goes into the pad; the hybrid method stops short of it.
    clik_cm = float(lines["clik"].split("pad")[1].split("cm")[0])
    hybrid_cm = float(lines["hybrid"].split("pad")[1].split("cm")[0])
    assert clik_cm < 0.0 < hybrid_cm
