"""``cclik-drake report RUN.npz``: Markdown + PNGs for one run; bad input exits 2."""

from __future__ import annotations

import re

import matplotlib.image
import numpy as np
import pytest

from cclik_drake.cli import main
from cclik_drake.metrics import METRIC_KEYS, rms_joint_acceleration, run_metrics
from cclik_drake.report import default_report_dir, write_run_report
from cclik_drake.run_record import RunRecord


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A 0.4 s hybrid run of the embedded default motion, saved as RUN.npz."""
    from cclik_drake.runner import run_scenario
    from cclik_drake.scenario import Scenario

    scenario = Scenario()
    scenario.duration = 0.4
    scenario.reference.settle_time = 0.2
    path = tmp_path_factory.mktemp("run") / "short.npz"
    run_scenario(scenario).record.save(path)
    return path


def test_report_writes_markdown_and_pngs(short_run, capsys):
    assert main(["report", str(short_run)]) == 0
    out_dir = default_report_dir(short_run)
    assert out_dir == short_run.parent / "short_report"
    assert "wrote" in capsys.readouterr().out
    text = (out_dir / "REPORT.md").read_text()
    assert text.startswith("# Run report")
    for heading in ("## Summary", "RMS deviation per descriptor", "Closest pairs"):
        assert heading in text
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert set(images) == {"min_distance.png", "joint_limits.png", "all_joints.png",
                           "task_deviation.png"}
    for name in images:
        image = matplotlib.image.imread(out_dir / name)
        assert image.shape[0] > 200 and image.shape[1] > 300
        assert np.ptp(image) > 0.1  # not blank
    # No table row is broken by the '|' inside pair names.
    for line in text.splitlines():
        if line.startswith("| `") and "\\|" in line:
            assert line.replace("\\|", "").count("|") == 5
    assert not list(out_dir.glob(".*"))  # no temporary files left behind


def test_report_out_option_and_metrics(short_run, tmp_path):
    report = write_run_report(short_run, tmp_path / "custom")
    assert report.markdown == tmp_path / "custom" / "REPORT.md"
    assert all(path.is_file() for path in report.figures)
    assert tuple(report.metrics) == METRIC_KEYS
    record = RunRecord.load(short_run)
    assert report.metrics == run_metrics(record)
    assert report.metrics["penetrating_frames"] == 0


def test_rms_joint_acceleration_of_a_parabola():
    t = np.linspace(0.0, 1.0, 101)
    q = np.stack([0.5 * 3.0 * t ** 2, np.zeros_like(t)], axis=1)  # q'' = 3 and 0
    record = RunRecord(t=t, q=q, joint_names=["a", "b"], task_names=[],
                       x_ref=np.zeros((101, 0, 3)), x=np.zeros((101, 0, 3)), pair_names=[],
                       pair_distance=np.zeros((101, 0)), step_time_s=np.full(101, 1e-3),
                       method="clik", model_path="m", motion_path="synthetic:x", params={})
    assert rms_joint_acceleration(record) == pytest.approx(3.0 / np.sqrt(2.0))


@pytest.mark.parametrize("content", [b"not an npz", None])
def test_bad_run_file_exits_2_with_one_line(tmp_path, capsys, content):
    path = tmp_path / "bad.npz"
    if content is not None:
        path.write_bytes(content)
    assert main(["report", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cclik-drake report: error:")
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "bad_report").exists()


def test_npz_without_required_keys_exits_2(tmp_path, capsys):
    path = tmp_path / "partial.npz"
    np.savez(path, t=np.arange(3.0))
    assert main(["report", str(path)]) == 2
    assert "missing required key" in capsys.readouterr().err
