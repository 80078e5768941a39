"""Shipped scenarios (diagrams/*.yaml, tests/scenarios_test.yaml), their renderings, the
``cclik-drake scenario`` command and the scenario file errors."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from pydrake.geometry import Meshcat

from cclik_drake import diagram_render
from cclik_drake.cli import main
from cclik_drake.core.methods import PAPER_METHOD_NAMES
from cclik_drake.diagram_builder import build_scenario_diagram
from cclik_drake.diagram_render import (
    DIAGRAMS_DIR,
    check_renderings,
    drake_version,
    expected_renderings,
    normalize_graphviz,
    render_scenarios,
    rendered_drake_version,
    shipped_scenario_files,
    synthetic_reference,
)
from cclik_drake.exceptions import InputFileError
from cclik_drake.model import load_robot_model, resolve_model_path
from cclik_drake.paths import DATA_ROOT, DEFAULT_MODEL_PATH, PROJECT_ROOT, resolve_data_path
from cclik_drake.run_record import RunRecord
from cclik_drake.runner import load_motion_clip, make_scenario_reference, run_scenario
from cclik_drake.scenario import Scenario, load_scenario, load_scenarios

TEST_SCENARIOS = PROJECT_ROOT / "tests" / "scenarios_test.yaml"
PAPER = DIAGRAMS_DIR / "paper_experiments.yaml"


def _names(path: Path) -> list[str]:
    return list(yaml.safe_load(path.read_text()))


SHIPPED = [(path, name) for path in [*shipped_scenario_files(), TEST_SCENARIOS]
           for name in _names(path)]
SHIPPED_IDS = [f"{path.stem}:{name}" for path, name in SHIPPED]


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


def test_shipped_files_exist():
    stems = {path.stem for path in shipped_scenario_files()}
    assert {"paper_experiments", "default"} <= stems
    assert _names(TEST_SCENARIOS)[:2] == ["Defaults", "OneOfEverything"]
    assert yaml.safe_load(TEST_SCENARIOS.read_text())["Defaults"] == {}


def test_every_scenario_has_a_comment_above_it():
    for path in [*shipped_scenario_files(), TEST_SCENARIOS]:
        lines = path.read_text().splitlines()
        for k, line in enumerate(lines):
            if re.match(r"^[A-Za-z]\w*:", line):
                assert k > 0 and lines[k - 1].startswith("#"), f"{path.name}: {line}"


@pytest.mark.parametrize(("path", "name"), SHIPPED, ids=SHIPPED_IDS)
def test_shipped_scenario_loads_and_builds(path, name, meshcat):
    scenario = load_scenario(path, name)
    handles = build_scenario_diagram(scenario=scenario, reference=synthetic_reference(scenario),
                                     meshcat=meshcat)
    assert handles.controller.task_names == scenario.clik.resolved_task_names()
    assert (handles.servo_robot is not None) == scenario.servo.enabled
    assert (handles.meshcat_visualizer is not None) == scenario.visualization.meshcat
    context = handles.diagram.CreateDefaultContext()
    handles.diagram.ForcedPublish(context)


def test_paper_experiments_cover_clips_tasks_and_methods():
    scenarios = load_scenarios(PAPER)
    combos = {(s.motion, len(s.clik.resolved_task_names()), s.clik.method.name)
              for s in scenarios.values()}
    motions = {"motions:cmu/05_02_dance_expressive_arms_pirouette.bvh",
               "motions:cmu/02_05_punch_strike.bvh"}
    assert combos == {(m, n, method) for m in motions for n in (8, 4)
                      for method in PAPER_METHOD_NAMES}
    assert len(scenarios) == len(combos)
    for name, scenario in scenarios.items():
        # Names say what runs: <Clip><tasks><Method>; the merged anchors keep the paper's
        # parameters in every scenario.
        clip = "Dance" if "dance" in scenario.motion else "Boxing"
        method = "".join(part.title() for part in scenario.clik.method.name.split("_"))
        assert name == f"{clip}{len(scenario.clik.resolved_task_names())}{method}"
        m = scenario.clik.method
        assert (m.weighting.rho, m.weighting.alpha, m.weighting.beta) == (1.0, 50.0, 2.0)
        assert (m.gradient_projection.alpha, m.virtual_surface.critical_distance,
                m.hybrid_critical_distance) == (50.0, 0.05, 0.025)
        assert not scenario.servo.enabled


def test_default_yaml_has_servo_and_visualisation():
    scenarios = load_scenarios(DIAGRAMS_DIR / "default.yaml")
    default = scenarios["DefaultMotion"]
    assert default.motion == "default"
    assert default.servo.enabled and default.visualization.meshcat
    assert scenarios["DefaultMotionFeedback"].clik.feedback_from_measured


def _check_short_run(record: RunRecord, scenario: Scenario, duration: float) -> None:
    record.validate()
    assert record.duration == pytest.approx(duration, abs=2.0 / scenario.clik.rate)
    assert record.x.shape[1] == len(scenario.clik.resolved_task_names())
    assert np.all(np.isfinite(record.q))
    if scenario.servo.enabled:
        assert record.q_measured is not None and np.all(np.isfinite(record.q_measured))


@pytest.mark.parametrize("name", ["Defaults", "OneOfEverything"])
def test_test_scenarios_run_briefly(name, meshcat):
    scenario = load_scenario(TEST_SCENARIOS, name, overrides="duration: 0.2")
    result = run_scenario(scenario, meshcat=meshcat)
    _check_short_run(result.record, scenario, 0.2)


def test_one_of_everything_sets_every_option():
    everything = load_scenario(TEST_SCENARIOS, "OneOfEverything")
    defaults = Scenario()
    for section in ("reference", "servo", "visualization"):
        ours, theirs = getattr(everything, section), getattr(defaults, section)
        for field in type(ours).__dataclass_fields__:
            assert getattr(ours, field) != getattr(theirs, field), f"{section}.{field}"
    clik, default_clik = everything.clik, defaults.clik
    for field in type(clik).__dataclass_fields__:
        if field != "method":
            assert getattr(clik, field) != getattr(default_clik, field), f"clik.{field}"
    for sub in ("clik", "weighting", "gradient_projection", "virtual_surface"):
        ours, theirs = getattr(clik.method, sub), getattr(default_clik.method, sub)
        changed = [f for f in type(ours).__dataclass_fields__
                   if getattr(ours, f) != getattr(theirs, f)]
        assert changed, f"clik.method.{sub}"
    assert clik.method.hybrid_critical_distance != default_clik.method.hybrid_critical_distance
    assert everything.model and len(everything.obstacles) >= 2
    assert {o.shape for o in everything.obstacles} >= {"box", "sphere"}


_REFERENCES: dict = {}


def _shared_reference(scenario: Scenario):
    """Reference of a shared-clip scenario, computed once per clip, task set and config."""
    key = (scenario.motion, scenario.joint_map, scenario.clik.resolved_task_names(),
           repr(scenario.reference))
    if key not in _REFERENCES:
        _, robot = load_robot_model()
        clip = load_motion_clip(scenario)
        _REFERENCES[key] = make_scenario_reference(scenario, robot, clip=clip)
    return _REFERENCES[key]


SHARED = [(path, name) for path, name in SHIPPED
          if str(yaml.safe_load(path.read_text())[name].get("motion", "")).startswith("motions:")]


@pytest.mark.parametrize(("path", "name"), SHARED,
                         ids=[f"{p.stem}:{n}" for p, n in SHARED])
def test_shared_clip_scenarios_run_half_a_second(path, name, shared_motions):
    scenario = load_scenario(path, name, overrides="duration: 0.5")
    reference = _shared_reference(scenario)
    result = run_scenario(scenario, reference=reference)
    _check_short_run(result.record, scenario, 0.5)
    assert str(shared_motions) in result.record.motion_path


def test_shared_clip_list_is_complete():
    assert len(SHARED) == 20


@pytest.mark.parametrize(("text", "match"), [
    ("Bad:\n  no_such_field: 1\n", "no_such_field"),
    ("Bad:\n  duration: fast\n", "duration|fast"),
    ("Bad:\n  clik:\n    rate: [1, 2]\n", "rate"),
    ("Bad:\n  clik:\n    method:\n      name: nonsense\n", "nonsense"),
    ("Bad:\n  servo: {enabled: true, time_step: -1}\n", "time_step"),
])
def test_bad_scenario_raises_input_file_error_naming_file(tmp_path, text, match):
    path = tmp_path / "bad_scenarios.yaml"
    path.write_text(text)
    with pytest.raises(InputFileError, match=match) as info:
        load_scenario(path, "Bad")
    assert info.value.path == str(path) and str(path) in str(info.value)
    assert len(str(info.value).splitlines()) == 1
    with pytest.raises(InputFileError, match="bad_scenarios.yaml"):
        load_scenarios(path)


def test_unknown_scenario_name_lists_valid_names(capsys):
    assert main(["scenario", "run", str(TEST_SCENARIOS), "--name", "Nope"]) == 2
    err = capsys.readouterr().err
    assert "Nope" in err and "Defaults" in err and "OneOfEverything" in err


def test_run_without_name_needs_one_for_several(capsys):
    assert main(["scenario", "run", str(TEST_SCENARIOS)]) == 2
    assert "--name" in capsys.readouterr().err


def test_scenario_list(capsys):
    assert main(["scenario", "list", str(PAPER)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 20 and out[0].startswith("Dance8Clik ")
    assert "method=hybrid" in out[4] and "tasks=8" in out[4]


def test_relative_shipped_paths_resolve_from_any_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert resolve_data_path("diagrams/default.yaml") == DATA_ROOT / "diagrams/default.yaml"
    assert resolve_model_path("models/sdf/asimo.sdf") == DEFAULT_MODEL_PATH
    assert resolve_data_path("no/such.yaml") == Path("no/such.yaml")  # reported by its user
    assert main(["scenario", "list", "diagrams/default.yaml"]) == 0
    assert capsys.readouterr().out.startswith("DefaultMotion ")
    # A file of that name in the working folder comes first.
    (tmp_path / "diagrams").mkdir()
    (tmp_path / "diagrams" / "default.yaml").write_text("Mine:\n  duration: 0.1\n")
    assert resolve_data_path("diagrams/default.yaml") == Path("diagrams/default.yaml")
    assert main(["scenario", "list", "diagrams/default.yaml"]) == 0
    assert capsys.readouterr().out.startswith("Mine ")


def test_render_without_a_checkout_asks_for_a_folder(tmp_path, monkeypatch, capsys):
    # An installed package has scenario files but no diagrams/ of renderings to write to.
    monkeypatch.setattr(diagram_render, "DIAGRAMS_DIR", tmp_path / "diagrams")
    assert main(["scenario", "render", "--check"]) == 2
    err = capsys.readouterr().err
    assert "--dir" in err and len(err.strip().splitlines()) == 1


def test_scenario_run_writes_record(tmp_path, capsys):
    out = tmp_path / "RUN.npz"
    assert main(["scenario", "run", str(TEST_SCENARIOS), "--name", "Defaults",
                 "--duration", "0.2", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "Defaults" in text and "Method 'constrained_qp'" in text and str(out) in text
    record = RunRecord.load(out)
    assert record.duration == pytest.approx(0.2, abs=0.01)


def test_scenario_run_single_scenario_file(tmp_path, capsys):
    path = tmp_path / "one.yaml"
    path.write_text("duration: 0.1\nclik: {method: {name: clik}, num_tasks: 4}\n")
    assert main(["scenario", "run", str(path), "--no-progress"]) == 0
    assert "Method 'clik'" in capsys.readouterr().out
    assert main(["scenario", "list", str(path)]) == 0
    assert "tasks=4" in capsys.readouterr().out


def test_scenario_run_rejects_bad_duration(capsys):
    assert main(["scenario", "run", str(TEST_SCENARIOS), "--name", "Defaults",
                 "--duration", "-1"]) == 2
    assert "--duration" in capsys.readouterr().err


# --- renderings ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def expected():
    return expected_renderings()


def test_renderings_are_current(expected):
    """The committed diagrams/*.dot match a fresh build; every .svg exists and matches.

    On failure run ``cclik-drake scenario render`` and commit diagrams/.
    """
    rendered, running = rendered_drake_version(DIAGRAMS_DIR), drake_version()
    if rendered != running:
        pytest.skip(f"diagrams/ is rendered with drake {rendered}, this is drake {running} "
                    f"(Drake's own systems have other ports): checked with drake {rendered}")
    report = check_renderings(DIAGRAMS_DIR, expected=expected)
    assert report.current, (f"stale {report.stale}, missing {report.missing}, orphaned "
                            f"{report.orphaned}: run `cclik-drake scenario render`")
    # One rendering per distinct structure, its header naming every scenario it shows.
    shown = sorted(name for text in expected.values()
                   for name in diagram_render.rendered_scenarios(text))
    assert shown == sorted(name for p in shipped_scenario_files() for name in _names(p))
    assert len(expected) < len(shown)  # the paper's 20 scenarios share one structure
    for dot_name in expected:
        assert (DIAGRAMS_DIR / dot_name).with_suffix(".svg").is_file()


def test_normalisation_removes_ids_and_edge_order():
    a = ("digraph _632 {\nsubgraph cluster632diagram {\ns141 [label=x];\ns99 [label=y];\n"
         "s141:y0:e -> s99:u0:w\ns99:y0:e -> s141:u1:w\n}\n}\n")
    b = ("digraph _7 {\nsubgraph cluster7diagram {\ns3 [label=x];\ns12 [label=y];\n"
         "s12:y0:e -> s3:u1:w\ns3:y0:e -> s12:u0:w\n}\n}\n")
    assert normalize_graphviz(a) == normalize_graphviz(b)
    assert "s0 [label=x]" in normalize_graphviz(a)
    assert "cluster0diagram" in normalize_graphviz(a)
    assert normalize_graphviz(normalize_graphviz(a)) == normalize_graphviz(a)


def test_graphviz_is_deterministic_within_a_process():
    scenario = load_scenario(TEST_SCENARIOS, "Defaults")
    first = diagram_render.scenario_graphviz(scenario)
    # More systems created in between shifts Drake's ids; the normalised text is equal.
    load_robot_model()
    assert diagram_render.scenario_graphviz(scenario) == first
    assert not re.search(r"\bs\d{3,}\b", first)


def _copy_scenarios(tmp_path: Path) -> Path:
    folder = tmp_path / "diagrams"
    folder.mkdir()
    shutil.copy(DIAGRAMS_DIR / "default.yaml", folder / "default.yaml")
    return folder


def test_render_writes_then_check_passes(tmp_path, capsys):
    folder = _copy_scenarios(tmp_path)
    assert main(["scenario", "render", "--check", "--dir", str(folder)]) == 1
    out = capsys.readouterr().out
    assert "missing: default__DefaultMotion.dot" in out
    assert main(["scenario", "render", "--dir", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "default__DefaultMotion.dot" in out
    assert rendered_drake_version(folder) == drake_version() != "unknown"
    if shutil.which("dot"):
        assert (folder / "default__DefaultMotion.svg").is_file()
        assert main(["scenario", "render", "--check", "--dir", str(folder)]) == 0
        assert "current" in capsys.readouterr().out
    # A stale .dot, an .svg from another graph and an orphan are all reported.
    dot = folder / "default__DefaultMotion.dot"
    dot.write_text(dot.read_text() + "// edited\n")
    (folder / "default__Removed.dot").write_text("digraph {}\n")
    assert main(["scenario", "render", "--check", "--dir", str(folder)]) == 1
    out = capsys.readouterr().out
    assert "stale: default__DefaultMotion.dot" in out and "orphaned: default__Removed.dot" in out
    # Renderings of another drake are named as such.
    for path in folder.glob("*.dot"):
        path.write_text(path.read_text().replace(f"drake {drake_version()}.", "drake 0.0.1."))
    assert main(["scenario", "render", "--check", "--dir", str(folder)]) == 1
    out = capsys.readouterr().out
    assert f"rendered with drake 0.0.1, this is drake {drake_version()}" in out
    assert main(["scenario", "render", "--dir", str(folder)]) == 0
    assert not (folder / "default__Removed.dot").exists()
    assert "// edited" not in dot.read_text()


def test_render_without_graphviz_skips_svg(tmp_path, capsys, monkeypatch):
    folder = _copy_scenarios(tmp_path)
    monkeypatch.setattr(diagram_render.shutil, "which", lambda name: None)
    assert main(["scenario", "render", "--dir", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "SVG" in out or ".svg files were skipped" in out
    assert (folder / "default__DefaultMotion.dot").is_file()
    assert not (folder / "default__DefaultMotion.svg").exists()
    report = render_scenarios(folder)
    assert report.svg_skipped and not report.written
    assert main(["scenario", "render", "--check", "--dir", str(folder)]) == 1
    assert "missing: default__DefaultMotion.svg" in capsys.readouterr().out


def test_svg_records_the_dot_it_came_from(tmp_path):
    if not shutil.which("dot"):
        pytest.skip("Graphviz dot is not installed (apt-get install graphviz)")
    folder = _copy_scenarios(tmp_path)
    render_scenarios(folder)
    svg = folder / "default__DefaultMotion.svg"
    dot_text = (folder / "default__DefaultMotion.dot").read_text()
    assert diagram_render.svg_is_current(svg, dot_text)
    assert not diagram_render.svg_is_current(svg, dot_text.replace("log_q", "log_qq"))
    assert svg.read_text().lstrip().startswith("<?xml")


def test_apply_setting_sets_typed_nested_fields_and_rejects_bad_ones():
    from cclik_drake.exceptions import ConfigError
    from cclik_drake.scenario import Scenario, apply_setting

    scenario = Scenario()
    apply_setting(scenario, "clik.method.weighting.rho=1")  # an int for a float field
    assert scenario.clik.method.weighting.rho == 1.0
    assert isinstance(scenario.clik.method.weighting.rho, float)
    apply_setting(scenario, "clik.method.weighting.rho=1e-3")  # YAML 1.1 reads it as text
    assert scenario.clik.method.weighting.rho == 0.001
    apply_setting(scenario, "clik.method.weighting.use_joint_limits=false")
    assert scenario.clik.method.weighting.use_joint_limits is False
    apply_setting(scenario, "clik.task_names=[waist, neck]")
    assert scenario.clik.task_names == ["waist", "neck"]
    apply_setting(scenario, "clik.method.name=weighting")
    assert scenario.clik.method.name == "weighting"
    for bad, message in (("clik.method.weighting.rh=1", "did you mean rho"),
                         ("clik.method=hybrid", "group of settings"),
                         ("rho", "FIELD=VALUE"),
                         ("clik.rate=fast", "expected float"),
                         ("clik.num_tasks=4.5", "expected int"),
                         ("clik.num_tasks=true", "expected int"),
                         ("duration=[1", "cannot parse")):
        with pytest.raises(ConfigError, match=message):
            apply_setting(scenario, bad)


def test_retarget_set_option_reaches_the_controller(tmp_path, capsys):
    from cclik_drake.run_record import RunRecord

    out = tmp_path / "run.npz"
    assert main(["retarget", "default", "--out", str(out), "--duration", "0.1",
                 "--no-progress", "--set", "clik.method.weighting.rho=0.01",
                 "--set", "clik.method.hybrid_critical_distance=0.015"]) == 0
    params = RunRecord.load(out).params["clik"]["method"]
    assert params["weighting"]["rho"] == 0.01
    assert params["hybrid_critical_distance"] == 0.015
    assert main(["retarget", "default", "--out", str(tmp_path / "bad.npz"),
                 "--set", "clik.method.weighting.rho=-1"]) == 2
    assert "rho" in capsys.readouterr().err
    assert not (tmp_path / "bad.npz").exists()
