"""Drake kinematics and signed distances of the robot, converted to plain numpy arrays.

This is the only place where ``MultibodyPlant`` Jacobians and ``SceneGraph`` signed-distance
results are read; everything downstream (``cclik_drake.core``) sees arrays only
(STYLE.md point 6).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import Context, Diagram

from cclik_drake.model import RobotModel

__all__ = ["PairDistances", "RobotKinematics", "TaskKinematics"]


class TaskKinematics(NamedTuple):
    """Positions and translational Jacobians of the task descriptors.

    Attributes:
        p_W: (nt, 3) descriptor positions in world [m].
        J: (3 nt, n) stacked translational Jacobians, rows in task order (eq 4).
    """

    p_W: np.ndarray
    J: np.ndarray


class PairDistances(NamedTuple):
    """Signed distances of every checked pair and, for the close ones, their Jacobians.

    Attributes:
        distance: (np,) signed distance of every checked pair [m]; ``inf`` for pairs beyond
            the query's ``max_distance``.
        active: (k,) indices (into the checked-pair list) of pairs closer than the
            Jacobian distance, in ascending order.
        p_WCa: (k, 3) witness point on geometry A, world [m].
        p_WCb: (k, 3) witness point on geometry B, world [m].
        nhat_BA_W: (k, 3) unit normal from B to A in world (Drake's contact normal).
        J_a: (k, 3, n) translational Jacobian of the witness point on A.
        J_b: (k, 3, n) translational Jacobian of the witness point on B (zero for a
            world-fixed obstacle).
        gradient: (k, n) distance gradient ``∂d/∂q = nhat_BA_Wᵀ (J_a − J_b)`` (eq 13/14 with
            Drake's normal; equal to eq 13's ``(p_a − p_b)/d`` form for separated pairs).
    """

    distance: np.ndarray
    active: np.ndarray
    p_WCa: np.ndarray
    p_WCb: np.ndarray
    nhat_BA_W: np.ndarray
    J_a: np.ndarray
    J_b: np.ndarray
    gradient: np.ndarray


class RobotKinematics:
    """Evaluates task kinematics and pair distances in a context of the robot diagram.

    Args:
        robot_diagram: A built diagram holding exactly the robot's plant and scene graph
            (``cclik_drake.model.load_robot_model``).
        robot: The handles of that diagram's robot.
        task_names: Descriptor names, in the order of the stacked task vector.
    """

    def __init__(self, robot_diagram: Diagram, robot: RobotModel,
                 task_names: Sequence[str]) -> None:
        self.robot_diagram = robot_diagram
        self.robot = robot
        self.task_names = tuple(task_names)
        plant = robot.plant
        self._world_frame = plant.world_frame()
        self._task_frames = [robot.task_frames[name] for name in self.task_names]
        self.num_positions = plant.num_positions()
        inspector = robot.scene_graph.model_inspector()
        # Pair identity: (id_A, id_B) as stored in RobotModel; Drake may report either order.
        self._pair_index: dict[tuple, tuple[int, bool]] = {}
        self._pair_frames: list[tuple] = []
        for index, pair in enumerate(robot.collision_pairs):
            self._pair_index[(pair.geometry_id_a, pair.geometry_id_b)] = (index, False)
            self._pair_index[(pair.geometry_id_b, pair.geometry_id_a)] = (index, True)
            self._pair_frames.append((
                self._body_frame_of(inspector, pair.geometry_id_a),
                self._body_frame_of(inspector, pair.geometry_id_b),
            ))
        # Pose of each geometry in its body frame, to express witness points on the body.
        self._X_BG = {}
        for pair in robot.collision_pairs:
            for geometry_id in (pair.geometry_id_a, pair.geometry_id_b):
                self._X_BG[geometry_id] = inspector.GetPoseInFrame(geometry_id)
        self.num_pairs = len(robot.collision_pairs)

    def _body_frame_of(self, inspector, geometry_id):
        """Body frame a geometry is attached to, or None for the world (a fixed obstacle)."""
        body = self.robot.plant.GetBodyFromFrameId(inspector.GetFrameId(geometry_id))
        if body is None or body.index() == self.robot.plant.world_body().index():
            return None
        return body.body_frame()

    def plant_context(self, root_context: Context) -> Context:
        """The plant's context inside a context of the robot diagram."""
        return self.robot.plant.GetMyContextFromRoot(root_context)

    def set_positions(self, root_context: Context, q: np.ndarray) -> None:
        """Write joint positions ``q`` (n,) into the robot diagram context."""
        self.robot.plant.SetPositions(self.plant_context(root_context), q)

    def task_positions(self, root_context: Context) -> np.ndarray:
        """(nt, 3) world positions of the task descriptors [m]."""
        plant_context = self.plant_context(root_context)
        return np.array([frame.CalcPoseInWorld(plant_context).translation()
                         for frame in self._task_frames]).reshape(-1, 3)

    def task_kinematics(self, root_context: Context) -> TaskKinematics:
        """Positions and stacked translational Jacobians of the descriptors (eqs 1, 4)."""
        plant = self.robot.plant
        plant_context = self.plant_context(root_context)
        p_W = np.empty((len(self._task_frames), 3))
        J = np.empty((3 * len(self._task_frames), self.num_positions))
        origin = np.zeros(3)
        for k, frame in enumerate(self._task_frames):
            p_W[k] = frame.CalcPoseInWorld(plant_context).translation()
            J[3 * k:3 * k + 3] = plant.CalcJacobianTranslationalVelocity(
                plant_context, JacobianWrtVariable.kV, frame, origin,
                self._world_frame, self._world_frame)
        return TaskKinematics(p_W=p_W, J=J)

    def pair_distances(self, root_context: Context, *, jacobian_distance: float,
                       max_distance: float = np.inf, jacobians: bool = True) -> PairDistances:
        """Signed distances of all checked pairs; witness data for pairs below a distance.

        Args:
            root_context: Context of the robot diagram (positions already set).
            jacobian_distance: Pairs with ``d < jacobian_distance`` [m] get witness
                points, normals and Jacobians (the influence distance of the method;
                pairs beyond it are culled from the constraint terms).
            max_distance: Drake's broad-phase culling distance [m]; pairs beyond it are
                reported as ``inf``.
            jacobians: False skips the Jacobians (zeros) when only witness points matter.
        """
        plant = self.robot.plant
        plant_context = self.plant_context(root_context)
        sg_context = self.robot.scene_graph.GetMyContextFromRoot(root_context)
        query = self.robot.scene_graph.get_query_output_port().Eval(sg_context)
        results = query.ComputeSignedDistancePairwiseClosestPoints(max_distance)
        distance = np.full(self.num_pairs, np.inf)
        close: list[tuple] = []
        for result in results:
            entry = self._pair_index.get((result.id_A, result.id_B))
            if entry is None:
                continue  # a pair the robot model does not check (should not happen)
            index, swapped = entry
            distance[index] = result.distance
            if result.distance >= jacobian_distance:
                continue
            p_WCa = query.GetPoseInWorld(result.id_A) @ result.p_ACa
            p_WCb = query.GetPoseInWorld(result.id_B) @ result.p_BCb
            # Witness points in their body frames (for the point Jacobians).
            p_BCa = self._X_BG[result.id_A] @ result.p_ACa
            p_BCb = self._X_BG[result.id_B] @ result.p_BCb
            nhat = np.asarray(result.nhat_BA_W, dtype=float)
            if swapped:
                p_WCa, p_WCb, nhat = p_WCb, p_WCa, -nhat
                p_BCa, p_BCb = p_BCb, p_BCa
            close.append((index, p_WCa, p_WCb, nhat, p_BCa, p_BCb))
        close.sort(key=lambda item: item[0])
        k = len(close)
        n = self.num_positions
        active = np.array([item[0] for item in close], dtype=int)
        p_WCa = np.array([item[1] for item in close]).reshape(k, 3)
        p_WCb = np.array([item[2] for item in close]).reshape(k, 3)
        nhat_BA_W = np.array([item[3] for item in close]).reshape(k, 3)
        J_a = np.zeros((k, 3, n))
        J_b = np.zeros((k, 3, n))
        for row, item in enumerate(close if jacobians else ()):
            frame_a, frame_b = self._pair_frames[item[0]]
            for frame, p_BC, J_out in ((frame_a, item[4], J_a), (frame_b, item[5], J_b)):
                if frame is None:
                    continue
                J_out[row] = plant.CalcJacobianTranslationalVelocity(
                    plant_context, JacobianWrtVariable.kV, frame, p_BC,
                    self._world_frame, self._world_frame)
        gradient = np.einsum("ki,kin->kn", nhat_BA_W, J_a - J_b)
        return PairDistances(distance=distance, active=active, p_WCa=p_WCa, p_WCb=p_WCb,
                             nhat_BA_W=nhat_BA_W, J_a=J_a, J_b=J_b, gradient=gradient)
