"""Per-robot sections of REPORT.md (cclik_drake.robot_report) and ``bench --report-only``."""

from __future__ import annotations

import json

import pytest

from cclik_drake.benchmark import RESULTS_FORMAT, write_report
from cclik_drake.cli import main
from cclik_drake.robot_report import robot_section, robot_sections

CLIPS = ["cmu/a.bvh", "deepmimic/b.txt"]


def _metrics(rms: float, *, pen: int = 0, limit: int = 0, step: float = 1e-3,
             measured_pen: int | None = None) -> dict:
    metrics = {"frames": 100, "penetrating_frames": pen, "penetrating_percent": float(pen),
               "min_distance_m": 0.01 if pen == 0 else -0.002, "min_distance_pair": "a|b",
               "rms_deviation_m": rms, "rms_deviation_by_task_m": {"waist": rms},
               "joint_limit_violations": limit, "max_limit_violation_rad": 0.01 * limit,
               "joint_speed_violations": 0, "step_time_median_s": step,
               "step_time_p99_s": 2 * step, "measured": None}
    if measured_pen is not None:
        metrics["measured"] = {"penetrating_frames": measured_pen, "penetrating_percent": 0.0,
                               "min_distance_m": 0.009, "min_distance_pair": "a|c"}
    return metrics


def _run(kind: str, clip: str, method: str, tasks: int, metrics: dict) -> dict:
    key = f"{clip}|{method}|{tasks}" + ("|servo" if kind == "servo" else "")
    return {"kind": kind, "key": key, "clip": clip, "method": method, "tasks": tasks,
            "status": "ok", "metrics": metrics, "num_pairs": 232, "mean_near_pairs": 4.0}


def _data(*, servo_pen: int = 0, limit: int = 0) -> dict:
    runs = []
    for clip in CLIPS:
        for tasks in (8, 4):
            runs.append(_run("main", clip, "constrained_qp", tasks,
                             _metrics(0.02, limit=limit, step=2e-3)))
            runs.append(_run("main", clip, "drake_diffik", tasks, _metrics(0.03, pen=1)))
            runs.append(_run("servo", clip, "constrained_qp", tasks,
                             _metrics(0.02, measured_pen=servo_pen)))
    return {"format": RESULTS_FORMAT, "command": "cclik-drake bench --robot unitree_g1",
            "created": "2026-12-19", "default_method": "constrained_qp", "clips": CLIPS,
            "options": {"tasks": [8, 4], "duration": None, "methods": ["constrained_qp",
                                                                       "drake_diffik"],
                        "settings": ["robot=unitree_g1"]},
            "runs": runs}


def test_targets_met_with_their_numbers(tmp_path):
    text = "\n".join(robot_section(_data(), tmp_path / "g1", "robots/g1/REPORT.md"))
    assert "### `unitree_g1`" in text
    assert "0 penetrating frames, commanded and simulated: MET** — commanded 0 frames " \
           "over 4 runs" in text
    assert "`drake_diffik`: 4 frames" in text  # reported next to it
    assert "0 joint-limit violations: MET** — 0 frames" in text
    assert "8 tasks 2.00 cm vs 3.00 cm, at most `drake_diffik`'s on 2 of 2 clips" in text
    assert "`constrained_qp` median step 2.00 ms" in text and "232 pairs checked" in text


@pytest.mark.parametrize("failure, target", [({"servo_pen": 3}, "commanded and simulated"),
                                              ({"limit": 2}, "joint-limit violations")])
def test_a_penetrating_or_limit_frame_is_not_met(tmp_path, failure, target):
    text = "\n".join(robot_section(_data(**failure), tmp_path, "x/REPORT.md"))
    assert f"{target}: NOT MET" in text


def test_a_missing_run_is_not_met(tmp_path):
    data = _data()
    data["runs"] = [r for r in data["runs"] if r["key"] != "cmu/a.bvh|constrained_qp|4|servo"]
    text = "\n".join(robot_section(data, tmp_path, "x/REPORT.md"))
    assert "servo runs 3 of 4" in text and "commanded and simulated: NOT MET" in text


def test_report_includes_each_robot_folder_and_report_only_rewrites_it(tmp_path, capsys):
    assert robot_sections(tmp_path) == []
    for name in ("unitree_g1", "unitree_h1"):
        folder = tmp_path / "robots" / name
        folder.mkdir(parents=True)
        data = _data()
        data["options"]["settings"] = [f"robot={name}"]
        (folder / "results.json").write_text(json.dumps(data))
    main_data = {"format": RESULTS_FORMAT, "clips": [], "runs": [
        {"kind": "main", "key": "k", "status": "failed", "error": "boom"}]}
    (tmp_path / "results.json").write_text(json.dumps(main_data))
    assert main(["bench", "--report-only", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "REPORT.md").read_text()
    assert text.index("### `unitree_g1`") < text.index("### `unitree_h1`")
    assert "[robots/unitree_h1/REPORT.md](robots/unitree_h1/REPORT.md)" in text
    assert text == write_report(main_data, tmp_path)[0].read_text()  # same as the bench's


def test_report_only_without_results_is_a_one_line_error(tmp_path, capsys):
    assert main(["bench", "--report-only", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "results.json" in err and "run the bench" in err
    (tmp_path / "results.json").write_text("{not json")
    assert main(["bench", "--report-only", "--out", str(tmp_path)]) == 2
    assert "unreadable results file" in capsys.readouterr().err
