"""Export formats that learning pipelines read: ``csv`` and ``motion-npz``.

The robot's base pose is computed from the plant (forward kinematics of the base body),
never guessed from joint angles. Every array is in SI units in Drake's world frame W
(z up, metres, radians); see docs/batch.md for the field-by-field description.

Pure numpy (:func:`continuous_quaternions`, :func:`motion_npz_arrays`, :func:`csv_text`)
is separate from the Drake glue (:func:`base_body`, :func:`base_trajectory`).
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from cclik_drake.atomic_io import atomic_write_npz, atomic_write_text
from cclik_drake.exceptions import ConfigError, ModelError

__all__ = [
    "EXPORT_FORMATS",
    "EXPORT_SUFFIXES",
    "ROOT_ROT_ORDER",
    "BaseTrajectory",
    "base_body",
    "base_trajectory",
    "continuous_quaternions",
    "csv_text",
    "motion_npz_arrays",
    "write_exports",
]

EXPORT_FORMATS: tuple[str, ...] = ("csv", "motion-npz")
"""Values of ``--export``."""

EXPORT_SUFFIXES: dict[str, str] = {"csv": ".csv", "motion-npz": ".motion.npz"}
"""File suffix of each export, appended to the clip's output stem."""

ROOT_ROT_ORDER = "xyzw"
"""Component order of ``root_rot`` (scalar last, as Isaac Gym and most motion datasets)."""

# A body lighter than this on the chain from the world is a virtual link of the base
# chain (asimo.sdf's torso_x_link ... torso_pitch_link weigh 1 g) [kg].
_VIRTUAL_LINK_MASS_KG = 1e-2


class BaseTrajectory(NamedTuple):
    """The robot base's pose over a run and the remaining joints.

    Attributes:
        body: Name of the base body (``torso`` for the bundled model).
        position: Base body origin in W, (N, 3) [m].
        quaternion_wxyz: Orientation R_WB as unit quaternions (w, x, y, z), (N, 4).
        base_joints: Names of the joints that move the base (excluded from ``dof_*``).
        dof_names: The other joints, in the record's order.
        dof_index: Their columns in the record's ``q``.
        dof_units: Unit of each of them: ``rad`` (revolute) or ``m`` (prismatic).
    """

    body: str
    position: np.ndarray
    quaternion_wxyz: np.ndarray
    base_joints: tuple[str, ...]
    dof_names: tuple[str, ...]
    dof_index: np.ndarray
    dof_units: tuple[str, ...]


# ------------------------------------------------------------------ pure numpy

def continuous_quaternions(quat: np.ndarray) -> np.ndarray:
    """Flip signs so that consecutive quaternions have a non-negative dot product.

    ``q`` and ``-q`` are the same rotation; a sign-continuous sequence interpolates and
    differentiates correctly. The first quaternion is made to have ``w >= 0``.

    Args:
        quat: (N, 4) unit quaternions (any component order).
    """
    q = np.array(quat, dtype=float, copy=True)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"expected (N, 4) quaternions, got shape {q.shape}")
    if len(q) and q[0, 0] < 0:
        q[0] = -q[0]
    for k in range(1, len(q)):
        if float(q[k] @ q[k - 1]) < 0:
            q[k] = -q[k]
    return q


def _fps(t: np.ndarray) -> float:
    """Sample rate of uniformly spaced times [Hz]; raises when not uniform."""
    if t.size < 2:
        raise ConfigError("an export needs at least 2 frames")
    dt = np.diff(t)
    period = float(np.median(dt))
    if not period > 0 or np.max(np.abs(dt - period)) > 1e-6 + 1e-3 * period:
        raise ConfigError("the run's frames are not uniformly spaced; cannot state an fps")
    return 1.0 / period


def motion_npz_arrays(t: np.ndarray, q: np.ndarray, base: BaseTrajectory
                      ) -> dict[str, np.ndarray]:
    """The ``motion-npz`` fields (plain arrays only: loads with ``allow_pickle=False``)."""
    wxyz = continuous_quaternions(base.quaternion_wxyz)
    xyzw = np.concatenate([wxyz[:, 1:], wxyz[:, :1]], axis=1)
    return {
        "fps": np.array(_fps(np.asarray(t, dtype=float))),
        "root_pos": np.asarray(base.position, dtype=float),
        "root_rot": xyzw,
        "root_rot_order": np.array(ROOT_ROT_ORDER),
        "dof_pos": np.asarray(q, dtype=float)[:, base.dof_index],
        "joint_names": np.array(base.dof_names, dtype=np.str_),
        "root_body": np.array(base.body),
        "time": np.asarray(t, dtype=float),
    }


