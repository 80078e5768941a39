"""``cclik-drake bench``: tiny benchmarks, failures, resume, interruption, the report."""

from __future__ import annotations

import json
import re

import pytest

from cclik_drake import benchmark
from cclik_drake.benchmark import BenchOptions, discover_clips, run_benchmark, write_report
from cclik_drake.cli import main
from cclik_drake.exceptions import ConfigError
from cclik_drake.metrics import METRIC_KEYS

CLIP = "deepmimic/humanoid3d_punch.txt"  # the shortest shared clip (2.2 s)


@pytest.fixture()
def motions(tmp_path, shared_motions):
    """A motions folder with one real clip (a link), its character file, and a text file."""
    folder = tmp_path / "motions"
    (folder / "deepmimic").mkdir(parents=True)
    for name in ("humanoid3d_punch.txt", "humanoid3d_character.txt"):
        (folder / "deepmimic" / name).symlink_to(shared_motions / "deepmimic" / name)
    (folder / "notes.md").write_text("not a clip\n")
    return folder


def _results(out):
    return json.loads((out / "results.json").read_text())


def test_discover_clips_skips_character_files(motions):
    (motions / "cmu").mkdir()
    (motions / "cmu" / "a.bvh").write_text("HIERARCHY\n")
    found = [p.relative_to(motions).as_posix() for p in discover_clips(motions)]
    assert found == ["cmu/a.bvh", CLIP]
    assert [p.name for p in discover_clips(motions, "*punch*")] == ["humanoid3d_punch.txt"]
    assert [p.name for p in discover_clips(motions, "cmu/*")] == ["a.bvh"]


def test_tiny_bench_writes_results_and_report(motions, tmp_path, capsys):
    out = tmp_path / "bench"
    code = main(["bench", "--motions", str(motions), "--out", str(out), "--workers", "1",
                 "--methods", "hybrid,drake_diffik", "--tasks", "4", "--duration", "0.3",
                 "--no-cost-growth", "--no-progress"])
    assert code == 0
    assert "2 finished" in capsys.readouterr().out
    data = _results(out)
    assert data["format"] == "cclik_drake.bench/1"
    assert {"drake", "numpy", "python"} <= set(data["software"])
    assert data["machine"]["cpu_count"] >= 1
    assert data["command"].startswith("cclik-drake bench")
    runs = data["runs"]
    assert sorted(r["method"] for r in runs) == ["drake_diffik", "hybrid"]
    for run in runs:
        assert run["status"] == "ok", run
        assert run["clip"] == CLIP and run["tasks"] == 4
        assert set(run["metrics"]) == set(METRIC_KEYS)
        m = run["metrics"]
        assert m["duration_s"] == pytest.approx(0.3, abs=0.01)
        assert set(m["rms_deviation_by_task_m"]) == {"waist", "neck", "left_wrist",
                                                     "right_wrist"}
        assert m["step_time_median_s"] > 0 and m["step_time_p99_s"] >= m["step_time_median_s"]
        assert m["penetrating_frames"] == 0
        assert isinstance(run["fallback_steps"], int)
    report = (out / "REPORT.md").read_text()
    assert "```\ncclik-drake bench" in report  # the command at the top
    for heading in ("## Targets", "## Penetration", "## RMS deviation, 4 task descriptors",
                    "## Joint limits, smoothness and timing"):
        assert heading in report
    for image in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report):
        assert (out / image).stat().st_size > 5000
    assert (out / "rms_by_method_4.png").is_file()
    assert not list(out.glob(".*"))  # atomic writes leave no temporary files


