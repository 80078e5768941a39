"""Shared pytest fixtures."""

from __future__ import annotations

import pytest

from cclik_drake.paths import motions_dir


@pytest.fixture(scope="session")
def shared_motions():
    """Path of the shared real-mocap folder; skips the test when it is absent."""
    folder = motions_dir()
    if not folder.is_dir():
        pytest.skip(f"shared motion clips not found at {folder} (set CCLIK_MOTIONS_DIR)")
    return folder