def csv_text(t: np.ndarray, q: np.ndarray, base: BaseTrajectory) -> str:
    """CSV: ``time``, base position and quaternion (w, x, y, z), then one column per joint.

    The header names every column with its unit, e.g. ``root_x_m``, ``root_qw``,
    ``left_shoulder_pitch_rad``.
    """
    wxyz = continuous_quaternions(base.quaternion_wxyz)
    dof = np.asarray(q, dtype=float)[:, base.dof_index]
    header = (["time_s", "root_x_m", "root_y_m", "root_z_m",
               "root_qw", "root_qx", "root_qy", "root_qz"]
              + [f"{name}_{unit}" for name, unit in zip(base.dof_names, base.dof_units,
                                                        strict=True)])
    data = np.column_stack([np.asarray(t, dtype=float), base.position, wxyz, dof])
    buffer = io.StringIO()
    buffer.write(",".join(header) + "\n")
    np.savetxt(buffer, data, delimiter=",", fmt="%.9g")
    return buffer.getvalue()


# ------------------------------------------------------------------ Drake glue

def base_body(plant, instance):
    """The robot's base body: the first body of real mass on the chain from the world.

    Walks from the world down the joints of ``instance`` while the child body is a
    virtual link (mass below 10 g, one child joint), like asimo.sdf's torso_x ...
    torso_pitch links; a floating-base model's base is its floating body.

    Returns:
        ``(body, base_joint_names)``: the base body and the joints passed on the way.

    Raises:
        ModelError: No unique chain from the world into the model.
    """
    joints = [plant.get_joint(i) for i in plant.GetJointIndices(instance)]
    world = plant.world_body().index()
    from_world = [j for j in joints if j.parent_body().index() == world]
    if len(from_world) != 1:
        floating = [plant.get_body(i) for i in plant.GetFloatingBaseBodies()
                    if plant.get_body(i).model_instance() == instance]
        if len(floating) == 1 and not from_world:
            return floating[0], ()
        raise ModelError(f"cannot find the robot's base: {len(from_world)} joints connect "
                         "the world to the model (expected one chain)")
    chain = [from_world[0]]
    body = from_world[0].child_body()
    while body.default_mass() < _VIRTUAL_LINK_MASS_KG:
        below = [j for j in joints if j.parent_body().index() == body.index()]
        if len(below) != 1:
            break
        chain.append(below[0])
        body = below[0].child_body()
    return body, tuple(j.name() for j in chain if j.num_positions() > 0)


def base_trajectory(q: np.ndarray, joint_names: Sequence[str], robot) -> BaseTrajectory:
    """Forward kinematics of the base body for every frame of ``q``.

    Args:
        q: (N, nq) joint positions in the order of ``joint_names`` (a RUN.npz's ``q``).
        joint_names: The record's joint names.
        robot: A :class:`cclik_drake.model.RobotModel` of the same model.
    """
    plant = robot.plant
    names = [str(n) for n in joint_names]
    if list(robot.joint_names) != names:
        raise ModelError("the run's joint names do not match the robot model "
                         f"({robot.model_path})")
    body, base_joints = base_body(plant, robot.model_instance)
    context = plant.CreateDefaultContext()
    q = np.asarray(q, dtype=float)
    position = np.empty((len(q), 3))
    quaternion = np.empty((len(q), 4))
    for k, qk in enumerate(q):
        plant.SetPositions(context, robot.model_instance, qk)
        pose = plant.EvalBodyPoseInWorld(context, body)
        position[k] = pose.translation()
        quaternion[k] = pose.rotation().ToQuaternion().wxyz()
    dof_index = np.array([i for i, n in enumerate(names) if n not in base_joints], dtype=int)
    dof_names = tuple(names[i] for i in dof_index)
    units = tuple("m" if plant.GetJointByName(n, robot.model_instance).type_name()
                  == "prismatic" else "rad" for n in dof_names)
    return BaseTrajectory(body=body.name(), position=position, quaternion_wxyz=quaternion,
                          base_joints=base_joints, dof_names=dof_names, dof_index=dof_index,
                          dof_units=units)


def write_exports(record, robot, stem: str | os.PathLike[str],
                  formats: Sequence[str]) -> list[Path]:
    """Write the requested exports of ``record`` beside ``stem`` (atomically).

    Args:
        record: The run (a :class:`cclik_drake.run_record.RunRecord`).
        robot: Its robot model (for the base body's forward kinematics).
        stem: Output path without suffix; each format adds its :data:`EXPORT_SUFFIXES`.
        formats: Subset of :data:`EXPORT_FORMATS`.

    Returns:
        The files written.
    """
    if not formats:
        return []
    base = base_trajectory(record.q, record.joint_names, robot)
    written = []
    for fmt in formats:
        path = Path(f"{os.fspath(stem)}{EXPORT_SUFFIXES[fmt]}")
        if fmt == "csv":
            atomic_write_text(path, csv_text(record.t, record.q, base))
        elif fmt == "motion-npz":
            atomic_write_npz(path, motion_npz_arrays(record.t, record.q, base))
        else:
            raise ConfigError(f"unknown export {fmt!r}; choose from {', '.join(EXPORT_FORMATS)}")
        written.append(path)
    return written
