"""Tests of ``cclik-drake view`` (cclik_drake/cli/view.py)."""

from __future__ import annotations

import argparse

import pytest

from cclik_drake import cli
from cclik_drake.cli import view
from cclik_drake.exceptions import ModelError
from cclik_drake.paths import DEFAULT_MODEL_PATH


def test_view_is_registered():
    parser = cli.build_parser()
    args = parser.parse_args(["view", "--no-wait", "--model", "x.sdf"])
    assert args.func is view.run and args.no_wait and str(args.model) == "x.sdf"


def test_view_no_wait_returns_zero(capsys, monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    assert cli.main(["view", "--no-wait"]) == 0
    assert "Meshcat: http" in capsys.readouterr().out


def test_view_returns_immediately_on_ci(capsys, monkeypatch):
    monkeypatch.setenv("CI", "1")
    assert cli.main(["view", "--model", str(DEFAULT_MODEL_PATH), "--frames"]) == 0
    assert "Meshcat: http" in capsys.readouterr().out


def test_view_missing_model_exits_two(tmp_path, capsys):
    missing = tmp_path / "missing.sdf"
    assert cli.main(["view", "--no-wait", "--model", str(missing)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cclik-drake view: error:") and "missing.sdf" in err
    assert len(err.splitlines()) == 1


def test_view_unparsable_model_exits_two(tmp_path, capsys):
    bad = tmp_path / "bad.sdf"
    bad.write_text("not a model")
    assert cli.main(["view", "--no-wait", "--model", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "bad.sdf" in err and len(err.splitlines()) == 1


def test_view_raises_model_error_directly(tmp_path):
    args = argparse.Namespace(model=tmp_path / "nope.urdf", no_wait=True, frames=False)
    with pytest.raises(ModelError, match="nope.urdf"):
        view.run(args)


def test_view_ctrl_c_exits_cleanly(monkeypatch):
    """An interrupt while the viewer loops ends the command with code 0."""
    from pydrake.visualization import ModelVisualizer

    def interrupted(self, position=None, loop_once=False):
        assert not loop_once
        raise KeyboardInterrupt

    monkeypatch.delenv("CI", raising=False)
    monkeypatch.setattr(ModelVisualizer, "Run", interrupted)
    assert cli.main(["view"]) == 0


def test_view_sliders_have_finite_ranges_for_unbounded_joints(monkeypatch):
    """torso_x/y/yaw have no limits; their sliders still span a finite +-10 range.

    Drake's JointSliders clip the model's limits to +-10 (m or rad); Meshcat clamps a
    slider value to its range, which is how the range is read back here.
    """
    from pydrake.geometry import Meshcat

    created = []

    def recording_meshcat(*args, **kwargs):
        created.append(Meshcat(*args, **kwargs))
        return created[-1]

    monkeypatch.setattr(view, "Meshcat", recording_meshcat)
    monkeypatch.delenv("CI", raising=False)
    assert cli.main(["view", "--no-wait"]) == 0
    meshcat = created[0]
    ranges = {}
    for name in ("torso_x", "torso_y", "torso_yaw", "torso_z"):
        meshcat.SetSliderValue(name, 1e9)
        high = meshcat.GetSliderValue(name)
        meshcat.SetSliderValue(name, -1e9)
        ranges[name] = (meshcat.GetSliderValue(name), high)
    for name in ("torso_x", "torso_y", "torso_yaw"):
        assert ranges[name] == (-10.0, 10.0), name
    assert ranges["torso_z"] == (-0.3, 0.3)  # a finite limit is the slider's range
