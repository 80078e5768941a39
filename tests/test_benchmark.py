"""``cclik-drake bench``: tiny benchmarks, failures, resume, interruption, the report."""

from __future__ import annotations

import json
import re

import pytest

from cclik_drake import benchmark
from cclik_drake.bench import jobs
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
                 "--no-cost-growth", "--no-progress", "--no-retarget-timing"])
    assert code == 0
    # hybrid, drake_diffik, the bare loop, and hybrid again with servos.
    assert "4 runs (2 benchmark, 2 bare-loop" in capsys.readouterr().out
    data = _results(out)
    assert data["format"] == "cclik_drake.bench/1"
    assert {"drake", "numpy", "python"} <= set(data["software"])
    assert data["machine"]["cpu_count"] >= 1
    assert data["command"].startswith("cclik-drake bench")
    assert [(r["kind"], r["method"]) for r in data["runs"]] == [
        ("main", "hybrid"), ("main", "drake_diffik"), ("bare", "drake_bare"),
        ("servo", "hybrid")]  # one worker, one after the other
    runs = [r for r in data["runs"] if r["kind"] == "main"]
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
        assert m["joint_speed_violations"] == 0 and 0 < m["max_speed_ratio"] <= 1.0 + 1e-6
        assert m["velocity_joint_steps"] == (m["frames"] - 2) * 14
        assert m["measured"] is None  # the timed runs do not simulate servos
        assert isinstance(run["fallback_steps"], int)
    bare = data["runs"][2]
    assert bare["status"] == "ok", bare
    assert bare["bare"]["steps"] == 60  # 0.3 s at 200 Hz
    assert 0 < bare["bare"]["eval_median_s"] <= bare["bare"]["step_median_s"]
    assert bare["wrapped_q_difference"] < 1e-9  # the same trajectory as drake_diffik
    servo = data["runs"][3]
    assert servo["status"] == "ok" and servo["servo"] is True
    assert servo["metrics"]["measured"]["penetrating_frames"] == 0
    assert data["options"]["servo_methods"] == ["hybrid"]
    report = (out / "REPORT.md").read_text()
    assert "```\ncclik-drake bench" in report  # the command at the top
    for heading in ("## Targets", "## Penetration", "## RMS deviation, 4 task descriptors",
                    "## Joint limits, smoothness and timing", "## Smoothness",
                    "## Step time against Drake's bare loop", "Simulated robot"):
        assert heading in report
    for image in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report):
        assert (out / image).stat().st_size > 5000
    assert (out / "rms_by_method_4.png").is_file()
    assert not list(out.glob(".*"))  # atomic writes leave no temporary files


