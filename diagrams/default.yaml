# Scenarios of the embedded synthetic default motion (12 s of boxing, arm folding and
# torso twisting authored in cclik_drake/motion/default_motion.py), which needs no mocap
# files. Run with `cclik-drake scenario run diagrams/default.yaml --name DefaultMotion`;
# Meshcat opens at the printed URL. Renderings: diagrams/default__<Name>.svg.

# The default method (constrained_qp) with all eight descriptors; the commanded joint
# positions drive the simulated robot's PD joint servos (a discrete MultibodyPlant, gains
# from the SDF's drake:controller_gains) and the simulated robot is shown in Meshcat.
DefaultMotion:
  motion: default
  clik:
    num_tasks: 8
    method: {name: constrained_qp}
  servo:
    enabled: true
  visualization:
    meshcat: true

# The same with the CLIK loop closed on the servo plant's measured joint state instead
# of the controller's internally integrated state.
DefaultMotionFeedback:
  motion: default
  clik:
    num_tasks: 8
    method: {name: constrained_qp}
    feedback_from_measured: true
  servo:
    enabled: true
  visualization:
    meshcat: true
