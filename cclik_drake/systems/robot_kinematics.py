"""Drake kinematics and signed distances of the robot, converted to plain numpy arrays.

This is the only place where ``MultibodyPlant`` Jacobians and ``SceneGraph`` signed-distance
results are read; everything downstream (``cclik_drake.core``) sees arrays only
(``cclik_drake.core`` never imports pydrake). Eqs 1-6 and 13-14: ``docs/method.md``
(M1)-(M3), (M14).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
from pydrake.geometry import Box, Capsule, Convex, Cylinder, Ellipsoid, Mesh, Sphere
from pydrake.multibody.tree import (
    JacobianWrtVariable,
    PrismaticJoint,
    RevoluteJoint,
    WeldJoint,
)
from pydrake.systems.framework import Context, Diagram

from cclik_drake.core import kernels
from cclik_drake.core.joint_axes import (
    JointAxes,
    WorldAxes,
    local_vectors,
    point_jacobians,
    world_axes,
)
from cclik_drake.model import RobotModel

__all__ = ["PairDistances", "RobotKinematics", "TaskKinematics"]

_ORIGIN = np.zeros(3)


class TaskKinematics(NamedTuple):
    """Positions and translational Jacobians of the task descriptors (``docs/method.md`` (M2)).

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
            Drake's normal; equal to eq 13's ``(p_a − p_b)/d`` form for separated pairs;
            ``docs/method.md`` (M14)).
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
        self._scene_graph = robot.scene_graph
        self._query_port = robot.scene_graph.get_query_output_port()
        # Pair identity: (id_A, id_B) as stored in RobotModel; Drake may report either order.
        self._pair_index: dict[tuple, tuple[int, bool]] = {}
        for index, pair in enumerate(robot.collision_pairs):
            self._pair_index[(pair.geometry_id_a, pair.geometry_id_b)] = (index, False)
            self._pair_index[(pair.geometry_id_b, pair.geometry_id_a)] = (index, True)
        self.num_pairs = len(robot.collision_pairs)
        # Per pair and side: the slot of the body the geometry is attached to (the world,
        # for a fixed obstacle, has its own slot with a zero Jacobian) and the geometry's
        # pose in that body frame, to express witness points on the body.
        self._body_frames = [self._world_frame]
        self._world_slot = 0
        slots: dict = {}
        sides = []
        for pair in robot.collision_pairs:
            side = []
            for geometry_id in (pair.geometry_id_a, pair.geometry_id_b):
                frame = self._body_frame_of(inspector, geometry_id)
                if frame is None:
                    slot = self._world_slot
                else:
                    slot = slots.setdefault(int(frame.index()), len(self._body_frames))
                    if slot == len(self._body_frames):
                        self._body_frames.append(frame)
                X_BG = inspector.GetPoseInFrame(geometry_id)
                side.append((slot, X_BG.rotation().matrix(), X_BG.translation()))
            sides.append(side)
        self._num_bodies = len(self._body_frames)
        # Side tables: entry j is side A of pair j, entry num_pairs + j its side B.
        ordered = [side[0] for side in sides] + [side[1] for side in sides]
        self._side_body = np.array([entry[0] for entry in ordered], dtype=int).reshape(-1)
        self._side_R_BG = np.array([entry[1] for entry in ordered]).reshape(-1, 3, 3)
        self._side_p_BG = np.array([entry[2] for entry in ordered]).reshape(-1, 3)
        # Fast path (every joint revolute, prismatic or welded): all Jacobians from the
        # joint axes and one pass of body poses (core.joint_axes), no per-point Drake call.
        self._axes = _joint_axes(robot)
        self._poses_port = plant.get_body_poses_output_port()
        self._side_plant_body = np.array(
            [int(self._body_frames[slot].body().index()) for slot in self._side_body],
            dtype=int)
        self._task_body = np.array([int(frame.body().index()) for frame in self._task_frames],
                                   dtype=int)
        task_p_BF = np.array([frame.GetFixedPoseInBodyFrame().translation()
                              for frame in self._task_frames]).reshape(-1, 3)
        self._task_p_BF = task_p_BF
        X_BG = np.zeros((len(ordered), 4, 4))
        X_BG[:, :3, :3], X_BG[:, :3, 3], X_BG[:, 3, 3] = self._side_R_BG, self._side_p_BG, 1.0
        self._side_X_BG = X_BG
        if self._axes is not None:
            # One batched transform per step: the joint axes (w = 0), the axis points and
            # the descriptor points (w = 1), each on its body.
            local, local_body = local_vectors(self._axes)
            task_local = np.concatenate([task_p_BF, np.ones((len(task_p_BF), 1))], axis=1)
            self._local = np.concatenate([local, task_local])[:, :, None]
            self._local_body = np.concatenate([local_body, self._task_body])
            self._support3 = np.repeat(self._axes.support, 3, axis=1)
            # The same tables for the compiled kernel (core.kernels).
            self._local_2d = np.ascontiguousarray(self._local[:, :, 0])
            self._local_body_i64 = self._local_body.astype(np.int64)
            self._prismatic_i64 = self._axes.prismatic.astype(np.int64)
            self._support = np.ascontiguousarray(self._axes.support)
            self._task_body_i64 = self._task_body.astype(np.int64)
            self._side_plant_body_i64 = self._side_plant_body.astype(np.int64)
        # Forward kinematics tables of the kernel (None: Drake's body poses are read).
        self._tree = _joint_tree(robot) if self._axes is not None else None
        # Drake sorts ComputeSignedDistancePairwiseClosestPoints results by (id_A, id_B),
        # so an unculled query lists the same pairs in the same order every time: the
        # result index -> pair map is read once (see _unculled_order).
        self._unculled: tuple[int, np.ndarray, np.ndarray] | None = None
        # exact_distances' PairQueries (made at first use; False: no kernels).
        self._monitor_queries = None
        # Compiled readers (core/_kernels.cpp): Drake's results read without a Python
        # loop, and the descriptor positions at q. The reader matches results by
        # GeometryId value, which pydrake's hash of a GeometryId is (checked here).
        self.result_reader = None
        self.task_position_kernel = None
        if kernels.native is not None:
            ids = [(pair.geometry_id_a, pair.geometry_id_b) for pair in robot.collision_pairs]
            if all(hash(g) == g.get_value() for pair in ids for g in pair):
                values = np.array([[a.get_value(), b.get_value()] for a, b in ids],
                                  dtype=np.int64).reshape(-1, 2)
                self.result_reader = kernels.native.PairResultReader(
                    np.ascontiguousarray(values[:, 0]), np.ascontiguousarray(values[:, 1]))
            if self._tree is not None:
                self.task_position_kernel = kernels.native.TaskPositions(
                    *self._tree, self._task_body_i64, np.ascontiguousarray(task_p_BF))

    def pair_queries(self, max_single_queries: int):
        """The compiled query of the close pairs (``core/_kernels.cpp``: ``PairQueries``),
        with each pair side's bounding capsule (:func:`bounding_capsule`); None without the
        kernels or their forward kinematics.

        Args:
            max_single_queries: Above this many pairs that the capsules do not rule out,
                Drake's broad-phase query is asked instead of one query per pair (the same
                results; -1 always asks the broad phase, the tests' reference).
        """
        if self.result_reader is None or self._tree is None:
            return None
        inspector = self._scene_graph.model_inspector()
        pairs = self.robot.collision_pairs
        ids_a = [pair.geometry_id_a for pair in pairs]
        ids_b = [pair.geometry_id_b for pair in pairs]
        capsules = [bounding_capsule(inspector.GetShape(g)) for g in ids_a + ids_b]
        ends = np.array([[c[0], c[1]] for c in capsules], dtype=float).reshape(-1, 2, 3)
        radius = np.array([c[2] for c in capsules], dtype=float)
        queries = kernels.native.PairQueries(*self._tree, ids_a, ids_b,
                                             self._side_plant_body_i64,
                                             np.ascontiguousarray(self._side_X_BG), ends,
                                             radius, int(max_single_queries))
        shapes = [closed_form_shape(inspector.GetShape(g)) for g in ids_a + ids_b]
        queries.set_exact_shapes(np.array([kind for kind, _ in shapes], dtype=np.int64),
                                 np.array([half for _, half in shapes], dtype=float))
        return queries

    def _body_frame_of(self, inspector, geometry_id):
        """Body frame a geometry is attached to, or None for the world (a fixed obstacle)."""
        body = self.robot.plant.GetBodyFromFrameId(inspector.GetFrameId(geometry_id))
        if body is None or body.index() == self.robot.plant.world_body().index():
            return None
        return body.body_frame()

    @property
    def uses_joint_axes(self) -> bool:
        """Whether Jacobians come from the joint axes (every joint revolute/prismatic)."""
        return self._axes is not None

    def body_poses(self, plant_context: Context) -> np.ndarray:
        """(nb, 4, 4) homogeneous world pose ``X_WB`` of every body, by ``BodyIndex``."""
        return np.array([pose.GetAsMatrix4() for pose in self._poses_port.Eval(plant_context)])

    def plant_context(self, root_context: Context) -> Context:
        """The plant's context inside a context of the robot diagram."""
        return self.robot.plant.GetMyContextFromRoot(root_context)

    def set_positions(self, root_context: Context, q: np.ndarray) -> None:
        """Write joint positions ``q`` (n,) into the robot diagram context."""
        self.robot.plant.SetPositions(self.plant_context(root_context), q)

    def task_positions(self, root_context: Context) -> np.ndarray:
        """(nt, 3) world positions of the task descriptors [m]."""
        plant_context = self.plant_context(root_context)
        if self.task_position_kernel is not None:
            p_W = np.empty(3 * len(self._task_frames))
            self.task_position_kernel.positions_into(
                self.robot.plant.GetPositions(plant_context), p_W)
            return p_W.reshape(-1, 3)
        if kernels.native is not None and self._tree is not None:
            X_WB = self._world_poses(plant_context)[self._task_body]
            return (X_WB[:, :3, :3] @ self._task_p_BF[:, :, None])[:, :, 0] + X_WB[:, :3, 3]
        return np.array([frame.CalcPoseInWorld(plant_context).translation()
                         for frame in self._task_frames]).reshape(-1, 3)

    def task_kinematics(self, root_context: Context) -> TaskKinematics:
        """Positions and stacked translational Jacobians of the descriptors (eqs 1, 4)."""
        plant = self.robot.plant
        plant_context = self.plant_context(root_context)
        if self._axes is not None:
            tasks, _ = self._task_kinematics_from_poses(self.body_poses(plant_context))
            return tasks
        p_W = np.empty((len(self._task_frames), 3))
        J = np.empty((3 * len(self._task_frames), self.num_positions))
        origin = np.zeros(3)
        for k, frame in enumerate(self._task_frames):
            p_W[k] = frame.CalcPoseInWorld(plant_context).translation()
            J[3 * k:3 * k + 3] = plant.CalcJacobianTranslationalVelocity(
                plant_context, JacobianWrtVariable.kV, frame, origin,
                self._world_frame, self._world_frame)
        return TaskKinematics(p_W=p_W, J=J)

    def _world_points(self, X_WB: np.ndarray) -> tuple[WorldAxes, np.ndarray]:
        """The world joint axes and descriptor positions (nt, 3) from body poses."""
        nv = self.num_positions
        V = (X_WB[self._local_body] @ self._local)[:, :3, 0]
        world = world_axes(self._axes, V[:nv], V[nv:2 * nv], self._support3)
        return world, V[2 * nv:]

    def _task_kinematics_from_poses(self, X_WB: np.ndarray) -> tuple[TaskKinematics, WorldAxes]:
        """Task kinematics from body poses, and the world joint axes it used."""
        world, p_W = self._world_points(X_WB)
        J = point_jacobians(world, p_W, self._task_body).reshape(-1, self.num_positions)
        return TaskKinematics(p_W=p_W, J=J), world

    def evaluate(self, root_context: Context, *, jacobian_distance: float,
                 max_distance: float = np.inf) -> tuple[TaskKinematics, PairDistances]:
        """:meth:`task_kinematics` and :meth:`pair_distances` in one pass of body poses
        (eqs 1-6, 13-14; ``docs/method.md`` (M1)-(M2), (M14))."""
        if self._axes is None:
            return (self.task_kinematics(root_context),
                    self.pair_distances(root_context, jacobian_distance=jacobian_distance,
                                        max_distance=max_distance))
        plant_context = self.plant_context(root_context)
        distance, close = self._close_results(root_context, jacobian_distance, max_distance)
        if kernels.native is not None:
            return self._evaluate_native(self._world_poses(plant_context), distance, close)
        X_WB = self.body_poses(plant_context)
        world, p_task = self._world_points(X_WB)
        witness = self._witness_points(X_WB, distance, close)
        nt = len(self._task_frames)
        k = witness[0].shape[0]
        J = point_jacobians(world, np.concatenate([p_task, witness[1]]),
                            np.concatenate([self._task_body, witness[2]]))
        tasks = TaskKinematics(p_W=p_task, J=J[:nt].reshape(-1, self.num_positions))
        return tasks, self._pair_result(distance, witness, J[nt:], k)

    def _world_poses(self, plant_context: Context) -> np.ndarray:
        """:meth:`body_poses`, by the compiled forward kinematics when it applies."""
        if kernels.native is not None and self._tree is not None:
            return kernels.native.body_poses(self.robot.plant.GetPositions(plant_context),
                                             *self._tree)
        return self.body_poses(plant_context)

    def _evaluate_native(self, X_WB: np.ndarray, distance: np.ndarray, close: list[tuple]
                         ) -> tuple[TaskKinematics, PairDistances]:
        """:meth:`evaluate`'s arithmetic by the compiled kernel (same results)."""
        k = len(close)
        active = np.fromiter((item[0] for item in close), dtype=np.int64, count=k)
        swapped = np.fromiter((item[1] for item in close), dtype=np.int64, count=k)
        if k:
            p_ACa = np.array([item[2].p_ACa for item in close])
            nhat = np.array([item[2].nhat_BA_W for item in close])
        else:
            p_ACa = nhat = np.empty((0, 3))
        p_task, J, p_WCa, p_WCb, nhat_BA_W, J_a, J_b, gradient = \
            kernels.native.world_kinematics(
                X_WB, self._local_2d, self._local_body_i64, self._prismatic_i64,
                self._support, self._task_body_i64, self._side_plant_body_i64,
                self._side_X_BG, active, swapped, p_ACa, nhat, distance[active])
        return (TaskKinematics(p_W=p_task, J=J),
                PairDistances(distance=distance, active=active, p_WCa=p_WCa,
                              p_WCb=p_WCb, nhat_BA_W=nhat_BA_W, J_a=J_a, J_b=J_b,
                              gradient=gradient))

    def native_tables(self) -> tuple[tuple, tuple] | None:
        """The forward-kinematics and joint-axis tables of the compiled kernels
        (``core/_kernels.cpp``: ``body_poses`` and ``world_kinematics`` arguments), or
        None when the kernels are missing or a joint is not revolute, prismatic or welded."""
        if kernels.native is None or self._tree is None:
            return None
        return self._tree, (self._local_2d, self._local_body_i64, self._prismatic_i64,
                            self._support, self._task_body_i64, self._side_plant_body_i64,
                            self._side_X_BG)

    def close_pairs(self, root_context: Context, *, jacobian_distance: float,
                    max_distance: float) -> tuple[np.ndarray, list, list, list, list, list]:
        """Drake's broad-phase query read in Python: ``(distance, active, swapped, p_ACa,
        nhat_BA_W, close_distance)``, the reference the tests hold the compiled
        ``PairQueries.query_at`` to.

        ``distance`` (np,) is every pair's signed distance (inf beyond ``max_distance``);
        the five lists hold, by pair index (:meth:`_close_results`), each pair closer than
        ``jacobian_distance``:
        its index, whether Drake's A is the model's B, Drake's raw witness point on its A
        (in that geometry's frame), its normal (B to A) and its distance — the data
        :meth:`evaluate` reads.
        """
        distance, pairs = self._close_results(root_context, jacobian_distance, max_distance)
        active, swapped, p_ACa, nhat, close = [], [], [], [], []
        for index, is_swapped, result in pairs:
            active.append(index)
            swapped.append(is_swapped)
            p_ACa.append(result.p_ACa)
            nhat.append(result.nhat_BA_W)
            close.append(distance[index])
        return distance, active, swapped, p_ACa, nhat, close

    def all_distances(self, root_context: Context) -> np.ndarray:
        """(np,) signed distance of every checked pair [m] (no witness points, no culling)."""
        results = self.query_results(root_context, np.inf)
        index, _ = self._unculled_order(results)
        if self.result_reader is not None:
            distance = np.empty(self.num_pairs)
            self.result_reader.distances_by_order(results, index, np.inf, distance)
            return distance
        d = np.fromiter((result.distance for result in results), dtype=float,
                        count=len(results))
        distance = np.full(self.num_pairs, np.inf)
        known = index >= 0
        distance[index[known]] = d[known]
        return distance

    def exact_distances(self, q: np.ndarray, context_at_q: Callable[[], Context]
                        ) -> np.ndarray:
        """(np,) signed distance of every checked pair at the joint positions ``q`` [m],
        what the monitors record: in closed form where both shapes allow it (spheres and
        capsules; a sphere or capsule clear of a box or an ellipsoid:
        ``PairQueries.distances_at``), by Drake's narrow phase for the others, on the
        robot-diagram context at ``q`` that ``context_at_q()`` gives (called only when a
        pair needs Drake); :meth:`all_distances` without the compiled kernels.

        The closed forms are exact to rounding (the ellipsoid's to about 1e-12 m), where
        Drake's GJK (capsules, ellipsoids) can overstate a distance by up to about 1 mm
        (``docs/constrained_qp.md``, "Compiled kernels").
        """
        if self._monitor_queries is None:
            self._monitor_queries = self.pair_queries(self.num_pairs) or False
        if self._monitor_queries is False:
            return self.all_distances(context_at_q())
        distance = np.empty(self.num_pairs)
        self._monitor_queries.distances_at(
            np.asarray(q, dtype=float), lambda: self.query_object(context_at_q()), distance)
        return distance

    def query_object(self, root_context: Context):
        """The scene graph's ``QueryObject`` at the positions of ``root_context``."""
        return self._query_port.Eval(self._scene_graph.GetMyContextFromRoot(root_context))

    def query_results(self, root_context: Context, max_distance: float) -> list:
        """Drake's ``ComputeSignedDistancePairwiseClosestPoints(max_distance)`` at the
        positions of ``root_context`` (a list of ``SignedDistancePair``)."""
        return self.query_object(root_context).ComputeSignedDistancePairwiseClosestPoints(
            max_distance)

    def _unculled_order(self, results: list) -> tuple[np.ndarray, np.ndarray]:
        """For an unculled query: (pair index, swapped) of every result, read once."""
        if self._unculled is None or self._unculled[0] != len(results):
            index = np.full(len(results), -1, dtype=int)
            swapped = np.zeros(len(results), dtype=bool)
            for i, result in enumerate(results):
                entry = self._pair_index.get((result.id_A, result.id_B))
                if entry is not None:
                    index[i], swapped[i] = entry
            self._unculled = (len(results), index, swapped)
        return self._unculled[1], self._unculled[2]

    def _close_results(self, root_context: Context, jacobian_distance: float,
                       max_distance: float) -> tuple[np.ndarray, list[tuple]]:
        """All distances (inf beyond ``max_distance``) and the close results, by pair."""
        results = self.query_results(root_context, max_distance)
        distance = np.full(self.num_pairs, np.inf)
        close: list[tuple] = []
        if max_distance == np.inf:
            index, swapped = self._unculled_order(results)
            d = np.fromiter((result.distance for result in results), dtype=float,
                            count=len(results))
            known = index >= 0
            distance[index[known]] = d[known]
            for i in np.flatnonzero(known & (d < jacobian_distance)):
                close.append((int(index[i]), bool(swapped[i]), results[i]))
        else:
            get = self._pair_index.get
            for result in results:
                entry = get((result.id_A, result.id_B))
                if entry is None:
                    continue  # a pair the robot model does not check (should not happen)
                d = result.distance
                distance[entry[0]] = d
                if d < jacobian_distance:
                    close.append((entry[0], entry[1], result))
        close.sort(key=lambda item: item[0])
        return distance, close

    def _witness_in_geometry(self, close: list[tuple]) -> tuple[np.ndarray, np.ndarray]:
        """Witness points in their geometry frames (2k, 3): rows 0..k-1 side A, then B,
        in the model's (A, B) order (a swapped result exchanges the points and flips the
        normal), and Drake's normal (k, 3) from B to A."""
        k = len(close)
        p_GC = np.empty((2 * k, 3))
        nhat_BA_W = np.empty((k, 3))
        for row, (_, swapped, result) in enumerate(close):
            if swapped:
                p_GC[row], p_GC[k + row] = result.p_BCb, result.p_ACa
                nhat_BA_W[row] = result.nhat_BA_W
                nhat_BA_W[row] *= -1.0
            else:
                p_GC[row], p_GC[k + row] = result.p_ACa, result.p_BCb
                nhat_BA_W[row] = result.nhat_BA_W
        return p_GC, nhat_BA_W

    def _witness_points(self, X_WB: np.ndarray, distance: np.ndarray, close: list[tuple]
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(active, p_W, body, nhat_BA_W)`` of the close pairs in the model's (A, B)
        order: witness points (2k, 3) (rows 0..k-1 on A), their bodies (2k,) and the
        normals (k, 3) from B to A."""
        k = len(close)
        active = np.fromiter((item[0] for item in close), dtype=int, count=k)
        swapped = np.fromiter((item[1] for item in close), dtype=bool, count=k)
        # Drake's witness point on its geometry A and its normal; the point on B follows
        # from p_WCa − p_WCb = d · n̂_BA (SignedDistancePair's definition).
        p_GC = np.ones((k, 4, 1))
        if k:
            p_GC[:, :3, 0] = [item[2].p_ACa for item in close]
            nhat = np.array([item[2].nhat_BA_W for item in close])
        else:
            nhat = np.empty((0, 3))
        drake_a = active + self.num_pairs * swapped  # side-table row of Drake's A
        p_WCa = (X_WB[self._side_plant_body[drake_a]] @ (self._side_X_BG[drake_a] @ p_GC)
                 )[:, :3, 0]
        p_WCb = p_WCa - distance[active][:, None] * nhat
        flip = swapped[:, None]
        p_W = np.concatenate([np.where(flip, p_WCb, p_WCa), np.where(flip, p_WCa, p_WCb)])
        body = self._side_plant_body[np.concatenate([active, active + self.num_pairs])]
        return active, p_W, body, np.where(flip, -nhat, nhat)

    def _pair_result(self, distance: np.ndarray, witness: tuple, J: np.ndarray,
                     k: int) -> PairDistances:
        """The distance gradients of eq 13/14 from the witness Jacobians
        (``docs/method.md`` (M14); numpy reference of the compiled ``world_kinematics``)."""
        active, p_W, _, nhat_BA_W = witness
        J_a, J_b = J[:k], J[k:]
        gradient = (nhat_BA_W[:, None, :] @ (J_a - J_b))[:, 0, :]  # (k, n)
        return PairDistances(distance=distance, active=active, p_WCa=p_W[:k],
                             p_WCb=p_W[k:], nhat_BA_W=nhat_BA_W, J_a=J_a, J_b=J_b,
                             gradient=gradient)

    def pair_distances(self, root_context: Context, *, jacobian_distance: float,
                       max_distance: float = np.inf, jacobians: bool = True) -> PairDistances:
        """Signed distances of all checked pairs; witness data for pairs below a distance.

        Witness-point Jacobians are built from one spatial Jacobian per body involved
        (``J_p = J_v − [p − p_Bo]_× J_ω``), not one Drake call per witness point.

        Args:
            root_context: Context of the robot diagram (positions already set).
            jacobian_distance: Pairs with ``d < jacobian_distance`` [m] get witness
                points, normals and Jacobians (the influence distance of the method;
                pairs beyond it are culled from the constraint terms).
            max_distance: Drake's broad-phase culling distance [m]; pairs beyond it are
                reported as ``inf`` (a controller passes its influence distance, so far
                pairs cost nothing).
            jacobians: False skips the Jacobians (zeros) when only witness points matter.
        """
        plant_context = self.plant_context(root_context)
        if self._axes is not None:
            X_WB = self.body_poses(plant_context)
            world, _ = self._world_points(X_WB)
            distance, close = self._close_results(root_context, jacobian_distance,
                                                  max_distance)
            witness = self._witness_points(X_WB, distance, close)
            k = witness[0].shape[0]
            if jacobians:
                J = point_jacobians(world, witness[1], witness[2])
            else:
                J = np.zeros((2 * k, 3, self.num_positions))
            return self._pair_result(distance, witness, J, k)
        distance, close = self._close_results(root_context, jacobian_distance, max_distance)
        k = len(close)
        n = self.num_positions
        active = np.fromiter((item[0] for item in close), dtype=int, count=k)
        p_GC, nhat_BA_W = self._witness_in_geometry(close)
        side = np.concatenate([active, active + self.num_pairs])  # (2k,) into the tables
        slot = self._side_body[side]  # (2k,) body slot of each witness point
        # p_BC = R_BG p_GC + p_BG, then r = R_WB p_BC = p_WC − p_WBo.
        p_BC = (self._side_R_BG[side] @ p_GC[:, :, None])[:, :, 0] + self._side_p_BG[side]
        R_WB = np.empty((self._num_bodies, 3, 3))
        p_WB = np.zeros((self._num_bodies, 3))
        R_WB[self._world_slot] = np.eye(3)
        J_WB = np.zeros((self._num_bodies, 6, n)) if jacobians else None
        plant = self.robot.plant
        for b in set(slot.tolist()) - {self._world_slot}:
            frame = self._body_frames[b]
            X_WB = frame.CalcPoseInWorld(plant_context)
            R_WB[b], p_WB[b] = X_WB.rotation().matrix(), X_WB.translation()
            if jacobians:
                J_WB[b] = plant.CalcJacobianSpatialVelocity(
                    plant_context, JacobianWrtVariable.kV, frame, _ORIGIN,
                    self._world_frame, self._world_frame)
        r = (R_WB[slot] @ p_BC[:, :, None])[:, :, 0]  # (2k, 3)
        p_WC = r + p_WB[slot]
        if jacobians:
            J = _point_jacobians(J_WB[slot], r)  # (2k, 3, n)
        else:
            J = np.zeros((2 * k, 3, n))
        J_a, J_b = J[:k], J[k:]
        gradient = (nhat_BA_W[:, None, :] @ (J_a - J_b))[:, 0, :]  # (k, n)
        return PairDistances(distance=distance, active=active, p_WCa=p_WC[:k], p_WCb=p_WC[k:],
                             nhat_BA_W=nhat_BA_W, J_a=J_a, J_b=J_b, gradient=gradient)


def bounding_capsule(shape) -> tuple[np.ndarray, np.ndarray, float]:
    """A capsule that contains ``shape``, in its geometry frame: ``(end_0, end_1, radius)``,
    the segment between two points swept by a sphere of that radius (inf for a shape
    with no bound here: a half space, or a mesh whose convex hull Drake cannot give).

    Sphere: its centre. Capsule: itself. Cylinder: its axis and radius. Box: its longest
    axis, the half-diagonal of the other two sides as radius. Ellipsoid: its longest
    semi-axis, the second longest as radius. Mesh or convex: the principal axis of its
    convex hull's vertices through their centroid, spanning their projections, with the
    largest distance of a vertex from that axis as radius (the hull is the convex hull of
    its vertices, all within the capsule, which is convex).
    """
    origin = np.zeros(3)
    if isinstance(shape, Sphere):
        return origin, origin, shape.radius()
    if isinstance(shape, Capsule | Cylinder):
        half = np.array([0.0, 0.0, shape.length() / 2.0])
        return -half, half, shape.radius()
    if isinstance(shape, Box | Ellipsoid):
        half = (np.array([shape.width(), shape.depth(), shape.height()]) / 2.0
                if isinstance(shape, Box) else np.array([shape.a(), shape.b(), shape.c()]))
        longest = int(np.argmax(half))
        others = np.delete(half, longest)
        radius = float(np.hypot(*others)) if isinstance(shape, Box) else float(others.max())
        tip = np.eye(3)[longest] * half[longest]
        return -tip, tip, radius
    if isinstance(shape, Mesh | Convex):
        try:
            hull = shape.GetConvexHull()
            vertices = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
        except Exception:  # noqa: BLE001 - Drake could not read the file: no bound
            return origin, origin, np.inf
        if len(vertices) == 0:
            return origin, origin, np.inf
        centroid = vertices.mean(axis=0)
        axis = np.linalg.svd(vertices - centroid, full_matrices=False)[2][0]
        t = (vertices - centroid) @ axis
        off = vertices - centroid - t[:, None] * axis
        return (centroid + t.min() * axis, centroid + t.max() * axis,
                float(np.linalg.norm(off, axis=1).max()))
    return origin, origin, np.inf


def closed_form_shape(shape) -> tuple[int, np.ndarray]:
    """How ``PairQueries`` computes distances to ``shape`` without Drake: ``(kind,
    half)``, kind 1 for a sphere or capsule (its :func:`bounding_capsule` is the shape
    itself), 2 for a box (``half`` its half sizes), 3 for an ellipsoid (its semi-axes),
    0 for any other shape (Drake's narrow phase)."""
    if isinstance(shape, Sphere | Capsule):
        return 1, np.zeros(3)
    if isinstance(shape, Box):
        return 2, np.array([shape.width(), shape.depth(), shape.height()]) / 2.0
    if isinstance(shape, Ellipsoid):
        return 3, np.array([shape.a(), shape.b(), shape.c()])
    return 0, np.zeros(3)


def _point_jacobians(J_WB: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Translational Jacobians (k, 3, n) of points at ``r`` (k, 3) from their bodies'
    origins, from the bodies' spatial Jacobians ``J_WB`` (k, 6, n) (rows [ω; v], world):
    ``v_P = v_Bo + ω × r``, i.e. ``J_P = J_v − [r]_× J_ω``."""
    skew = np.zeros((r.shape[0], 3, 3))  # [r]_×
    skew[:, 0, 1], skew[:, 0, 2] = -r[:, 2], r[:, 1]
    skew[:, 1, 0], skew[:, 1, 2] = r[:, 2], -r[:, 0]
    skew[:, 2, 0], skew[:, 2, 1] = -r[:, 1], r[:, 0]
    return J_WB[:, 3:] - skew @ J_WB[:, :3]


def _joint_tree(robot: RobotModel) -> tuple[np.ndarray, ...] | None:
    """The forward-kinematics tables of ``core.kernels`` ``body_poses`` (see
    ``_kernels.cpp``), or None unless every body hangs from the world through welded,
    revolute and prismatic joints."""
    plant = robot.plant
    nb = plant.num_bodies()
    parent = np.zeros(nb, dtype=np.int64)
    X_PF = np.tile(np.eye(4), (nb, 1, 1))
    X_MC = np.tile(np.eye(4), (nb, 1, 1))
    kind = np.zeros(nb, dtype=np.int64)
    q_index = np.zeros(nb, dtype=np.int64)
    axis = np.zeros((nb, 3))
    has_joint = np.zeros(nb, dtype=bool)
    world = int(plant.world_body().index())
    for joint_index in plant.GetJointIndices():
        joint = plant.get_joint(joint_index)
        child = int(joint.child_body().index())
        F = joint.frame_on_parent().GetFixedPoseInBodyFrame()
        M_inv = joint.frame_on_child().GetFixedPoseInBodyFrame().inverse()
        if isinstance(joint, WeldJoint):
            X_PF[child] = (F @ joint.X_FM() @ M_inv).GetAsMatrix4()
        elif isinstance(joint, RevoluteJoint | PrismaticJoint):
            X_PF[child], X_MC[child] = F.GetAsMatrix4(), M_inv.GetAsMatrix4()
            revolute = isinstance(joint, RevoluteJoint)
            kind[child] = 1 if revolute else 2
            q_index[child] = joint.position_start()
            axis[child] = joint.revolute_axis() if revolute else joint.translation_axis()
        else:
            return None
        parent[child] = int(joint.parent_body().index())
        has_joint[child] = True
    order: list[int] = []
    placed = {world}
    pending = [b for b in range(nb) if b != world]
    while pending:  # parents before children
        ready = [b for b in pending if has_joint[b] and int(parent[b]) in placed]
        if not ready:
            return None  # a free body, or a loop
        order += ready
        placed.update(ready)
        pending = [b for b in pending if b not in placed]
    return (np.array(order, dtype=np.int64), parent, X_PF, X_MC, kind, q_index, axis)


def _joint_axes(robot: RobotModel) -> JointAxes | None:
    """The joint table of :mod:`cclik_drake.core.joint_axes`, or None when a joint with
    degrees of freedom is neither revolute nor prismatic (Drake's Jacobians are used)."""
    plant = robot.plant
    nv = plant.num_velocities()
    if plant.num_positions() != nv:
        return None
    slot = np.zeros(nv, dtype=int)
    axis_B = np.zeros((nv, 3))
    origin_B = np.zeros((nv, 3))
    prismatic = np.zeros(nv, dtype=bool)
    parent: dict[int, tuple[int, int]] = {}  # child body -> (parent body, velocity or -1)
    covered = 0
    for joint_index in plant.GetJointIndices():
        joint = plant.get_joint(joint_index)
        child = int(joint.child_body().index())
        if joint.num_velocities() == 0:
            parent[child] = (int(joint.parent_body().index()), -1)
            continue
        if isinstance(joint, RevoluteJoint):
            axis = joint.revolute_axis()
        elif isinstance(joint, PrismaticJoint):
            axis = joint.translation_axis()
            prismatic[joint.velocity_start()] = True
        else:
            return None
        j = joint.velocity_start()
        X_CM = joint.frame_on_child().GetFixedPoseInBodyFrame()
        slot[j] = child
        axis_B[j] = X_CM.rotation().matrix() @ np.asarray(axis, dtype=float)
        origin_B[j] = X_CM.translation()
        parent[child] = (int(joint.parent_body().index()), j)
        covered += 1
    if covered != nv:
        return None
    support = np.zeros((plant.num_bodies(), nv))
    for b in range(plant.num_bodies()):
        body = b
        while body in parent:
            body, j = parent[body]
            if j >= 0:
                support[b, j] = 1.0
    return JointAxes(slot=slot, axis_B=axis_B, origin_B=origin_B, prismatic=prismatic,
                     support=support)
