"""Tests of the cclik_drake.core package boundary."""

import subprocess
import sys

import cclik_drake.core


def test_importing_core_does_not_import_pydrake():
    code = (
        "import sys\n"
        "import cclik_drake.core\n"
        "import cclik_drake.core.methods\n"
        "assert 'pydrake' not in sys.modules, sorted(m for m in sys.modules if 'drake' in m)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_all_names_are_exported():
    for name in cclik_drake.core.__all__:
        assert hasattr(cclik_drake.core, name), name
    assert len(set(cclik_drake.core.__all__)) == len(cclik_drake.core.__all__)
