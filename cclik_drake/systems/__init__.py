"""Drake systems of cclik_drake: the constrained CLIK controller and its helpers."""

from cclik_drake.systems.constrained_clik import (
    ConstrainedClik,
    ConstrainedClikConfig,
    make_constrained_clik,
)
from cclik_drake.systems.kinematics_monitor import KinematicsMonitor
from cclik_drake.systems.meshcat_overlay import MeshcatOverlay
from cclik_drake.systems.robot_kinematics import PairDistances, RobotKinematics, TaskKinematics

__all__ = [
    "ConstrainedClik",
    "ConstrainedClikConfig",
    "KinematicsMonitor",
    "MeshcatOverlay",
    "PairDistances",
    "RobotKinematics",
    "TaskKinematics",
    "make_constrained_clik",
]
