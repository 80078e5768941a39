"""Tests of cclik_drake.motion.descriptors and of the package's public names."""

from __future__ import annotations

import subprocess
import sys

import cclik_drake.motion as motion
from cclik_drake.motion.descriptors import DESCRIPTORS, SEGMENTS


def test_segments_form_a_tree_over_the_descriptors_parents_first():
    assert DESCRIPTORS[0] == "waist"
    assert len(DESCRIPTORS) == 8
    seen = {"waist"}
    for parent, child in SEGMENTS:
        assert parent in seen
        assert child not in seen
        seen.add(child)
    assert seen == set(DESCRIPTORS)


def test_public_names_exist():
    for name in motion.__all__:
        assert hasattr(motion, name), name


def test_readers_do_not_import_scipy_signal_or_the_multibody_plant():
    code = ("import sys, cclik_drake.motion; "
            "print('scipy.signal' in sys.modules, 'pydrake.multibody.plant' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True)
    assert result.stdout.split() == ["False", "False"]
