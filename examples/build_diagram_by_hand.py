"""Wire the retargeting diagram by hand: reference sources -> ConstrainedClik -> PD servos.

This is what ``cclik_drake.diagram_builder.build_scenario_diagram`` does for a scenario,
without the scenario, runner or CLI machinery, so every connection is visible:

    TrajectorySource (x_r) ──┐
    TrajectorySource (ẋ_r) ──┴─> ConstrainedClik ──desired_state──> MatrixGain (select
                                      │                             actuated joints)
                                commanded_position                        │
                                      v                                   v
                                VectorLogSink            servo MultibodyPlant (PD gains
                                                         from the SDF) ──state──> VectorLogSink

Run: ``python examples/build_diagram_by_hand.py --duration 3``
"""

from __future__ import annotations

import argparse

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    MatrixGain,
    TrajectorySource,
    VectorLogSink,
)

from cclik_drake.model import add_robot_model, load_robot_model
from cclik_drake.motion.default_motion import default_motion_clip
from cclik_drake.motion.reference import make_reference_trajectory
from cclik_drake.runner import robot_dimensions
from cclik_drake.systems.constrained_clik import ConstrainedClik, ConstrainedClikConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=4.0, help="simulated time [s]")
    parser.add_argument("--method", default="hybrid", help="CLIK method")
    parser.add_argument("--graphviz", metavar="FILE.dot", help="write the diagram's DOT")
    args = parser.parse_args()

    # The controller's own plant + scene graph (kinematics and distance queries only).
    clik_diagram, clik_robot = load_robot_model()
    config = ConstrainedClikConfig(rate=200.0, num_tasks=8)
    config.method.name = args.method
    reference = make_reference_trajectory(default_motion_clip(), robot_dimensions(clik_robot),
                                          task_names=config.resolved_task_names())

    builder = DiagramBuilder()
    clik = builder.AddSystem(ConstrainedClik(robot_diagram=clik_diagram, robot=clik_robot,
                                             config=config))
    x_r = builder.AddSystem(TrajectorySource(reference.position))
    xdot_r = builder.AddSystem(TrajectorySource(reference.velocity))
    builder.Connect(x_r.get_output_port(), clik.get_reference_position_input_port())
    builder.Connect(xdot_r.get_output_port(), clik.get_reference_velocity_input_port())

    # The simulated robot: a discrete plant whose joint PD servos track [q; q̇] of the CLIK.
    servo = add_robot_model(builder, time_step=1e-3)
    plant = servo.plant
    B = plant.MakeActuationMatrix()  # (n, nu): generalized velocities <- actuators
    select = np.block([[B.T, np.zeros_like(B.T)], [np.zeros_like(B.T), B.T]])
    to_actuators = builder.AddSystem(MatrixGain(select))
    builder.Connect(clik.get_desired_state_output_port(), to_actuators.get_input_port())
    builder.Connect(to_actuators.get_output_port(),
                    plant.get_desired_state_input_port(servo.model_instance))
    no_feedforward = builder.AddSystem(ConstantVectorSource(np.zeros(plant.num_actuators())))
    builder.Connect(no_feedforward.get_output_port(), plant.get_actuation_input_port())

    period = 1.0 / config.rate
    commanded = builder.AddSystem(VectorLogSink(plant.num_positions(), period))
    measured = builder.AddSystem(VectorLogSink(plant.num_multibody_states(), period))
    builder.Connect(clik.get_commanded_position_output_port(), commanded.get_input_port())
    builder.Connect(plant.get_state_output_port(), measured.get_input_port())
    diagram = builder.Build()
    if args.graphviz:
        with open(args.graphviz, "w") as f:
            f.write(diagram.GetGraphvizString(max_depth=1))

    simulator = Simulator(diagram)
    simulator.AdvanceTo(args.duration)
    context = simulator.get_context()
    q = commanded.FindLog(context).data().T
    q_measured = measured.FindLog(context).data().T[:, :plant.num_positions()]
    error = q - q_measured
    print(f"{args.method}: {q.shape[0]} controller steps over {args.duration:.2f} s; servo "
          f"tracking error RMS {np.sqrt(np.mean(error ** 2)):.4f} rad, "
          f"max {np.abs(error).max():.4f} rad")


if __name__ == "__main__":
    main()