def test_failed_run_is_reported_and_resume_skips_done_runs(motions, tmp_path):
    (motions / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    out = tmp_path / "bench"
    options = dict(motions=motions, out=out, workers=1, methods=("clik",), tasks=(4,),
                   duration=0.3, cost_growth=False, progress=False, bare_loop=False,
                   retarget_timing=False)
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


def test_results_written_with_the_serialised_runs_cached_are_the_same_json(tmp_path):
    """results.json written with each run serialised once equals the whole dump, also
    after a run is replaced (a retried run) and with non-finite numbers (null)."""
    data = {"version": 1, "machine": {"cpus": 2},
            "runs": [_fake_run("main", "hybrid", i, 1e-4 * (i + 1)) for i in range(3)]}
    data["runs"][1]["metrics"]["rms_deviation_m"] = float("nan")
    cache: dict = {}
    plain, cached = tmp_path / "plain.json", tmp_path / "cached.json"
    for replace in (False, True):
        if replace:
            data["runs"] = data["runs"][:2] + [_fake_run("main", "hybrid", 9, 5e-4)]
        benchmark._write_results(plain, data)
        benchmark._write_results(cached, data, cache)
        assert json.loads(cached.read_text()) == json.loads(plain.read_text())
        assert len(cache) == 3
    assert json.loads(cached.read_text())["runs"][2]["key"] == "main|hybrid|9"
    benchmark._write_results(cached, {"runs": []}, {})
    assert json.loads(cached.read_text()) == {"runs": []}


def test_interrupt_keeps_finished_runs(motions, tmp_path, monkeypatch):
    out = tmp_path / "bench"
    writes = []
    real_write = benchmark._write_results

    def write_then_interrupt(path, data, cache=None):
        real_write(path, data, cache)
        writes.append(len(data["runs"]))
        if len(data["runs"]) and len(writes) == 2:
            raise KeyboardInterrupt  # the first finished batch is on disk: press Ctrl-C

    monkeypatch.setattr(benchmark, "_write_results", write_then_interrupt)
    result = run_benchmark(BenchOptions(motions=motions, out=out, workers=1,
                                        methods=("clik", "weighting", "hybrid"), tasks=(4,),
                                        duration=0.3, cost_growth=False, progress=False,
                                        bare_loop=False, retarget_timing=False,
                                        servo_methods=()))
    assert result.interrupted
    data = _results(out)
    assert writes[:2] == [0, 3]  # the empty file, then one batch: the three methods
    assert len(data["runs"]) == 3 and all(r["status"] == "ok" for r in data["runs"])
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

    from cclik_drake.bench.report import _online_section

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


def test_set_overrides_every_run_and_is_recorded(motions, tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["bench", "--motions", str(motions), "--out", str(out), "--workers", "1",
            "--methods", "hybrid", "--tasks", "4", "--duration", "0.2", "--no-cost-growth",
            "--no-progress", "--no-bare-loop", "--no-retarget-timing", "--servo-methods", "",
            "--set", "clik.method.hybrid_critical_distance=0.015"]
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


def test_bench_methods_put_the_default_step_after_hybrid_and_skip_missing_ones():
    from cclik_drake.benchmark import BENCH_METHODS, bench_methods
    from cclik_drake.systems.constrained_clik import ALL_METHOD_NAMES

    assert BENCH_METHODS.index("constrained_qp") == BENCH_METHODS.index("hybrid") + 1
    assert bench_methods() == tuple(m for m in BENCH_METHODS if m in ALL_METHOD_NAMES)
    assert "drake_diffik" in bench_methods() and "hybrid" in bench_methods()


def test_bare_loop_reproduces_the_wrapped_drake_diffik_trajectory(shared_motions):
    from cclik_drake.drake_bare_loop import run_bare_diffik_scenario
    from cclik_drake.runner import run_scenario
    from cclik_drake.scenario import Scenario

    scenario = Scenario()
    scenario.motion = str(shared_motions / CLIP)
    scenario.clik.method.name = "drake_diffik"
    scenario.clik.num_tasks = 8
    scenario.reference.start = 0.5
    scenario.duration = 0.25
    wrapped = run_scenario(scenario).record
    # On its own (reads the clip and settles itself), not fed the wrapped run's start.
    bare = run_bare_diffik_scenario(scenario, quiet_stdout=False)
    assert bare.q.shape == wrapped.q.shape == (51, 14)
    assert bare.t == pytest.approx(wrapped.t, abs=1e-12)
    assert float(abs(bare.q - wrapped.q).max()) < 1e-9
    assert float(abs(bare.q[-1] - bare.q[0]).max()) > 1e-3  # it did move
    assert (bare.eval_time_s > 0).all() and (bare.step_time_s >= bare.eval_time_s).all()
    summary = bare.summary()
    assert summary["steps"] == 50
    assert summary["eval_p99_s"] >= summary["eval_median_s"] > 0


def _main_run(clip, method, tasks, *, rms, qddot, flips, step, p99, dmin=0.01, kind="main",
              measured=None):
    metrics = {key: 0 for key in METRIC_KEYS}
    metrics.update(frames=102, rms_deviation_m=rms, rms_deviation_by_task_m={},
                   min_distance_m=dmin, min_distance_pair="a|b", peak_qdot_joint="j",
                   rms_qddot_rad_s2=qddot, velocity_flips=flips, velocity_joint_steps=1000,
                   velocity_chatter_per_1000=float(flips), joint_speed_violations=0,
                   max_speed_ratio=0.9, step_time_median_s=step, step_time_p99_s=p99,
                   real_time_factor=30.0, measured=measured, penetrating_percent=0.0)
    return {"kind": kind, "key": f"{clip}|{method}|{tasks}|{kind}", "clip": clip,
            "method": method, "tasks": tasks, "status": "ok", "metrics": metrics}


def _issue_data(default_step=100e-6, diffik_rms=0.02, shell=(1.5, 1.2)):
    clips = ["a.bvh", "b.bvh"]
    runs = []
    for clip in clips:
        for tasks in (8, 4):
            for method, rms, qddot, flips, step in (
                    ("constrained_qp", 0.015, 20.0, 1, default_step),
                    ("hybrid", 0.05, 80.0, 3, 140e-6),
                    ("drake_diffik", diffik_rms, 30.0, 1, 450e-6)):
                runs.append(_main_run(clip, method, tasks, rms=rms, qddot=qddot, flips=flips,
                                      step=step, p99=2.5 * step))
            runs.append(_main_run(clip, "constrained_qp", tasks, rms=0.015, qddot=20.0,
                                  flips=1, step=1e-4, p99=2e-4, kind="servo", measured={
                                      "penetrating_frames": 0, "penetrating_percent": 0.0,
                                      "min_distance_m": 0.008, "min_distance_pair": "a|b"}))
            runs.append({"kind": "bare", "key": f"{clip}|drake_bare|{tasks}", "clip": clip,
                         "method": "drake_bare", "tasks": tasks, "status": "ok",
                         "wrapped_q_difference": 0.0,
                         "bare": {"steps": 100, "eval_median_s": 200e-6, "eval_p99_s": 3e-4,
                                  "step_median_s": 260e-6, "step_p99_s": 4e-4}})
    for method in ("constrained_qp", "hybrid"):
        runs.append({"kind": "retarget", "key": f"retarget|{method}", "clip": "a.bvh",
                     "method": method, "tasks": 8, "status": "ok", "simulated_s": 20.0,
                     "in_process_s": 0.8, "in_process_rtf": 25.0, "shell_s": list(shell),
                     "shell_rtf": [20.0 / w for w in shell],
                     "command": "cclik-drake retarget a.bvh --end 20 --out X.npz"})
    runs.append({"kind": "startup", "key": "startup", "clip": "a.bvh", "method": "-",
                 "tasks": 8, "status": "ok", "top_imports": [["pydrake", 0.4]],
                 "startup": {"python_s": 0.02, "import_cli_s": 0.05, "import_retarget_s": 0.7,
                             "help_s": 0.3}})
    return {"runs": runs, "clips": clips, "default_method": "constrained_qp",
            "options": {"tasks": [8, 4], "methods": ["hybrid", "constrained_qp",
                                                      "drake_diffik"]}}


def test_issue_targets_are_graded_against_drake_diffik_and_the_bare_loop(tmp_path):
    text = write_report(_issue_data(), tmp_path)[0].read_text()
    assert "Default method `constrained_qp`" in text
    assert "1. **0 penetrating frames, commanded and simulated: MET**" in text
    assert "2. **Minimum clearance ≥ 5 mm: MET** — commanded 1.00 cm" in text
    assert "simulated 0.80 cm" in text
    assert "3. **0 joint-limit violations, joint speeds within limits: MET**" in text
    assert "4. **Pooled RMS at most drake_diffik's on each task set: MET** — 8 tasks 1.50 " \
           "vs 2.00 cm; 4 tasks 1.50 vs 2.00 cm. **At most drake_diffik's in ≥ 3 of 4 clip " \
           "× task-set runs: MET** — 4 of 4." in text
    assert "5. **At least as smooth as drake_diffik, pooled per task set (RMS joint " \
           "acceleration and velocity chatter): MET** — 8 tasks: RMS q̈ 20.0 vs 30.0 " \
           "rad/s², chatter 1.00 vs 1.00 per 1,000 joint-steps" in text
    assert "6. **`constrained_qp` median step ≤ 150 µs: MET** — 4 of 4 runs" in text
    assert "**≤ 0.8 × Drake's bare `Eval` median in the same batch: MET** — 4 of 4 runs, " \
           "ratio median 0.50" in text
    # hybrid: 140 µs is under 150 µs but 0.70 of the bare Eval; p99 350 µs.
    assert "6. **`hybrid` median step ≤ 150 µs: MET**" in text
    assert "7. **`constrained_qp`: `retarget` at 200 Hz ≥ 20× real time in-process (reading " \
           "the clip to saving RUN.npz): MET** — 25.0×" in text
    assert "≥ 10× from the shell on a 20 s clip: MET** — 13.3×" in text
    assert "`cclik-drake --help` 0.30 s" in text and "pydrake 0.40 s" in text
    assert "## Step time against Drake's bare loop" in text
    assert "| `a.bvh` | 8 | 200 µs | 300 µs | 260 µs | 100 µs | 140 µs | 450 µs | 0.50 |" \
           in text
    assert "NOT MET" not in text.split("The paper's comparisons")[0]


def test_issue_targets_not_met(tmp_path):
    data = _issue_data(default_step=170e-6, diffik_rms=0.012, shell=(2.5, 1.2))
    m = next(r for r in data["runs"] if r["kind"] == "main" and r["method"] ==
             "constrained_qp")["metrics"]
    m.update(penetrating_frames=2, min_distance_m=-0.001, joint_speed_violations=3,
             rms_qddot_rad_s2=90.0)
    data["runs"] = [r for r in data["runs"] if not (r["kind"] == "servo"
                                                    and r["clip"] == "b.bvh")]
    text = write_report(data, tmp_path)[0].read_text()
    assert "1. **0 penetrating frames, commanded and simulated: NOT MET** — commanded: " \
           "penetration in a.bvh (8); simulated (servos): 0 in all simulated runs, 2 runs " \
           "without servo simulation" in text
    assert "2. **Minimum clearance ≥ 5 mm: NOT MET** — commanded -0.10 cm" in text
    assert "3. **0 joint-limit violations, joint speeds within limits: NOT MET** — frames " \
           "beyond a limit 0, joint-steps above the speed limit 3" in text
    assert "4. **Pooled RMS at most drake_diffik's on each task set: NOT MET**" in text
    assert "runs: NOT MET** — 0 of 4." in text
    assert "5. **At least as smooth as drake_diffik, pooled per task set (RMS joint " \
           "acceleration and velocity chatter): NOT MET**" in text
    assert "6. **`constrained_qp` median step ≤ 150 µs: NOT MET** — 0 of 4 runs" in text
    assert "median in the same batch: NOT MET** — 0 of 4 runs, ratio median 0.85" in text
    assert "from the shell on a 20 s clip: NOT MET** — 8.0×" in text


def test_retarget_study_times_in_process_and_shell(motions, tmp_path):
    job = {"kind": "retarget", "key": "retarget|clik", "clip": CLIP,
           "clip_path": str(motions / CLIP), "method": "clik", "tasks": 8, "duration": None,
           "duration_cap": None, "end": 0.2}
    result = jobs._run_job(job)
    assert result["status"] == "ok", result
    assert result["simulated_s"] == pytest.approx(0.2, abs=0.01)
    assert result["in_process_s"] > 0 and len(result["shell_s"]) == 2
    assert min(result["shell_s"]) > result["in_process_s"] / 10  # a whole interpreter
    assert result["in_process_rtf"] == pytest.approx(result["simulated_s"]
                                                     / result["in_process_s"])
    job.update(clip_path=str(motions / "missing.bvh"))
    failed = jobs._run_job(job)
    assert failed["status"] == "failed" and "missing.bvh" in failed["error"]


def test_top_imports_sum_own_import_time_per_package():
    ranked = jobs._top_imports()
    names = [name for name, _ in ranked]
    assert "pydrake" in names and "cclik_drake" in names
    seconds = [s for _, s in ranked]
    assert seconds == sorted(seconds, reverse=True) and seconds[0] > 0


def test_startup_probe_times_each_command_three_times(monkeypatch):
    calls = []

    def fake_wall(argv):
        calls.append(tuple(argv))
        return {"pass": 0.02, "import cclik_drake.cli": 0.05}.get(argv[-1], 0.7)

    monkeypatch.setattr(jobs, "_wall", fake_wall)
    monkeypatch.setattr(jobs, "_top_imports", lambda: [["pydrake", 0.4]])
    job = {"kind": "startup", "key": "startup", "clip": CLIP, "clip_path": CLIP,
           "method": "-", "tasks": 8, "duration": None, "duration_cap": None}
    result = jobs._run_job(job)
    assert result["status"] == "ok", result
    assert result["startup"] == {"python_s": 0.02, "import_cli_s": 0.05,
                                 "import_retarget_s": 0.7, "help_s": 0.7}
    assert len(calls) == 12 and calls[-1][-1] == "--help"
    assert calls[-1][0].endswith("cclik-drake") or calls[-1][-2] == "cclik_drake.cli"
