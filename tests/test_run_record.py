"""Tests of the RUN.npz format: round trip, atomicity, validation and the summary numbers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cclik_drake import atomic_io
from cclik_drake.exceptions import InputFileError
from cclik_drake.run_record import OPTIONAL_KEYS, REQUIRED_KEYS, RunRecord, RunRecordError
from cclik_drake.run_summary import format_summary, summarize


def make_record(n: int = 50, *, optional: bool = True, seed: int = 0) -> RunRecord:
    """A small, fully populated record with seeded random content."""
    rng = np.random.default_rng(seed)
    nq, nt, npairs = 4, 3, 2
    t = np.arange(n) / 60.0
    q = 0.3 * rng.standard_normal((n, nq))
    x_ref = rng.standard_normal((n, nt, 3))
    x = x_ref + 0.01 * rng.standard_normal((n, nt, 3))
    d = 0.05 + 0.02 * rng.standard_normal((n, npairs))
    extras = {}
    if optional:
        extras = dict(
            q_measured=q + 1e-3,
            pair_distance_measured=d - 1e-3,
            x_measured=x + 2e-3,
            q_lower=-np.ones(nq),
            q_upper=np.ones(nq),
            w_diag=np.ones((n, nq)),
            clamp_count=np.zeros(n, dtype=np.int64),
        )
    return RunRecord(
        t=t, q=q,
        joint_names=[f"j{i}" for i in range(nq)],
        task_names=["waist", "left_wrist", "right_wrist"],
        x_ref=x_ref, x=x,
        pair_names=["l_hand/box|torso/box", "l_hand/box|r_hand/box"],
        pair_distance=d,
        step_time_s=np.full(n, 1e-3),
        method="hybrid",
        model_path="models/sdf/asimo.sdf",
        motion_path="synthetic:default",
        params={"alpha": 50.0, "beta": 2, "names": ["a", "b"], "np": np.float64(0.5)},
        **extras,
    )


@pytest.mark.parametrize("optional", [True, False])
def test_round_trip_equal(tmp_path: Path, optional: bool) -> None:
    record = make_record(optional=optional)
    path = record.save(tmp_path / "RUN.npz")
    assert path == tmp_path / "RUN.npz" and path.is_file()
    loaded = RunRecord.load(path)
    assert loaded == record
    assert loaded.params["np"] == 0.5 and loaded.params["names"] == ["a", "b"]
    assert isinstance(loaded.method, str) and loaded.method == "hybrid"
    # Only RUN.npz in the folder: no leftover temporary, no doubled ".npz".
    assert [p.name for p in tmp_path.iterdir()] == ["RUN.npz"]


def test_inequality() -> None:
    a, b = make_record(), make_record()
    assert a == b
    b.q[3, 1] += 1e-6
    assert a != b
    c = make_record()
    c.q_measured = None
    assert a != c


def test_plain_npz_without_pickle(tmp_path: Path) -> None:
    make_record().save(tmp_path / "RUN.npz")
    with np.load(tmp_path / "RUN.npz", allow_pickle=False) as data:
        assert set(data.files) == set(REQUIRED_KEYS) | set(OPTIONAL_KEYS)
        for key in data.files:
            arr = data[key]
            assert arr.dtype != object, key
        assert data["method"].shape == () and data["method"].dtype.kind == "U"
        assert data["joint_names"].dtype.kind == "U"
        assert data["joint_names"].tolist() == ["j0", "j1", "j2", "j3"]
        assert data["q"].shape == (50, 4)
        assert data["x"].shape == (50, 3, 3)


def test_only_required_keys_without_optionals(tmp_path: Path) -> None:
    make_record(optional=False).save(tmp_path / "RUN.npz")
    with np.load(tmp_path / "RUN.npz", allow_pickle=False) as data:
        assert sorted(data.files) == sorted(REQUIRED_KEYS)


def test_name_without_npz_suffix_is_kept(tmp_path: Path) -> None:
    path = make_record().save(tmp_path / "run.data")
    assert path.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.data"]
    assert RunRecord.load(path) == make_record()


def test_failing_writer_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(file, arrays):
        Path(file).write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(atomic_io, "write_npz", broken)
    with pytest.raises(OSError, match="disk full"):
        make_record().save(tmp_path / "RUN.npz")
    assert list(tmp_path.iterdir()) == []


def test_failing_writer_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    old = make_record(seed=1)
    old.save(tmp_path / "RUN.npz")

    def broken(file, arrays):
        raise OSError("disk full")

    monkeypatch.setattr(atomic_io, "write_npz", broken)
    with pytest.raises(OSError):
        make_record(seed=2).save(tmp_path / "RUN.npz")
    assert [p.name for p in tmp_path.iterdir()] == ["RUN.npz"]
    monkeypatch.undo()
    assert RunRecord.load(tmp_path / "RUN.npz") == old


def test_invalid_record_is_not_written(tmp_path: Path) -> None:
    record = make_record()
    record.x = record.x[:, :2]
    with pytest.raises(RunRecordError, match=r"\[x\]"):
        record.save(tmp_path / "RUN.npz")
    assert list(tmp_path.iterdir()) == []


def _rewrite(path: Path, **changes) -> None:
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    np.savez_compressed(path, **arrays)


def test_load_missing_q(tmp_path: Path) -> None:
    path = tmp_path / "RUN.npz"
    make_record().save(path)
    _rewrite(path, q=None)
    with pytest.raises(InputFileError) as info:
        RunRecord.load(path)
    assert info.value.field == "q"
    assert str(path) in str(info.value) and "'q'" in str(info.value)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("q", np.zeros((50, 5))),
        ("x_ref", np.zeros((50, 3))),
        ("pair_distance", np.zeros((49, 2))),
        ("t", np.zeros((50, 1))),
        ("q_upper", np.ones(3)),
        ("joint_names", np.arange(4)),
        ("method", np.array(["a", "b"])),
    ],
)
def test_load_wrong_shape_names_key(tmp_path: Path, key: str, value: np.ndarray) -> None:
    path = tmp_path / "RUN.npz"
    make_record().save(path)
    _rewrite(path, **{key: value})
    with pytest.raises(InputFileError) as info:
        RunRecord.load(path)
    assert info.value.field == key
    assert str(path) in str(info.value)


def test_load_non_finite_q(tmp_path: Path) -> None:
    path = tmp_path / "RUN.npz"
    record = make_record()
    record.save(path)
    q = record.q.copy()
    q[7, 2] = np.nan
    _rewrite(path, q=q)
    with pytest.raises(InputFileError, match="non-finite") as info:
        RunRecord.load(path)
    assert info.value.field == "q"


def test_load_bad_files(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="not found"):
        RunRecord.load(tmp_path / "absent.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not a zip archive")
    with pytest.raises(InputFileError, match="npz"):
        RunRecord.load(junk)
    path = tmp_path / "RUN.npz"
    make_record().save(path)
    _rewrite(path, params=np.array("[1, 2]"))
    with pytest.raises(InputFileError) as info:
        RunRecord.load(path)
    assert info.value.field == "params"


def test_object_array_rejected(tmp_path: Path) -> None:
    path = tmp_path / "RUN.npz"
    make_record().save(path)
    _rewrite(path, task_names=np.array(["a", 1, None], dtype=object))
    with pytest.raises(InputFileError) as info:
        RunRecord.load(path)
    assert info.value.field == "task_names"


def test_unknown_keys_ignored(tmp_path: Path) -> None:
    path = tmp_path / "RUN.npz"
    make_record().save(path)
    _rewrite(path, future_key=np.arange(3))
    assert RunRecord.load(path) == make_record()


def test_validate_rejects_inconsistent_fields() -> None:
    record = make_record()
    record.q_upper = None
    with pytest.raises(RunRecordError):
        record.validate()
    record = make_record()
    record.t = record.t[::-1].copy()
    with pytest.raises(RunRecordError, match="increasing"):
        record.validate()
    record = make_record()
    record.params = {"f": object()}
    with pytest.raises(RunRecordError, match="params"):
        record.validate()
    record = make_record()
    record.joint_names = np.array(["a", "a", "b", "c"])
    with pytest.raises(RunRecordError, match="unique"):
        record.validate()


def _hand_record() -> RunRecord:
    """10 frames at 0.1 s, 2 joints, 2 tasks, 2 pairs; every number known by hand."""
    n = 10
    t = 0.1 * np.arange(n)
    q = np.zeros((n, 2))
    q[:, 0] = 0.1 * np.arange(n)  # 1 rad/s
    q[4, 1] = 0.5  # step: 0.5 rad in 0.1 s -> 5 rad/s, and beyond the 0.4 upper limit
    q[5, 1] = 0.4 + 1e-12  # within the 1e-9 tolerance: not a violation
    x_ref = np.zeros((n, 2, 3))
    x = np.zeros((n, 2, 3))
    x[:, 0, 0] = 0.03  # task 0: 3 cm off everywhere -> RMS 0.03
    x[:5, 1, 2] = 0.04  # task 1: 4 cm in half the frames -> RMS sqrt(0.5) * 0.04
    d = np.full((n, 2), 0.1)
    d[2, 0] = -0.01
    d[3, 0] = -0.02
    d[3, 1] = -0.005
    d[8, 1] = -0.03  # the minimum: pair 1 at t = 0.8
    dm = np.full((n, 2), 0.1)
    dm[6, 0] = -0.001
    steps = np.linspace(0.001, 0.010, n)
    return RunRecord(
        t=t, q=q, joint_names=["a", "b"], task_names=["left_wrist", "right_wrist"],
        x_ref=x_ref, x=x, pair_names=["p/0|q/0", "p/1|q/1"], pair_distance=d,
        step_time_s=steps, method="clik", model_path="m.sdf", motion_path="m.bvh",
        params={}, pair_distance_measured=dm,
        q_lower=np.array([-1.0, -0.4]), q_upper=np.array([1.0, 0.4]),
    )


def test_summary_by_hand() -> None:
    record = _hand_record()
    s = summarize(record)
    assert s.frames == 10
    assert s.duration == pytest.approx(0.9)
    assert s.penetrating_frames == 3  # frames 2, 3, 8
    assert s.penetrating_percent == pytest.approx(30.0)
    assert s.min_distance == pytest.approx(-0.03)
    assert s.min_distance_pair == "p/1|q/1"
    assert s.min_distance_time == pytest.approx(0.8)
    assert s.rms_deviation_by_task["left_wrist"] == pytest.approx(0.03)
    assert s.rms_deviation_by_task["right_wrist"] == pytest.approx(math.sqrt(0.5) * 0.04)
    overall = math.sqrt((10 * 0.03**2 + 5 * 0.04**2) / 20)
    assert s.rms_deviation == pytest.approx(overall)
    assert s.joint_limit_violations == 1
    assert s.max_limit_violation == pytest.approx(0.1)
    assert s.peak_qdot == pytest.approx(5.0)
    assert s.peak_qdot_joint == "b"
    steps = record.step_time_s
    assert s.step_time_median == pytest.approx(0.0055)
    # p99 by hand: linear interpolation at rank 0.99 * (n - 1) = 8.91 of the sorted steps.
    assert s.step_time_p99 == pytest.approx(steps[8] + 0.91 * (steps[9] - steps[8]))
    assert s.real_time_factor == pytest.approx(0.9 / steps.sum())
    assert s.measured is not None
    assert s.measured.penetrating_frames == 1
    assert s.measured.penetrating_percent == pytest.approx(10.0)
    assert s.measured.min_distance == pytest.approx(-0.001)
    assert s.measured.min_distance_pair == "p/0|q/0"
    assert s.measured.min_distance_time == pytest.approx(0.6)


def test_summary_without_optionals_and_pairs() -> None:
    record = _hand_record()
    record.q_lower = record.q_upper = None
    record.pair_distance_measured = None
    record.pair_names = np.zeros((0,), "<U1")
    record.pair_distance = np.zeros((10, 0))
    record.validate()
    s = summarize(record)
    assert s.joint_limit_violations is None and s.measured is None
    assert s.penetrating_frames == 0 and math.isnan(s.min_distance)
    text = format_summary(s)
    assert "no collision pairs" in text and "not recorded" in text


def test_format_summary_paragraph() -> None:
    text = format_summary(summarize(_hand_record()))
    assert "\n" not in text
    for piece in ("'clik'", "10 frames", "3 of 10 frames penetrating", "30.0%", "-3.00 cm",
                  "p/1|q/1", "Measured pose", "in 1 frame (", "5.00 rad/s", "real-time factor"):
        assert piece in text, piece


def test_single_frame_record(tmp_path: Path) -> None:
    record = make_record(n=1)
    record.save(tmp_path / "RUN.npz")
    s = summarize(RunRecord.load(tmp_path / "RUN.npz"))
    assert s.frames == 1 and s.duration == 0.0 and s.peak_qdot == 0.0


def test_servo_tracking_summary_by_hand() -> None:
    record = make_record()
    servo = summarize(record).servo_tracking
    assert servo is not None
    assert servo.joint_rms == pytest.approx(1e-3)
    assert servo.joint_max == pytest.approx(1e-3)
    # x_measured = x + 2e-3 in each coordinate: |dev| = 2e-3·√3 everywhere.
    assert servo.cartesian_rms == pytest.approx(2e-3 * np.sqrt(3))
    assert servo.cartesian_max == pytest.approx(2e-3 * np.sqrt(3))
    assert "Servo tracking error" in format_summary(summarize(record))
    assert summarize(make_record(optional=False)).servo_tracking is None


def test_npz_members_deflate_only_where_it_pays(tmp_path: Path) -> None:
    """write_npz deflates what compresses (names, constant columns) and stores what does
    not (noise-like floats); numpy reads both back exactly."""
    import zipfile

    rng = np.random.default_rng(0)
    arrays = {"noise": rng.normal(size=(4000, 14)), "ones": np.ones((4000, 14)),
              "names": np.array(["left_wrist", "right_wrist"] * 20), "scalar": np.array(3.5)}
    atomic_io.atomic_write_npz(tmp_path / "x.npz", arrays)
    with zipfile.ZipFile(tmp_path / "x.npz") as archive:
        kinds = {info.filename: info.compress_type for info in archive.infolist()}
    assert kinds["noise.npy"] == zipfile.ZIP_STORED
    assert kinds["ones.npy"] == kinds["names.npy"] == zipfile.ZIP_DEFLATED
    with np.load(tmp_path / "x.npz", allow_pickle=False) as loaded:
        assert sorted(loaded.files) == sorted(arrays)
        for key, value in arrays.items():
            np.testing.assert_array_equal(loaded[key], value)
    assert [p.name for p in tmp_path.iterdir()] == ["x.npz"]
