"""Run a scenario end to end: motion -> references -> diagram -> Simulator -> RunRecord."""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import math
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from cclik_drake.diagram_builder import (
    ScenarioDiagram,
    build_scenario_diagram,
    settle_initial_pose,
)
from cclik_drake.exceptions import ConfigError
from cclik_drake.model import RobotModel, model_description
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.joint_map import load_joint_map
from cclik_drake.motion.reading import read_motion
from cclik_drake.motion.reference import ReferenceTrajectory, make_reference_trajectory
from cclik_drake.motion.scaling import RobotDimensions
from cclik_drake.run_record import RunRecord
from cclik_drake.scenario import (
    DEFAULT_MOTION,
    Scenario,
    resolve_motion_path,
    resolve_robot_model,
    scenario_to_dict,
)
from cclik_drake.systems.controllers import (
    ControllerModel,
    load_controller_model,
    make_controller,
)

__all__ = ["ScenarioRun", "load_motion_clip", "make_scenario_reference", "run_scenario"]

_log = logging.getLogger(__name__)


class ScenarioRun(NamedTuple):
    """The result of :func:`run_scenario`.

    Attributes:
        record: Everything recorded, in the RUN.npz format.
        handles: The built diagram and its systems.
        simulator: The simulator (its context holds the final state).
        wall_time_s: Wall time of the simulation [s].
    """

    record: RunRecord
    handles: ScenarioDiagram
    simulator: Simulator
    wall_time_s: float


def load_motion_clip(scenario: Scenario) -> MotionClip:
    """Read the scenario's motion (or the embedded default)."""
    motion = resolve_motion_path(scenario.motion)
    if motion == DEFAULT_MOTION:
        from cclik_drake.motion.default_motion import default_motion_clip

        return default_motion_clip()
    return read_motion(motion, character=scenario.character or None)


def robot_dimensions(robot: RobotModel) -> RobotDimensions:
    """Descriptor positions of the robot's neutral pose (the scaling anchor)."""
    from cclik_drake.motion.descriptors import DESCRIPTORS

    context = robot.plant.CreateDefaultContext()
    robot.plant.SetPositions(context, robot.q_neutral)
    positions = robot.descriptor_positions(context, DESCRIPTORS)
    return RobotDimensions(neutral_positions=dict(zip(DESCRIPTORS, positions,
                                                      strict=True)))


def make_scenario_reference(scenario: Scenario, robot: RobotModel,
                            clip: MotionClip | None = None) -> ReferenceTrajectory:
    """Filtered, scaled task-descriptor references of the scenario's motion."""
    clip = clip if clip is not None else load_motion_clip(scenario)
    joint_map = load_joint_map(scenario.joint_map) if scenario.joint_map else None
    ref = scenario.reference
    return make_reference_trajectory(
        clip, robot_dimensions(robot), task_names=scenario.clik.resolved_task_names(),
        joint_map=joint_map, cutoff_hz=ref.cutoff_hz,
        start=ref.start if ref.start >= 0 else None,
        end=ref.end if ref.end >= 0 else None,
        align_heading=ref.align_heading, repair_jumps=ref.repair_jumps)


def _initial_pose(scenario: Scenario, reference: ReferenceTrajectory,
                  model: ControllerModel | None = None) -> np.ndarray:
    config = scenario.clik
    if config.feedback_from_measured:
        from dataclasses import replace

        config = replace(config, feedback_from_measured=False)
    # The scenario's own controller (ConstrainedClik, or DrakeDiffIk for drake_diffik).
    clik = make_controller(config=config, model_path=resolve_robot_model(scenario),
                           obstacles=scenario.obstacles, model=model)
    return settle_initial_pose(clik, reference, scenario.reference.settle_time)


