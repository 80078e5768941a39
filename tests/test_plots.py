"""Tests of the paper-style plots: every function writes a real, non-trivial PNG."""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from cclik_drake.exceptions import ConfigError
from cclik_drake.plots import (
    MIN_DISTANCE_OVERALL,
    closest_pairs,
    closest_to_limit_joint,
    plot_joint_with_limits,
    plot_min_distance,
    plot_rms_by_method,
    plot_task_deviation,
    write_run_plots,
)
from cclik_drake.run_record import RunRecord

_MIN_BYTES = 10_000


def make_run(method: str, *, depth: float, servo: bool = False, seed: int = 0) -> RunRecord:
    """A 6 s run whose hand/torso pair dips to ``-depth`` [m] around t = 3 s."""
    rng = np.random.default_rng(seed)
    n = 360
    t = np.arange(n) / 60.0
    q = np.stack([0.8 * np.sin(t), 1.4 * np.sin(1.1 * t), 0.1 * t], axis=1)
    x_ref = rng.standard_normal((n, 2, 3)) * 0.1
    x = x_ref + 0.01 * np.sin(t)[:, None, None]
    dip = 0.05 - (0.05 + depth) * np.exp(-((t - 3.0) / 0.4) ** 2)
    d = np.stack([dip, 0.2 + 0.0 * t, 0.08 + 0.02 * np.cos(t)], axis=1)
    extras = {}
    if servo:
        extras = dict(q_measured=q - 0.01, pair_distance_measured=d + 0.003)
    return RunRecord(
        t=t, q=q, joint_names=["l_sh_pitch", "l_sh_roll", "waist_yaw"],
        task_names=["left_wrist", "right_wrist"], x_ref=x_ref, x=x,
        pair_names=["l_hand/c|torso/c", "r_hand/c|head/c", "l_hand/c|r_hand/c"],
        pair_distance=d, step_time_s=np.full(n, 2e-3), method=method,
        model_path="asimo.sdf", motion_path="synthetic:default", params={},
        q_lower=np.array([-2.0, -1.3, -np.inf]), q_upper=np.array([2.0, 1.3, np.inf]),
        **extras,
    )


@pytest.fixture()
def runs() -> dict[str, RunRecord]:
    return {
        "clik (no constraints)": make_run("clik", depth=0.06),
        "hybrid": make_run("hybrid", depth=-0.01, servo=True, seed=1),
    }


def assert_png(path: Path, min_width: int = 300, min_height: int = 200) -> np.ndarray:
    assert path.is_file(), path
    assert path.stat().st_size > _MIN_BYTES, path.stat().st_size
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] >= min_height and image.shape[1] >= min_width
    # Not a blank canvas.
    assert float(np.std(image[..., :3])) > 0.01
    return image


def test_min_distance_default_pairs(tmp_path: Path, runs: dict[str, RunRecord]) -> None:
    out = plot_min_distance(runs, tmp_path / "min_distance.png")
    image = assert_png(out, 900, 700)
    # Three panels (overall + 2 closest): 2.6 in per panel + title, at 120 dpi.
    assert image.shape[0] == int(round((3 * 2.6 + 0.6) * 120))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["min_distance.png"]


def test_closest_pairs_order(runs: dict[str, RunRecord]) -> None:
    assert closest_pairs(runs, 2) == ["l_hand/c|torso/c", "l_hand/c|r_hand/c"]


def test_min_distance_chosen_pairs_and_errors(tmp_path: Path,
                                              runs: dict[str, RunRecord]) -> None:
    out = plot_min_distance(runs, tmp_path / "one.png", pairs=["l_hand/c|torso/c"],
                            clamp=-0.01)
    image = assert_png(out)
    assert image.shape[0] == int(round((2.6 + 0.6) * 120))
    plot_min_distance(runs["hybrid"], tmp_path / "single.png", pairs=[MIN_DISTANCE_OVERALL])
    assert_png(tmp_path / "single.png")
    with pytest.raises(ConfigError, match="valid"):
        plot_min_distance(runs, tmp_path / "bad.png", pairs=["nope|nope"])
    assert not (tmp_path / "bad.png").exists()


def test_joint_with_limits(tmp_path: Path, runs: dict[str, RunRecord]) -> None:
    # l_sh_roll swings to 1.4 rad against a 1.3 rad limit: the closest to a limit.
    assert closest_to_limit_joint(runs) == "l_sh_roll"
    image = assert_png(plot_joint_with_limits(runs, None, tmp_path / "joint.png"), 900, 400)
    assert image.shape[1] == int(round((4.2 * 2 + 0.6) * 120))
    assert_png(plot_joint_with_limits(runs, "waist_yaw", tmp_path / "yaw.png"))
    with pytest.raises(ConfigError, match="l_sh_pitch"):
        plot_joint_with_limits(runs, "no_such_joint", tmp_path / "x.png")


def test_joint_default_without_limits(runs: dict[str, RunRecord]) -> None:
    for record in runs.values():
        record.q_lower = record.q_upper = None
    assert closest_to_limit_joint(runs) == "l_sh_roll"  # widest range of motion


def test_task_deviation(tmp_path: Path, runs: dict[str, RunRecord]) -> None:
    assert_png(plot_task_deviation(runs["hybrid"], tmp_path / "dev.png"), 1000, 450)


def test_rms_by_method(tmp_path: Path) -> None:
    rms = {"virtual surface": 0.031, "weighting": 0.012, "hybrid": 0.013}
    assert_png(plot_rms_by_method(rms, tmp_path / "rms.png", "8 task descriptors"))
    with pytest.raises(ConfigError):
        plot_rms_by_method({}, tmp_path / "empty.png", "none")


def test_write_run_plots(tmp_path: Path, runs: dict[str, RunRecord]) -> None:
    written = write_run_plots(runs, tmp_path / "plots")
    names = sorted(p.name for p in written)
    assert names == sorted([
        "min_distance.png", "joint_limits.png", "task_deviation_clik_no_constraints.png",
        "task_deviation_hybrid.png", "rms_by_method.png",
    ])
    for path in written:
        assert_png(path)
    # Atomic writes leave no temporary files behind.
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == names


def test_failed_savefig_leaves_no_file(tmp_path: Path, runs: dict[str, RunRecord],
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure

    def broken(self, fname, **kwargs):
        Path(fname).write_bytes(b"half a png")
        raise OSError("disk full")

    monkeypatch.setattr(Figure, "savefig", broken)
    with pytest.raises(OSError):
        plot_task_deviation(runs["hybrid"], tmp_path / "dev.png")
    assert list(tmp_path.iterdir()) == []


def test_no_pyplot_state(tmp_path: Path, runs: dict[str, RunRecord]) -> None:
    plot_rms_by_method({"a": 0.01}, tmp_path / "a.png", "t")
    pyplot = sys.modules.get("matplotlib.pyplot")
    if pyplot is not None:  # imported by someone else: we must not have opened figures
        assert pyplot.get_fignums() == []
