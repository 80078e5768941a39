"""A system that reports descriptor positions and pair distances of a joint configuration."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, Diagram, LeafSystem, ValueProducer

from cclik_drake.model import RobotModel
from cclik_drake.systems.robot_kinematics import RobotKinematics

__all__ = ["KinematicsMonitor"]


class KinematicsMonitor(LeafSystem):
    """Evaluates, for the joint positions on its input, what a user checks and records.

    Used on the CLIK's commanded positions and on the servo plant's measured positions
    alike, so both are judged by the same geometry.

    .. pydrake_system::

        name: KinematicsMonitor
        input_ports:
        - positions
        output_ports:
        - task_position
        - pair_distance
        - closest_pair

    ``positions`` (n) joint positions (or a state ``[q; v]`` of length 2n, whose first n
    entries are used); ``task_position`` (3 nt) descriptor positions in world [m];
    ``pair_distance`` (np) signed distance of every checked pair [m]
    (:meth:`RobotKinematics.exact_distances`: closed forms where the shapes allow);
    ``closest_pair`` (7) ``[d, p_WCa (3), p_WCb (3)]`` of the closest pair.

    Args:
        robot_diagram: Built plant + scene graph diagram (its own; not the simulated one).
        robot: Handles of that diagram's robot.
        task_names: Descriptor names of the task positions output.
        input_size: n or 2n (see above); default n.
    """

    def __init__(self, *, robot_diagram: Diagram, robot: RobotModel, task_names,
                 input_size: int | None = None) -> None:
        super().__init__()
        self._kin = RobotKinematics(robot_diagram, robot, task_names)
        n = robot.plant.num_positions()
        self._n = n
        self._input = self.DeclareVectorInputPort("positions", input_size or n)
        self._context_cache = self.DeclareCacheEntry(
            description="robot context at the input positions",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(robot_diagram.CreateDefaultContext()),
                calc=self._calc_context),
            prerequisites_of_calc={self._input.ticket()},
        )
        self._distance_cache = self.DeclareCacheEntry(
            description="pair distances at the input positions",
            value_producer=ValueProducer(
                # The cached type is an array (drake 1.58 rejects Make(None)).
                allocate=lambda: AbstractValue.Make(np.zeros(self._kin.num_pairs)),
                calc=self._calc_distances),
            # Closed forms from q; the context is evaluated only for a pair that needs
            # Drake (RobotKinematics.exact_distances).
            prerequisites_of_calc={self._input.ticket()},
        )
        nt = len(self._kin.task_names)
        # With the compiled kernels the descriptor positions come from q alone.
        self._task_kernel = self._kin.task_position_kernel
        self.DeclareVectorOutputPort(
            "task_position", 3 * nt, self._calc_task_position,
            prerequisites_of_calc={self._input.ticket() if self._task_kernel is not None
                                   else self._context_cache.ticket()})
        self.DeclareVectorOutputPort("pair_distance", self._kin.num_pairs,
                                     self._calc_pair_distance,
                                     prerequisites_of_calc={self._distance_cache.ticket()})
        self.DeclareVectorOutputPort("closest_pair", 7, self._calc_closest_pair,
                                     prerequisites_of_calc={self._distance_cache.ticket()})

    @property
    def kinematics(self) -> RobotKinematics:
        """The evaluator of this monitor's robot diagram."""
        return self._kin

    def outputs_at(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What ``task_position`` and ``pair_distance`` give for each row of
        ``positions`` (N, n or 2n, as the input port): ``(N, 3 nt)`` and ``(N, np)``, the
        same numbers, computed in one pass after a run (what a run records; no port
        evaluation or logger per step)."""
        rows = np.atleast_2d(np.asarray(positions, dtype=float))[:, :self._n]
        nt = len(self._kin.task_names)
        task_position = np.empty((rows.shape[0], 3 * nt))
        pair_distance = np.empty((rows.shape[0], self._kin.num_pairs))
        scratch = self._kin.robot_diagram.CreateDefaultContext()

        def context_at(q: np.ndarray) -> Context:  # asked only where Drake is needed
            self._kin.set_positions(scratch, q)
            return scratch

        for k, q in enumerate(rows):
            q = np.ascontiguousarray(q)
            if self._task_kernel is not None:
                self._task_kernel.positions_into(q, task_position[k])
            else:
                task_position[k] = self._kin.task_positions(context_at(q)).reshape(-1)
            pair_distance[k] = self._kin.exact_distances(q, lambda q=q: context_at(q))
        return task_position, pair_distance

    def _calc_context(self, context: Context, value: AbstractValue) -> None:
        q = self._input.Eval(context)[:self._n]
        self._kin.set_positions(value.get_mutable_value(), q)

    def _calc_distances(self, context: Context, value: AbstractValue) -> None:
        # Distances only; the closest pair's witness points are queried on demand.
        q = self._input.Eval(context)[:self._n]
        value.set_value(self._kin.exact_distances(q, lambda: self._context_cache.Eval(context)))

    def _calc_task_position(self, context: Context, output: BasicVector) -> None:
        if self._task_kernel is not None:
            self._task_kernel.positions_into(self._input.Eval(context),
                                             output.get_mutable_value())
            return
        robot_context = self._context_cache.Eval(context)
        output.SetFromVector(self._kin.task_positions(robot_context).reshape(-1))

    def _calc_pair_distance(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._distance_cache.Eval(context))

    def _calc_closest_pair(self, context: Context, output: BasicVector) -> None:
        distance = self._distance_cache.Eval(context)
        if distance.size == 0 or not np.any(np.isfinite(distance)):
            output.SetFromVector(np.concatenate([[np.inf], np.zeros(6)]))
            return
        closest = int(np.argmin(distance))
        robot_context = self._context_cache.Eval(context)
        # That pair's witness points by Drake's narrow phase (whose distance can be a
        # little above the closed form's, so it is asked for the pair by its ids).
        pair = self._kin.robot.collision_pairs[closest]
        query = self._kin.query_object(robot_context)
        result = query.ComputeSignedDistancePairClosestPoints(pair.geometry_id_a,
                                                              pair.geometry_id_b)
        p_WCa = query.GetPoseInWorld(result.id_A).multiply(result.p_ACa)
        p_WCb = query.GetPoseInWorld(result.id_B).multiply(result.p_BCb)
        if result.id_A != pair.geometry_id_a:
            p_WCa, p_WCb = p_WCb, p_WCa
        output.SetFromVector(np.concatenate([[distance[closest]], p_WCa, p_WCb]))
