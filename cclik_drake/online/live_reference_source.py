"""A Drake source of task-descriptor references fed by a live pose stream."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State

from cclik_drake.exceptions import ConfigError
from cclik_drake.online.online_reference import STATS_FIELDS, OnlineReference
from cclik_drake.online.transport import DatagramQueue, wall_clock

__all__ = ["LiveReferenceSource"]


class LiveReferenceSource(LeafSystem):
    """Reference positions and velocities from the datagrams of a :class:`DatagramQueue`.

    Every ``period`` seconds (at ``offset``) a periodic unrestricted update drains the
    queue (filled by a :class:`~cclik_drake.online.transport.UdpReceiver` thread, or by
    hand with :class:`~cclik_drake.online.transport.InMemoryPoseSource`) and advances the
    :class:`~cclik_drake.online.online_reference.OnlineReference` pipeline, whose state is
    this system's abstract state. The outputs depend on that state only: given the queue
    contents at each update the system is deterministic, and the controller downstream
    sees no algebraic loop. Draining is the update's only side effect; do not run two
    simulations on one queue.

    .. pydrake_system::

        name: LiveReferenceSource
        output_ports:
        - reference_position
        - reference_velocity
        - stats

    ``reference_position`` (3 nt) stacked descriptor positions [m] and
    ``reference_velocity`` (3 nt) [m/s], in ``reference.task_names`` order, as
    ``ConstrainedClik`` expects; ``stats`` (:data:`STATS_FIELDS`) frame counters, the mode
    and the last accepted frame's timing (see
    :func:`~cclik_drake.online.online_reference.stats_dict`).

    Args:
        reference: The online pipeline (task names, filter, scaling, fault rules).
        queue: Where received datagrams wait.
        period: Update period [s] (the controller period).
        offset: Time of the first update [s]. Updating a little before the controller
            (``period − lead``) lets a frame reach the controller in the same period.
    """

    def __init__(self, *, reference: OnlineReference, queue: DatagramQueue, period: float,
                 offset: float = 0.0) -> None:
        super().__init__()
        if not np.isfinite(period) or period <= 0:
            raise ConfigError(f"live source period must be > 0 [s], got {period}")
        if not np.isfinite(offset) or offset < 0:
            raise ConfigError(f"live source offset must be >= 0 [s], got {offset}")
        self._reference = reference
        self._queue = queue
        self._period = float(period)
        nt = len(reference.task_names)
        self._state_index = self.DeclareAbstractState(
            AbstractValue.Make(reference.initial_state()))
        ticket = {self.abstract_state_ticket(self._state_index)}
        self.DeclareVectorOutputPort("reference_position", 3 * nt, self._calc_position,
                                     prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("reference_velocity", 3 * nt, self._calc_velocity,
                                     prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("stats", len(STATS_FIELDS), self._calc_stats,
                                     prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, float(offset), self._update)

    # -- accessors -------------------------------------------------------------------
    @property
    def reference(self) -> OnlineReference:
        """The online pipeline."""
        return self._reference

    @property
    def queue(self) -> DatagramQueue:
        """The queue drained by the updates."""
        return self._queue

    @property
    def task_names(self) -> tuple[str, ...]:
        """Descriptors of the stacked outputs, in order."""
        return self._reference.task_names

    def get_reference_position_output_port(self):
        """Output (3 nt): reference descriptor positions [m]."""
        return self.GetOutputPort("reference_position")

    def get_reference_velocity_output_port(self):
        """Output (3 nt): reference descriptor velocities [m/s]."""
        return self.GetOutputPort("reference_velocity")

    def get_stats_output_port(self):
        """Output: frame statistics (:data:`STATS_FIELDS`)."""
        return self.GetOutputPort("stats")

    def pipeline_state(self, context: Context):
        """The :class:`~cclik_drake.online.online_reference.OnlineReferenceState` in
        ``context`` (read only)."""
        return context.get_abstract_state(self._state_index).get_value()

    # -- calculations ----------------------------------------------------------------
    def _update(self, context: Context, state: State) -> None:
        datagrams = self._queue.drain()
        previous = context.get_abstract_state(self._state_index).get_value()
        new = self._reference.update(previous, datagrams, context.get_time(),
                                     wall_now=wall_clock())
        state.get_mutable_abstract_state(self._state_index).set_value(new)

    def _calc_position(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._reference.task_output(self.pipeline_state(context))[0])

    def _calc_velocity(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._reference.task_output(self.pipeline_state(context))[1])

    def _calc_stats(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._reference.stats_vector(self.pipeline_state(context)))
