"""Fixtures of the online tests: the robot's dimensions and the default clip."""

from __future__ import annotations

import pytest

from cclik_drake.motion.default_motion import default_motion_clip


@pytest.fixture(scope="session")
def robot_dims():
    """Neutral descriptor positions of the bundled robot."""
    from cclik_drake.model import load_robot_model
    from cclik_drake.runner import robot_dimensions

    _, robot = load_robot_model()
    return robot_dimensions(robot)


@pytest.fixture(scope="session")
def default_clip():
    """The embedded default motion at 60 Hz."""
    return default_motion_clip()
