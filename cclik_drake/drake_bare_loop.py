"""Drake's differential IK run the way a Drake user runs it: the benchmark's fair peer.

``drake_diffik`` (:class:`cclik_drake.systems.drake_diffik.DrakeDiffIk`) wraps Drake's
``DifferentialInverseKinematicsSystem`` in a LeafSystem with the ports of every other
method, and silences OSQP's per-solve message around each solve. Its step time is
therefore more than Drake's own. This module times the bare loop instead: the same
system, built by the same function (:func:`~cclik_drake.systems.drake_diffik.make_diffik_system`)
on the same model, checked pairs, recipe and references, stepped by hand:

1. ``SetPositions(q)``; the task-frame positions ``x`` by ``CalcPoseInWorld``;
2. the bus of desired velocities ``V_d = ẋ_r + K (x_r − x)`` (the wrapper's command);
3. ``FixValue`` of the position and bus inputs; ``Eval`` of the commanded velocity;
4. ``q ← clip(q + Δt · limit(q̇))`` (the wrapper's integration, so both produce the same
   ``q`` trajectory).

Per step it records the time of ``Eval`` alone and of the whole step (``Eval`` plus this
minimal I/O). There is no per-step stdout silencing: OSQP's message goes to the process's
stdout, redirected once for the whole loop to ``/dev/null`` (a user logging to a file).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cclik_drake.exceptions import ConfigError

if TYPE_CHECKING:
    from cclik_drake.controller_config import ConstrainedClikConfig
    from cclik_drake.model import Obstacle
    from cclik_drake.motion.reference import ReferenceTrajectory
    from cclik_drake.scenario import Scenario

__all__ = ["BareLoopResult", "run_bare_diffik", "run_bare_diffik_scenario"]


@dataclass
class BareLoopResult:
    """The trajectory and per-step times of the bare loop.

    Attributes:
        t: (N + 1,) times of ``q`` [s] (``t[k + 1] = t[k] + Δt``).
        q: (N + 1, n) joint positions; ``q[0]`` is the initial pose.
        eval_time_s: (N,) wall time of each ``Eval`` of the commanded velocity [s].
        step_time_s: (N,) wall time of each whole step (``Eval`` and its I/O) [s].
    """

    t: np.ndarray
    q: np.ndarray
    eval_time_s: np.ndarray
    step_time_s: np.ndarray

    def summary(self) -> dict[str, Any]:
        """JSON-ready medians and 99th percentiles of both times [s], and the step count."""
        def stat(x: np.ndarray, p: float) -> float | None:
            return float(np.percentile(x, p)) if x.size else None

        return {"steps": int(self.eval_time_s.size),
                "eval_median_s": stat(self.eval_time_s, 50.0),
                "eval_p99_s": stat(self.eval_time_s, 99.0),
                "step_median_s": stat(self.step_time_s, 50.0),
                "step_p99_s": stat(self.step_time_s, 99.0)}


@contextlib.contextmanager
def _stdout_to_devnull() -> Iterator[None]:
    """Point file descriptor 1 at /dev/null for the whole loop (C code prints there)."""
    try:
        sys.stdout.flush()
    except (AttributeError, ValueError):
        pass
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        yield
    finally:
        import ctypes

        with contextlib.suppress(OSError):
            ctypes.CDLL(None).fflush(None)
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def run_bare_diffik(config: ConstrainedClikConfig, reference: ReferenceTrajectory,
                    q0: np.ndarray, steps: int, *, model_path: str | Path | None = None,
                    obstacles: Sequence[Obstacle] = (), quiet_stdout: bool = True
                    ) -> BareLoopResult:
    """Step Drake's ``DifferentialInverseKinematicsSystem`` by hand from ``q0``.

    Step ``k`` runs at ``t_k = reference.start_time + k Δt`` on the reference position
    and velocity at ``t_k`` (as the scenario diagram's TrajectorySources give them), with
    the ``drake_diffik`` recipe of ``config`` and the "initial" (``q0``), "current" or
    "neutral" nominal posture.

    Args:
        config: The controller config (rate, task set, gains, velocity-limit scale,
            ``drake_diffik`` recipe).
        reference: Task-descriptor references in ``config``'s task order.
        q0: (n,) initial joint positions (e.g. the settled pose of the run).
        steps: Number of controller steps.
        model_path: Robot model (default the bundled one).
        obstacles: Environment obstacles.
        quiet_stdout: Send the process's stdout to /dev/null during the loop (once, not
            per step); False leaves it alone.

    Returns:
        The trajectory and the per-step times.

    Raises:
        ConfigError: ``q0`` of the wrong size, or references of other descriptors.
    """
    from pydrake.common.value import AbstractValue
    from pydrake.math import RigidTransform
    from pydrake.multibody.math import SpatialVelocity
    from pydrake.systems.framework import BusValue

    from cclik_drake.core.clik import limit_joint_velocity
    from cclik_drake.systems.drake_diffik import (
        make_diffik_collision_checker,
        make_diffik_system,
    )

    cfg = config.drake_diffik
    cfg.validate()
    task_names = config.resolved_task_names()
    if tuple(reference.task_names) != tuple(task_names):
        raise ConfigError(f"reference descriptors {list(reference.task_names)} differ from "
                          f"the config's {list(task_names)}")
    checker, robot = make_diffik_collision_checker(model_path=model_path, obstacles=obstacles)
    plant = robot.plant
    n = plant.num_positions()
    q = np.clip(np.asarray(q0, dtype=float), robot.q_lower, robot.q_upper)
    if q.shape != (n,):
        raise ConfigError(f"q0 must have {n} joint positions, got shape {q.shape}")
    dt = 1.0 / config.rate
    frames = [robot.task_frames[name] for name in task_names]
    frame_names = [frame.scoped_name().to_string() for frame in frames]
    diffik = make_diffik_system(cfg, checker=checker, robot=robot, frame_names=frame_names,
                                time_step=dt,
                                joint_velocity_limit_scale=config.joint_velocity_limit_scale)
    diffik_context = diffik.CreateDefaultContext()
    plant_context = plant.CreateDefaultContext()
    default = config.method.clik.gains
    gains = np.array([config.task_gains.get(name, default) for name in task_names])[:, None]
    scale = config.joint_velocity_limit_scale
    qdot_max = robot.v_limit * scale if scale > 0 else None
    q_lower, q_upper = np.asarray(robot.q_lower), np.asarray(robot.q_upper)
    nominal = {"initial": q, "neutral": np.asarray(robot.q_neutral, dtype=float)}
    if cfg.nominal_posture in nominal:
        diffik.get_input_port_nominal_posture().FixValue(diffik_context,
                                                         nominal[cfg.nominal_posture].copy())
    position_port = diffik.get_input_port_position()
    pose_command = cfg.command == "pose"
    goal_port = (diffik.get_input_port_desired_cartesian_poses() if pose_command else
                 diffik.get_input_port_desired_cartesian_velocities())
    velocity_output = diffik.get_output_port_commanded_velocity()
    current_posture = cfg.nominal_posture == "current"
    zero = np.zeros(3)

    times = reference.start_time + dt * np.arange(steps + 1)
    x_ref_all = [reference.position.value(t).reshape(-1, 3) for t in times[:-1]]
    xd_ref_all = [reference.velocity.value(t).reshape(-1, 3) for t in times[:-1]]
    q_all = np.empty((steps + 1, n))
    q_all[0] = q
    eval_time = np.empty(steps)
    step_time = np.empty(steps)
    perf = time.perf_counter
    quiet = _stdout_to_devnull() if quiet_stdout else contextlib.nullcontext()
    with quiet:
        for k in range(steps):
            started = perf()
            x_ref = x_ref_all[k]
            bus = BusValue()
            if pose_command:
                for i, name in enumerate(frame_names):
                    bus.Set(name, AbstractValue.Make(RigidTransform(x_ref[i])))
            else:
                plant.SetPositions(plant_context, q)
                x = np.array([frame.CalcPoseInWorld(plant_context).translation()
                              for frame in frames])
                v_d = xd_ref_all[k] + gains * (x_ref - x)
                for i, name in enumerate(frame_names):
                    bus.Set(name, AbstractValue.Make(SpatialVelocity(zero, v_d[i])))
            position_port.FixValue(diffik_context, q)
            if current_posture:
                diffik.get_input_port_nominal_posture().FixValue(diffik_context, q)
            goal_port.FixValue(diffik_context, bus)
            before = perf()
            qdot = velocity_output.Eval(diffik_context)
            eval_time[k] = perf() - before
            qdot = np.asarray(qdot, dtype=float)
            if not np.all(np.isfinite(qdot)):
                qdot = np.zeros(n)
            if qdot_max is not None:
                qdot, _ = limit_joint_velocity(qdot, qdot_max)
            q = np.clip(q + dt * qdot, q_lower, q_upper)
            q_all[k + 1] = q
            step_time[k] = perf() - started
    return BareLoopResult(t=times, q=q_all, eval_time_s=eval_time, step_time_s=step_time)


def run_bare_diffik_scenario(scenario: Scenario, *, reference: ReferenceTrajectory | None = None,
                             q0: np.ndarray | None = None,
                             quiet_stdout: bool = True) -> BareLoopResult:
    """:func:`run_bare_diffik` on a scenario's model, references, duration and config.

    The scenario's method is ignored (the bare loop is always Drake's differential IK);
    its ``clik`` config supplies the rate, task set, gains and ``drake_diffik`` recipe.

    Args:
        scenario: The run (motion, model, obstacles, slice, duration, controller config).
        reference: Its references, if already computed (default: from the motion).
        q0: Initial pose (default: the pose ``drake_diffik`` settles to, as the runner's).
        quiet_stdout: As :func:`run_bare_diffik`.
    """
    from dataclasses import replace

    from cclik_drake.controller_config import DRAKE_DIFFIK
    from cclik_drake.core.methods import select_method
    from cclik_drake.model import load_robot_model
    from cclik_drake.runner import _initial_pose, make_scenario_reference
    from cclik_drake.scenario import resolve_robot_model

    scenario.validate()
    model_path = resolve_robot_model(scenario)
    config = replace(scenario.clik, method=select_method(scenario.clik.method, DRAKE_DIFFIK),
                     feedback_from_measured=False)
    if reference is None:
        _, robot = load_robot_model(model_path=model_path, obstacles=scenario.obstacles)
        reference = make_scenario_reference(scenario, robot)
    if q0 is None:
        q0 = _initial_pose(replace(scenario, clik=config), reference)
    end_time = reference.end_time
    if scenario.duration > 0:
        end_time = min(end_time, reference.start_time + scenario.duration)
    steps = int(round((end_time - reference.start_time) * config.rate))
    return run_bare_diffik(config, reference, q0, steps, model_path=model_path,
                           obstacles=scenario.obstacles, quiet_stdout=quiet_stdout)
