"""Build hooks: ship the top-level data folders inside the package, and compile the per-step
kernels (all else is pyproject.toml).

The C++ kernels (``cclik_drake/core/_kernels.cpp``, pybind11) make the controller step
faster; the numpy code they mirror is the reference and the fallback. They link DAQP, the
QP solver the ``daqp`` package wraps, from its C sources in ``third_party/daqp`` (MIT; the
version the ``daqp`` requirement pins), compiled with the flags of that package's build. If
they cannot be compiled (no C++ compiler), the install goes on without them and says so
(``cclik_drake.core.kernels.available`` is then False).

``models/`` (every file under it) and ``diagrams/*.yaml`` stay the source; a wheel gets a
copy as ``cclik_drake/_data/models/...`` and ``cclik_drake/_data/diagrams/...``, which
:mod:`cclik_drake.paths` prefers when present. An editable install gets no copy: it reads
the checkout's folders. ``MANIFEST.in`` puts the same folders in the sdist.
"""

from __future__ import annotations

from pathlib import Path

from pybind11.setup_helpers import Pybind11Extension
from setuptools import setup
from setuptools.command.build_ext import build_ext
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
DATA_PACKAGE_DIR = Path("cclik_drake", "_data")
# (folder, glob) pairs copied to DATA_PACKAGE_DIR/<folder>/...
DATA_TREES = (("models", "**/*"), ("diagrams", "*.yaml"))


def data_files() -> list[Path]:
    """Files to ship, relative to the project root (hidden files and caches left out)."""
    files = []
    for folder, pattern in DATA_TREES:
        for path in sorted((ROOT / folder).glob(pattern)):
            rel = path.relative_to(ROOT)
            if path.is_file() and not any(p.startswith(".") or p == "__pycache__"
                                          for p in rel.parts):
                files.append(rel)
    return files


class BuildPyWithData(build_py):
    """``build_py`` that also copies :func:`data_files` into the built package."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        for rel in data_files():
            target = Path(self.build_lib) / DATA_PACKAGE_DIR / rel
            self.mkpath(str(target.parent))
            self.copy_file(str(ROOT / rel), str(target))

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = super().get_outputs(include_bytecode)
        if getattr(self, "editable_mode", False):
            return outputs
        return outputs + [str(Path(self.build_lib) / DATA_PACKAGE_DIR / rel)
                          for rel in data_files()]


DAQP_DIR = Path("third_party", "daqp")
# The C flags of the daqp package's own build (its setup.py), without its timing (-DPROFILING).
DAQP_CFLAGS = ["-O3", "-fPIC", "-fassociative-math", "-fno-signed-zeros", "-fno-trapping-math"]


class OptionalBuildExt(build_ext):
    """``build_ext`` that compiles DAQP's C sources for the kernels (as C, with their own
    flags), and warns instead of failing when the kernels cannot be compiled."""

    def build_extension(self, ext) -> None:
        try:
            sources = sorted(str(p) for p in (ROOT / DAQP_DIR / "src").glob("*.c"))
            ext.extra_objects = self.compiler.compile(
                sources, output_dir=self.build_temp,
                include_dirs=[str(ROOT / DAQP_DIR / "include")], extra_postargs=DAQP_CFLAGS)
            super().build_extension(ext)
        except Exception as error:  # no compiler, or it failed: the numpy path remains
            self.warn(f"cclik_drake: could not compile {ext.name} ({error}); the controller "
                      "step uses its numpy reference (slower, same results)")


KERNELS = Pybind11Extension(
    "cclik_drake.core._kernels", ["cclik_drake/core/_kernels.cpp"], cxx_std=17,
    include_dirs=[str(DAQP_DIR / "include")], extra_compile_args=["-O2"])

setup(cmdclass={"build_py": BuildPyWithData, "build_ext": OptionalBuildExt},
      ext_modules=[KERNELS])