def test_failed_run_is_reported_and_resume_skips_done_runs(motions, tmp_path):
    (motions / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    out = tmp_path / "bench"
    options = dict(motions=motions, out=out, workers=1, methods=("clik",), tasks=(4,),
                   duration=0.3, cost_growth=False, progress=False)
    result = run_benchmark(BenchOptions(**options))
    by_clip = {r["clip"]: r for r in _results(out)["runs"]}
    assert by_clip[CLIP]["status"] == "ok"
    assert by_clip["broken.bvh"]["status"] == "failed"
    assert "broken.bvh" in by_clip["broken.bvh"]["error"]
    assert [r["clip"] for r in result.failed] == ["broken.bvh"]
    assert "## Failed runs" in (out / "REPORT.md").read_text()

    # Resume: the finished run is kept as is, the failed one is retried, a new method runs.
    done = by_clip[CLIP]
    options["methods"] = ("clik", "weighting")
    run_benchmark(BenchOptions(**options, resume=True))
    runs = _results(out)["runs"]
    assert len(runs) == 4  # 2 clips x 2 methods
    again = next(r for r in runs if r["key"] == done["key"])
    assert again == done  # not re-run (same wall time, same numbers)
    assert {r["key"] for r in runs if r["status"] == "ok"} == {
        f"{CLIP}|clik|4", f"{CLIP}|weighting|4"}
    assert {r["key"] for r in runs if r["status"] != "ok"} == {
        "broken.bvh|clik|4", "broken.bvh|weighting|4"}  # retried, failed again
    # A different duration cap is a different benchmark: resuming it is refused.
    options["duration"] = 0.2
    with pytest.raises(ConfigError, match="duration"):
        run_benchmark(BenchOptions(**options, resume=True))
    assert len(_results(out)["runs"]) == 4  # untouched


def test_interrupt_keeps_finished_runs(motions, tmp_path, monkeypatch):
    out = tmp_path / "bench"
    writes = []
    real_write = benchmark._write_results

    def write_then_interrupt(path, data):
        real_write(path, data)
        writes.append(len(data["runs"]))
        if len(data["runs"]) == 1 and writes.count(1) == 1:
            raise KeyboardInterrupt  # the first finished run is on disk: press Ctrl-C

    monkeypatch.setattr(benchmark, "_write_results", write_then_interrupt)
    result = run_benchmark(BenchOptions(motions=motions, out=out, workers=1,
                                        methods=("clik", "weighting", "hybrid"), tasks=(4,),
                                        duration=0.3, cost_growth=False, progress=False))
    assert result.interrupted
    data = _results(out)
    assert len(data["runs"]) == 1 and data["runs"][0]["status"] == "ok"
    assert data["interrupted"] is True
    assert "interrupted" in (out / "REPORT.md").read_text()


def test_bad_options_exit_2(tmp_path, capsys):
    assert main(["bench", "--motions", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    assert "motions folder not found" in capsys.readouterr().err
    assert main(["bench", "--motions", str(tmp_path), "--methods", "magic",
                 "--out", str(tmp_path)]) == 2
    assert "unknown method" in capsys.readouterr().err
    assert main(["bench", "--motions", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "no .bvh" in capsys.readouterr().err


def _fake_run(kind, method, x, step, **extra):
    metrics = {key: None for key in METRIC_KEYS}
    metrics.update(step_time_median_s=step, step_time_p99_s=2 * step)
    run = {"kind": kind, "key": f"{kind}|{method}|{x}", "clip": "c.bvh", "method": method,
           "tasks": 8, "status": "ok", "metrics": metrics, "mean_near_pairs": 3.0}
    run.update(extra)
    return run


def test_report_cost_growth_section(tmp_path):
    runs = [_fake_run("cost_pairs", "hybrid", n, 1e-3 + 5e-6 * n, num_pairs=n)
            for n in (33, 57, 81, 129)]
    runs += [_fake_run("cost_tasks", "hybrid", k, 1e-3, num_task_descriptors=k)
             for k in (2, 4, 6, 8)]
    report, figures = write_report({"runs": runs, "clips": []}, tmp_path)
    text = report.read_text()
    assert "## Cost growth" in text
    assert "linear growth, 5.0 µs each" in text
    assert "no clear growth" in text  # flat against the descriptors
    assert [f.name for f in figures] == ["cost_growth.png"]


def test_online_latency_is_included_in_the_report_when_present(tmp_path):
    import json as _json

    from cclik_drake.benchmark import _online_section

    assert _online_section(tmp_path) == []
    (tmp_path / "online_latency.json").write_text(_json.dumps({
        "command": "python -m cclik_drake.online.latency_bench --out X", "date": "d",
        "end_to_end_latency_ms": {"median": 5.9, "p99": 13.6},
        "step_time_ms": {"median": 1.79, "budget": 5.0},
        "setup": {"method": "hybrid", "controller_rate_hz": 200.0},
        "realtime_factor": 1.0}))
    text = "\n".join(_online_section(tmp_path))
    assert "median 5.9 ms" in text and "p99 13.6 ms" in text and "1.000" in text
    (tmp_path / "online_latency.json").write_text("{not json")
    assert _online_section(tmp_path) == []


def test_speed_targets_compare_hybrid_with_drake_diffik_per_clip(tmp_path):
    def run(clip, method, tasks, step, rtf):
        r = _fake_run("main", method, tasks, step, clip=clip, tasks=tasks,
                      key=f"{clip}|{method}|{tasks}")
        m = r["metrics"]
        m.update({key: 0.0 for key, value in m.items() if value is None})
        m.update(real_time_factor=rtf, penetrating_frames=0, frames=10, rms_deviation_m=0.01,
                 rms_deviation_by_task_m={}, min_distance_pair="p", peak_qdot_joint="j",
                 joint_limit_violations=0, clamp_steps=0)
        return r

    fast = [run(c, m, t, step, rtf) for c in ("a.bvh", "b.bvh") for t in (8, 4)
            for m, step, rtf in (("hybrid", 4e-4, 12.0), ("drake_diffik", 5e-4, 9.0))]
    text = write_report({"runs": fast, "clips": ["a.bvh", "b.bvh"]}, tmp_path)[0].read_text()
    assert "(ratio ≤ 1.0): MET** — ratio per clip and task set median 0.80" in text
    assert "at 200 Hz: MET** — median 12.0, lowest 12.0 over 4 runs" in text
    assert "ANALYSIS.md" not in text
    # One slow pair misses the ratio; one slow run misses the real-time factor.
    slow = fast + [run("c.bvh", "hybrid", 8, 1e-3, 5.0), run("c.bvh", "drake_diffik", 8, 5e-4, 9.0)]
    (tmp_path / "ANALYSIS.md").write_text("why\n")
    text = write_report({"runs": slow, "clips": ["a.bvh", "b.bvh", "c.bvh"]},
                        tmp_path)[0].read_text()
    assert "(ratio ≤ 1.0): NOT MET** — ratio per clip and task set median 0.80, range " \
           "0.80–2.00 over 5 pairs" in text
    assert "at 200 Hz: NOT MET** — median 12.0, lowest 5.0 over 5 runs" in text
    assert "[ANALYSIS.md](ANALYSIS.md)" in text


def test_set_overrides_every_run_and_is_recorded(motions, tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["bench", "--motions", str(motions), "--out", str(out), "--workers", "1",
            "--methods", "hybrid", "--tasks", "4", "--duration", "0.2", "--no-cost-growth",
            "--no-progress", "--set", "clik.method.hybrid_critical_distance=0.015"]
    assert main(argv) == 0
    data = _results(out)
    assert data["options"]["settings"] == ["clik.method.hybrid_critical_distance=0.015"]
    assert "--set clik.method.hybrid_critical_distance=0.015" in data["command"]
    assert "defaults except `--set` `clik.method.hybrid_critical_distance=0.015`" in \
        (out / "REPORT.md").read_text()
    # Resuming with other settings would mix two configurations: refused.
    assert main(argv[:-2] + ["--resume"]) == 2
    assert "--set" in capsys.readouterr().err
    # A bad setting is a one-line error before anything runs.
    assert main(argv[:-1] + ["clik.method.weighting.rho=-1", "--out", str(tmp_path / "x")]) == 2
    assert "rho" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
