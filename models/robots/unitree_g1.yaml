# Unitree G1 (1.3 m, 29 DOF rev 1.0), as Unitree publishes it (unitree_ros, BSD-3), read
# from the shared robots folder ($CCLIK_ROBOTS_DIR or <project>/../shared/robots). Its
# STL collision meshes are converted to OBJ in the user cache (docs/robots.md). Upper-body
# retargeting as in the paper: legs and wrists welded at the nominal pose; the floating
# base becomes the 6-DOF chain torso_x..torso_yaw; the controller moves the chain, the
# three waist joints and 4 joints per arm (17). Descriptor offsets are ours.
name: Unitree G1
model: robots:g1_description/g1_29dof_rev_1_0.urdf
frames:
  waist: {frame: pelvis}
  # Above the shoulder line (shoulder_roll_link origins are 0.245 m above torso_link).
  neck: {frame: torso_link, offset: [0.0, 0.0, 0.30]}
  left_shoulder: {frame: left_shoulder_roll_link}
  right_shoulder: {frame: right_shoulder_roll_link}
  left_elbow: {frame: left_elbow_link}
  right_elbow: {frame: right_elbow_link}
  # The wrist pitch joint, 0.138 m along the forearm from the elbow.
  left_wrist: {frame: left_wrist_pitch_link}
  right_wrist: {frame: right_wrist_pitch_link}
held_joints: ["*_hip_*", "*_knee_joint", "*_ankle_*", "*_wrist_*"]
nominal_pose:
  # Soles (the ankle contact spheres) on the ground with straight legs: pelvis 0.792 m up.
  torso_z: 0.792
  # Arms hanging, upper arms abducted 0.15 rad, elbows flexed 15 deg from straight
  # (G1's elbow is at 90 deg flexion at 0; +1.571 is straight).
  left_shoulder_roll_joint: 0.15
  right_shoulder_roll_joint: -0.15
  left_elbow_joint: 1.31
  right_elbow_joint: 1.31
floating_base:
  # torso_z is the pelvis height [m]: +-0.3 m around the nominal. x, y and yaw are
  # unbounded, as ASIMO's: the ground is, and clips that travel (a 4.4 m walk) or turn
  # are followed.
  lower: [-.inf, -.inf, 0.492, -0.785398, -0.785398, -.inf]
  upper: [.inf, .inf, 1.092, 0.785398, 0.785398, .inf]
servo_gains:
  # URDFs carry no transmissions: these actuators and gains are ours (first match wins).
  - {joints: "torso_[xy]", p: 2.0e+5, d: 6.0e+3}
  - {joints: torso_z, p: 1.0e+6, d: 1.4e+4}
  - {joints: "torso_roll", p: 5.0e+4, d: 1.0e+3}
  - {joints: "torso_pitch", p: 5.0e+4, d: 1.0e+3}
  - {joints: "torso_yaw", p: 2.0e+4, d: 3.0e+2}
  - {joints: "waist_*", p: 5.0e+3, d: 1.0e+2}
  - {joints: "*_shoulder_*", p: 2.0e+3, d: 45.0}
  - {joints: "*_elbow_joint", p: 1.0e+3, d: 13.0}
collision_pairs:
  drop_within: 0.005
  # Out of reach with the legs held: no controlled joint brings any part of the robot
  # near the knees and feet (the hands reach at most ~0.35 m below the pelvis, the knees
  # are 0.44 m below it; tests/test_robots.py checks this over random poses).
  # Skipping them keeps the broad phase cheap.
  remove: ["*_knee_*", "*_ankle_*"]
