# Test scenarios (the pattern of Drake's examples/hardware_sim/test/test_scenarios.yaml):
# tests/test_scenarios.py builds and runs each for a fraction of a second.

# Every field at its default (the embedded default motion, hybrid, 8 descriptors,
# kinematic, no display): the defaults must always work.
Defaults: {}

# Every option set once, to a non-default value where one makes sense.
OneOfEverything:
  # A shipped robot description, with its model file given explicitly (replaces the
  # description's model: the path a user gives for a robot kept elsewhere).
  robot: asimo
  model: "models/sdf/asimo.sdf"
  motion: default
  # Only read for DeepMimic clips (covered by tests/motion/test_deepmimic.py).
  character: ""
  # Only read for rigs without a built-in map (covered by tests/motion/test_joint_map.py).
  joint_map: ""
  duration: 2.0
  reference:
    cutoff_hz: 5.0
    align_heading: false
    repair_jumps: false
    start: 1.0
    end: 4.0
    settle_time: 0.5
  clik:
    rate: 250.0
    num_tasks: 4
    # Overrides num_tasks.
    task_names: [waist, neck, left_elbow, right_elbow, left_wrist, right_wrist]
    # Recipe of method drake_diffik (unused by hybrid, but every option is set once).
    drake_diffik: {cartesian_qp_weight: 50.0, posture_gain: 0.5, nominal_posture: current,
                   safety_distance: 0.003, influence_distance: 0.2,
                   joint_limit_min_margin: 0.005, joint_limit_influence_margin: 0.2,
                   command: pose, pose_gain: 0.8, pose_speed_limit: 2.0}
    method:
      name: hybrid
      clik: {damping: 0.04, gains: 15.0, max_damping: 0.1, singular_threshold: 0.04}
      weighting:
        rho: 1.0
        alpha: 40.0
        beta: 2.0
        distance_floor: 0.002
        influence_distance: 0.2
        use_joint_limits: true
        max_weight: 1.0e+8
      gradient_projection:
        gain: 2.0e-4
        rho: 1.0
        alpha: 40.0
        beta: 2.0
        distance_floor: 0.002
        influence_distance: 0.12
      virtual_surface:
        critical_distance: 0.04
        restoring_rate: 8.0
        max_redirect_speed: 1.5
        min_redirect_effect: 2.0e-3
      hybrid_critical_distance: 0.02
    task_gains: {left_wrist: 25.0, right_wrist: 25.0}
    joint_velocity_limit_scale: 0.8
    feedback_from_measured: true
    closed_form_distances: false
  servo:
    enabled: true
    time_step: 0.0005
    gain_scale: 1.5
  visualization:
    meshcat: true
    show_collision: false
    publish_period: 0.05
  obstacles:
    - name: punching_bag
      shape: box
      size: [0.15, 0.15, 0.3]
      position: [0.55, 0.3, 1.05]
      rpy: [0.0, 0.0, 0.3]
    - name: ball
      shape: sphere
      size: [0.06]
      position: [0.45, -0.35, 0.9]
      rpy: [0.0, 0.0, 0.0]
