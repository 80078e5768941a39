"""Nothing lost: outputs of ``retarget``, ``demo`` and ``scenario run`` are atomic.

An exception or Ctrl-C (``KeyboardInterrupt``) during the run or in the middle of
writing a file leaves no partial or temporary file, and an older output file at the
same path survives whole. A bad output path fails at once with one line, exit 2.
"""

from __future__ import annotations

import errno

import pytest

from cclik_drake import atomic_io, cli, runner
from cclik_drake.atomic_io import atomic_write_text
from cclik_drake.exceptions import OutputFileError
from cclik_drake.run_record import RunRecord


def _argv(entry: str, out_dir, tmp_path) -> tuple[list[str], object]:
    """Arguments of a short run of ``entry`` writing into ``out_dir``, and its output."""
    if entry == "retarget":
        out = out_dir / "RUN.npz"
        return ["retarget", "default", "--out", str(out), "--duration", "0.3",
                "--no-progress"], out
    if entry == "scenario_run":
        scenario = tmp_path / "scenario.yaml"
        scenario.write_text("duration: 0.3\nreference: {settle_time: 0.2}\n")
        out = out_dir / "RUN.npz"
        return ["scenario", "run", str(scenario), "--out", str(out), "--no-progress"], out
    assert entry == "demo"
    out = out_dir / "demo"
    return ["demo", "--out", str(out), "--duration", "0.3", "--no-meshcat", "--no-servo",
            "--no-progress"], out / "RUN.npz"


def _half_written_then(error: BaseException):
    """A stand-in for ``atomic_io.write_npz`` that writes half a file, then fails."""
    real = atomic_io.write_npz

    def save(file, arrays):
        real(file, arrays)
        with open(file, "r+b") as handle:
            handle.truncate(handle.seek(0, 2) // 2)
        raise error

    return save


def _files(folder) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


@pytest.mark.parametrize("error, code, words", [
    (KeyboardInterrupt(), 130, "interrupted"),
    (OSError(errno.ENOSPC, "No space left on device"), 2, "No space left on device"),
])
@pytest.mark.parametrize("entry", ["retarget", "scenario_run", "demo"])
def test_failure_in_the_middle_of_the_save_leaves_no_partial_file(
        entry, error, code, words, tmp_path, monkeypatch, capsys):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    argv, target = _argv(entry, out_dir, tmp_path)
    monkeypatch.setattr(atomic_io, "write_npz", _half_written_then(error))
    assert cli.main(argv) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert code == 130 or str(target) in err[0]  # the error names the file
    assert _files(out_dir) == []  # no partial RUN.npz, no temporary file


@pytest.mark.parametrize("entry", ["retarget", "scenario_run"])
def test_an_older_output_survives_a_failed_save(entry, tmp_path, monkeypatch, capsys):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    argv, target = _argv(entry, out_dir, tmp_path)
    assert cli.main(argv) == 0
    before = target.read_bytes()
    monkeypatch.setattr(atomic_io, "write_npz", _half_written_then(KeyboardInterrupt()))
    assert cli.main(argv) == 130
    assert target.read_bytes() == before
    RunRecord.load(target)  # still a complete, valid record
    assert _files(out_dir) == [target.name]
    capsys.readouterr()


class _InterruptedSimulator(runner.Simulator):
    """A Simulator whose user presses Ctrl-C 0.2 s into the run."""

    def AdvanceTo(self, boundary_time):  # noqa: N802 - Drake's name
        if boundary_time > 0.2:
            raise KeyboardInterrupt
        return super().AdvanceTo(boundary_time)


@pytest.mark.parametrize("entry", ["retarget", "scenario_run", "demo"])
def test_ctrl_c_during_the_run_writes_nothing(entry, tmp_path, monkeypatch, capsys):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    argv, _ = _argv(entry, out_dir, tmp_path)
    monkeypatch.setattr(runner, "Simulator", _InterruptedSimulator)
    assert cli.main(argv) == 130
    assert capsys.readouterr().err.strip().splitlines() == [
        f"cclik-drake {argv[0]}: interrupted"]
    assert _files(out_dir) == []


def test_ctrl_c_while_the_demo_writes_plots_keeps_the_finished_files_whole(
        tmp_path, monkeypatch, capsys):
    import matplotlib.figure

    out_dir = tmp_path / "out"
    out_dir.mkdir()
    argv, _ = _argv("demo", out_dir, tmp_path)
    real = matplotlib.figure.Figure.savefig
    calls = []

    def savefig(self, fname, *args, **kwargs):
        calls.append(fname)
        if len(calls) == 2:  # the second plot: half written, then Ctrl-C
            real(self, fname, *args, **kwargs)
            with open(fname, "r+b") as handle:
                handle.truncate(100)
            raise KeyboardInterrupt
        return real(self, fname, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    assert cli.main(argv) == 130
    capsys.readouterr()
    written = _files(out_dir)
    assert "demo/RUN.npz" in written and "demo/RUN_clik.npz" in written
    assert not [name for name in written if "/." in name]  # no temporary file
    for name in ("RUN.npz", "RUN_clik.npz"):
        RunRecord.load(out_dir / "demo" / name)
    pngs = [name for name in written if name.endswith(".png")]
    assert len(pngs) == 1  # the first plot is complete, the second never appeared
    assert (out_dir / pngs[0]).read_bytes().startswith(b"\x89PNG")


@pytest.mark.parametrize("argv_out", [
    ("retarget", "default", "--out", "{dir}"),
    ("retarget", "default", "--out", "{file}/RUN.npz"),
    ("scenario", "run", "{scenario}", "--out", "{dir}"),
    ("demo", "--no-meshcat", "--out", "{file}/demo"),
    ("demo", "--no-meshcat", "--out", "{file}"),
    ("demo", "--html", "{file}/replay.html"),
])
def test_bad_output_path_fails_before_the_run(argv_out, tmp_path, monkeypatch, capsys):
    folder = tmp_path / "existing_folder"
    folder.mkdir()
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    scenario = tmp_path / "s.yaml"
    scenario.write_text("duration: 0.2\n")
    argv = [a.format(dir=folder, file=blocker, scenario=scenario) for a in argv_out]

    def no_run(*args, **kwargs):
        raise AssertionError("simulated despite an unusable output path")

    monkeypatch.setattr(runner, "run_scenario", no_run)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("existing_folder" in err[0] or "a_file" in err[0]), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "existing_folder", "s.yaml"]
    assert list(folder.iterdir()) == []


def test_atomic_write_errors_are_one_line_output_file_errors(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(OutputFileError, match="a_file is not a folder") as info:
        atomic_write_text(blocker / "sub" / "out.txt", "hello")
    assert isinstance(info.value, OSError)  # still an OSError for older callers
    with pytest.raises(OutputFileError, match="is a folder"):
        atomic_write_text(tmp_path, "hello")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]