@contextlib.contextmanager
def frozen_heap():
    """Keep Python's cyclic garbage collector off what exists now (``gc.freeze``) while
    the block runs, e.g. a control loop: the collections its allocations trigger then
    scan only the loop's own young objects, not the models, diagrams and contexts, whose
    full scan took 34 ms when one fell due inside a retargeting loop. The collector still
    runs; the frozen objects are collectable again afterwards."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def run_scenario(scenario: Scenario, *, meshcat: Meshcat | None = None,
                 reference: ReferenceTrajectory | None = None, progress: bool = False,
                 motion_label: str | None = None, realtime_rate: float = 0.0,
                 on_simulator=None) -> ScenarioRun:
    """Simulate ``scenario`` and record it.

    Args:
        scenario: What to run.
        meshcat: Meshcat for live display (used when ``scenario.visualization.meshcat``).
        reference: Precomputed references (default: from the scenario's motion).
        progress: Show a progress bar on stderr.
        motion_label: ``motion_path`` stored in the record (default the scenario's).
        realtime_rate: Simulator target real-time rate (0: as fast as possible).
        on_simulator: Optional callback ``f(simulator, handles)`` called before running
            (e.g. to start a Meshcat recording).
    """
    scenario.validate()
    model_path = resolve_robot_model(scenario)
    # The robot model is loaded once: the references' scaling, the settling controller,
    # the controller and its monitors share it (see build_scenario_diagram).
    model = load_controller_model(config=scenario.clik, model_path=model_description(model_path),
                                  obstacles=scenario.obstacles)
    if reference is None:
        reference = make_scenario_reference(scenario, model.robot)
    q0 = _initial_pose(scenario, reference, model)
    handles = build_scenario_diagram(scenario=scenario, reference=reference,
                                     q_initial=q0, meshcat=meshcat, controller_model=model)
    end_time = reference.end_time
    if scenario.duration > 0:
        end_time = min(end_time, reference.start_time + scenario.duration)
    if not math.isfinite(end_time) or end_time < 0:
        raise ConfigError(f"cannot simulate to t={end_time}")

    simulator = Simulator(handles.diagram)
    context = simulator.get_mutable_context()
    context.SetTime(reference.start_time)
    if handles.servo_robot is not None:
        plant = handles.servo_robot.plant
        plant.SetPositions(plant.GetMyMutableContextFromRoot(context), q0)
    simulator.set_target_realtime_rate(realtime_rate)
    if on_simulator is not None:
        on_simulator(simulator, handles)
    simulator.Initialize()

    started = time.perf_counter()
    period = handles.controller.period
    chunk = max(period, 0.25)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(end_time - reference.start_time, 3), unit="sim s",
                   desc="retarget", leave=False, dynamic_ncols=True)
    t = reference.start_time
    with frozen_heap():
        while t < end_time - 1e-12:
            t_next = min(end_time, t + chunk)
            simulator.AdvanceTo(t_next)
            if bar is not None:
                bar.update(round(t_next - t, 3))
            t = t_next
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - started
    record = _make_record(scenario, handles, context, model_path,
                          motion_label or str(resolve_motion_path(scenario.motion)),
                          reference)
    return ScenarioRun(record=record, handles=handles, simulator=simulator, wall_time_s=wall)


def _log_data(handles: ScenarioDiagram, context, name: str) -> tuple[np.ndarray, np.ndarray]:
    sink = handles.loggers[name]
    log = sink.FindLog(context)
    return log.sample_times().copy(), log.data().T.copy()


def _dedupe(times: np.ndarray, data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop repeated samples at the same time (the final forced publish)."""
    keep = np.ones(times.size, dtype=bool)
    keep[1:] = np.diff(times) > 1e-12
    return times[keep], data[keep]


def _make_record(scenario: Scenario, handles: ScenarioDiagram, context, model_path: Path,
                 motion_path: str, reference: ReferenceTrajectory) -> RunRecord:
    robot = handles.clik_robot
    nt = len(handles.controller.task_names)
    t, q = _dedupe(*_log_data(handles, context, "q"))
    series = {name: _dedupe(*_log_data(handles, context, name))[1]
              for name in handles.loggers if name != "q"}
    counters = series["counters"]
    # counters[k, 3] is the wall time of the update that produced q[k]; align each step
    # time with the sample it produced (the first sample is the initial state).
    step_time = counters[:, 3].copy()
    if step_time.size > 1:
        step_time[0] = step_time[1]
    clamp_count = counters[:, 1].astype(int)
    params = scenario_to_dict(scenario)
    params["resolved_model_path"] = str(robot.model_path)
    if robot.description is not None and robot.description.source:
        params["robot_description"] = robot.description.source
    params["task_names"] = list(handles.controller.task_names)
    params["controller_period_s"] = handles.controller.period
    if reference.cleanup is not None:
        # leading_frames_dropped, leading_time_dropped_s, motion_jumps (docs/motion_cleanup.md)
        params.update(reference.cleanup.to_params())
    extra = {}
    if handles.servo_robot is not None:
        n = robot.plant.num_positions()
        extra["q_measured"] = series["state_measured"][:, :n]
        x_measured, extra["pair_distance_measured"] = handles.measured_monitor.outputs_at(
            extra["q_measured"])
        extra["x_measured"] = x_measured.reshape(-1, nt, 3)
    # What the commanded-pose monitor gives at each logged q (KinematicsMonitor.outputs_at).
    x, pair_distance = handles.commanded_monitor.outputs_at(q)
    return RunRecord(
        t=t, q=q, joint_names=np.array(robot.joint_names),
        task_names=np.array(handles.controller.task_names),
        x_ref=series["x_ref"].reshape(-1, nt, 3), x=x.reshape(-1, nt, 3),
        pair_names=np.array([pair.name for pair in robot.collision_pairs]),
        pair_distance=pair_distance, step_time_s=step_time,
        method=scenario.clik.method.name, model_path=str(robot.model_path),
        motion_path=motion_path, params=json.loads(json.dumps(params, default=str)),
        q_lower=np.asarray(robot.q_lower), q_upper=np.asarray(robot.q_upper),
        w_diag=series["weights"], clamp_count=clamp_count, **extra)
