"""The controller of a method name: ConstrainedClik for the core methods, DrakeDiffIk for
``drake_diffik``; and its robot model, loaded once per run and shared."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from pydrake.planning import SceneGraphCollisionChecker
from pydrake.systems.framework import Diagram

from cclik_drake.controller_config import DRAKE_DIFFIK, ConstrainedClikConfig
from cclik_drake.model import Obstacle, RobotModel, load_robot_model
from cclik_drake.robot_description import RobotDescription
from cclik_drake.systems.constrained_clik import ConstrainedClik
from cclik_drake.systems.controller_base import JointPositionController
from cclik_drake.systems.drake_diffik import DrakeDiffIk, make_diffik_collision_checker

__all__ = ["ControllerModel", "load_controller_model", "make_controller"]


class ControllerModel(NamedTuple):
    """The robot model a controller computes with, to share within a run.

    The run's reference scaling, its settling controller, its controller and its
    kinematics monitors all use it (each system keeps its own contexts of
    ``robot_diagram``). It is a diagram of its own, outside the scenario diagram.

    Attributes:
        robot_diagram: The robot's plant and scene graph.
        robot: Handles of that plant.
        checker: ``drake_diffik``'s collision checker, which owns ``robot_diagram``
            (None for the core methods).
    """

    robot_diagram: Diagram
    robot: RobotModel
    checker: SceneGraphCollisionChecker | None = None


def load_controller_model(*, config: ConstrainedClikConfig,
                          model_path: str | Path | RobotDescription | None = None,
                          obstacles: Sequence[Obstacle] = ()) -> ControllerModel:
    """Load the robot model of ``config``'s controller once (see :class:`ControllerModel`).

    ``drake_diffik`` gets its collision checker's ``RobotDiagram``; the core methods a
    plain robot diagram (:func:`~cclik_drake.model.load_robot_model`).
    """
    if config.method.name == DRAKE_DIFFIK:
        checker, robot = make_diffik_collision_checker(model_path=model_path,
                                                       obstacles=obstacles)
        return ControllerModel(robot_diagram=checker.model(), robot=robot, checker=checker)
    robot_diagram, robot = load_robot_model(model_path=model_path, obstacles=obstacles)
    return ControllerModel(robot_diagram=robot_diagram, robot=robot)


def make_controller(*, config: ConstrainedClikConfig,
                    model_path: str | Path | RobotDescription | None = None,
                    obstacles: Sequence[Obstacle] = (),
                    q_initial: np.ndarray | None = None,
                    model: ControllerModel | None = None) -> JointPositionController:
    """Build the controller of ``config.method.name``.

    Args:
        config: Controller parameters (validated by the controller).
        model_path: Robot model; default the bundled model.
        obstacles: Environment obstacles welded to the world.
        q_initial: (n,) initial joint positions; default the model's neutral pose.
        model: The robot model to share, from :func:`load_controller_model` with the
            same method kind, model and obstacles; None loads one.

    Returns:
        A :class:`DrakeDiffIk` for ``"drake_diffik"``, else a :class:`ConstrainedClik`;
        ``controller.robot`` holds the handles of its robot.
    """
    if model is None:
        model = load_controller_model(config=config, model_path=model_path,
                                      obstacles=obstacles)
    if config.method.name == DRAKE_DIFFIK:
        if model.checker is None:
            raise ValueError("make_controller: drake_diffik needs a model with its checker "
                             "(load_controller_model with the drake_diffik config)")
        return DrakeDiffIk(config=config, q_initial=q_initial,
                           checker_model=(model.checker, model.robot))
    return ConstrainedClik(robot_diagram=model.robot_diagram, robot=model.robot, config=config,
                           q_initial=q_initial)
