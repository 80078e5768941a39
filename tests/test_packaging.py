"""The wheel: built from the checkout, installed into a fresh virtual environment (not
editable), and run from an empty folder, so the installed package must find its own robot.

Needs the package index or pip's cache for the dependencies (drake is a large download
the first time; the ``make`` set-up has normally cached it).
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cclik_drake.paths import PROJECT_ROOT
from cclik_drake.run_record import RunRecord

pytestmark = pytest.mark.slow

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _run(cmd: list[str], *, cwd: Path, env: dict[str, str], timeout: float = 900) -> str:
    """Run ``cmd``, failing the test with its output when it fails."""
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, check=False)
    assert done.returncode == 0, (f"{' '.join(map(str, cmd))} exited {done.returncode}\n"
                                  f"stdout:\n{done.stdout[-3000:]}\nstderr:\n"
                                  f"{done.stderr[-3000:]}")
    return done.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv's bin folder, environment) of a fresh venv holding the built wheel."""
    if not (PROJECT_ROOT / "pyproject.toml").is_file():
        pytest.skip("not a source checkout: no pyproject.toml to build")
    root = tmp_path_factory.mktemp("wheel")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    dist = root / "dist"
    # sdist first, then the wheel from the unpacked sdist (python -m build's default), so
    # MANIFEST.in is checked too and no stale build/ folder of the checkout is reused.
    _run([sys.executable, "-m", "build", "--outdir", str(dist), str(PROJECT_ROOT)],
         cwd=root, env=env)
    wheels = sorted(dist.glob("cclik_drake-*.whl"))
    assert len(wheels) == 1, list(dist.iterdir())
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], cwd=root, env=env)
    bin_dir = venv / "bin"
    _run([str(bin_dir / "python"), "-m", "pip", "install", "--quiet", str(wheels[0])],
         cwd=root, env=env)
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    return wheels[0], bin_dir, env


def test_wheel_ships_every_file_under_models_and_the_scenarios(installed):
    wheel, _, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    models = [p for p in (PROJECT_ROOT / "models").rglob("*") if p.is_file()
              and "__pycache__" not in p.parts and not p.name.startswith(".")]
    assert models
    for path in models:
        rel = path.relative_to(PROJECT_ROOT).as_posix()
        assert f"cclik_drake/_data/{rel}" in names, rel
    for path in (PROJECT_ROOT / "diagrams").glob("*.yaml"):
        assert f"cclik_drake/_data/diagrams/{path.name}" in names, path.name


def test_installed_package_is_not_the_checkout(installed):
    _, bin_dir, env = installed
    out = _run([str(bin_dir / "python"), "-c",
                "import cclik_drake.paths as p; print(p.__file__); print(p.DEFAULT_MODEL_PATH)"],
               cwd=bin_dir, env=env).split("\n")
    venv = bin_dir.parent.resolve()
    module, model = Path(out[0]).resolve(), Path(out[1])
    assert venv in module.parents and PROJECT_ROOT not in module.parents
    assert venv in model.resolve().parents and model.is_file()
    assert model.read_bytes() == (PROJECT_ROOT / "models/sdf/asimo.sdf").read_bytes()


def test_retarget_and_demo_run_from_an_empty_folder(installed, tmp_path):
    _, bin_dir, env = installed
    work = tmp_path / "empty"
    work.mkdir()
    exe = str(bin_dir / "cclik-drake")

    printed = _run([exe, "retarget", "default", "--out", "X.npz"], cwd=work, env=env)
    assert "wrote X.npz" in printed
    record = RunRecord.load(work / "X.npz")
    assert record.method == "constrained_qp"  # the default method
    assert record.duration == pytest.approx(12.0, abs=0.01)  # the whole embedded motion
    assert np.all(np.isfinite(record.q)) and record.q.shape[0] == record.t.size
    assert np.all(record.q >= record.q_lower - 1e-9) and np.all(record.q <= record.q_upper + 1e-9)
    assert Path(record.model_path).name == "asimo.sdf"
    assert bin_dir.parent.resolve() in Path(record.model_path).resolve().parents

    # --duration keeps the demo (two methods with servos) short; the path is the same.
    printed = _run([exe, "demo", "--no-meshcat", "--duration", "2"], cwd=work, env=env)
    assert "Method 'constrained_qp'" in printed and "Method 'clik'" in printed
    out = work / "demo_output"
    run, clik = RunRecord.load(out / "RUN.npz"), RunRecord.load(out / "RUN_clik.npz")
    assert run.method == "constrained_qp" and clik.method == "clik"
    assert run.q_measured is not None and np.all(np.isfinite(run.q_measured))
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == 5, pngs
    assert all(p.read_bytes()[:8] == _PNG_MAGIC for p in pngs)
    assert not (out / "replay.html").exists()  # --no-meshcat: no replay

    # The shipped scenarios resolve from the empty folder too.
    printed = _run([exe, "scenario", "list", "diagrams/default.yaml"], cwd=work, env=env)
    assert "DefaultMotion" in printed
    assert sorted(p.name for p in work.iterdir()) == ["X.npz", "demo_output"]


def test_installed_wheel_has_the_compiled_kernels(installed):
    """The wheel carries core/_kernels (compiled at build; the step's fast path)."""
    wheel, bin_dir, env = installed
    assert any(name.startswith("cclik_drake/core/_kernels") and name.endswith(".so")
               for name in zipfile.ZipFile(wheel).namelist())
    out = _run([str(bin_dir / "python"), "-c",
                "from cclik_drake.core import kernels; print(kernels.available)"],
               cwd=bin_dir, env=env)
    assert out.strip().endswith("True")
