"""The controller of a method name: ConstrainedClik for the paper's methods, DrakeDiffIk
for ``drake_diffik``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cclik_drake.model import Obstacle, load_robot_model
from cclik_drake.systems.constrained_clik import ConstrainedClik, ConstrainedClikConfig
from cclik_drake.systems.controller_base import JointPositionController
from cclik_drake.systems.drake_diffik import DRAKE_DIFFIK, DrakeDiffIk

__all__ = ["make_controller"]


def make_controller(*, config: ConstrainedClikConfig, model_path: str | Path | None = None,
                    obstacles: Sequence[Obstacle] = (),
                    q_initial: np.ndarray | None = None) -> JointPositionController:
    """Build the controller of ``config.method.name`` with its own robot model.

    Args:
        config: Controller parameters (validated by the controller).
        model_path: Robot model; default the bundled model.
        obstacles: Environment obstacles welded to the world.
        q_initial: (n,) initial joint positions; default the model's neutral pose.

    Returns:
        A :class:`DrakeDiffIk` for ``"drake_diffik"``, else a :class:`ConstrainedClik`;
        ``controller.robot`` holds the handles of its robot.
    """
    if config.method.name == DRAKE_DIFFIK:
        return DrakeDiffIk(config=config, model_path=model_path, obstacles=obstacles,
                           q_initial=q_initial)
    robot_diagram, robot = load_robot_model(model_path=model_path, obstacles=obstacles)
    return ConstrainedClik(robot_diagram=robot_diagram, robot=robot, config=config,
                           q_initial=q_initial)
