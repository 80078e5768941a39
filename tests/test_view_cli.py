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
