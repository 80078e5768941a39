# Unitree H1 (1.8 m), as Unitree publishes it (unitree_ros, BSD-3), read from the shared
# robots folder ($CCLIK_ROBOTS_DIR or <project>/../shared/robots). Upper-body retargeting
# as in the paper: the legs are welded at the nominal pose (straight), the floating base
# becomes the 6-DOF chain torso_x..torso_yaw (docs/robots.md), the controller moves the
# chain, torso_joint and the arms (8 joints). Descriptor offsets are ours (measured from
# the URDF's joint origins); H1's URDF has no hand link, so the wrist is 0.20 m along the
# forearm (elbow_link x) from the elbow.
name: Unitree H1
model: robots:h1_description/urdf/h1.urdf
frames:
  waist: {frame: pelvis}
  # Above the shoulder line (shoulder_roll_link origins are at z 0.439 in torso_link).
  neck: {frame: torso_link, offset: [0.0, 0.0, 0.49]}
  left_shoulder: {frame: left_shoulder_roll_link}
  right_shoulder: {frame: right_shoulder_roll_link}
  left_elbow: {frame: left_elbow_link}
  right_elbow: {frame: right_elbow_link}
  left_wrist: {frame: left_elbow_link, offset: [0.20, 0.0, 0.0]}
  right_wrist: {frame: right_elbow_link, offset: [0.20, 0.0, 0.0]}
held_joints: ["*_hip_*", "*_knee_joint", "*_ankle_joint"]
nominal_pose:
  # Soles on the ground with straight legs: pelvis 1.036 m up.
  torso_z: 1.036
  # Arms hanging, upper arms abducted 0.1 rad, elbows flexed 15 deg from straight
  # (H1's elbow is at 90 deg flexion at 0; +1.571 is straight).
  left_shoulder_roll_joint: 0.1
  right_shoulder_roll_joint: -0.1
  left_elbow_joint: 1.31
  right_elbow_joint: 1.31
floating_base:
  # torso_z is the pelvis height [m]: +-0.3 m around the nominal. x, y and yaw are
  # unbounded, as ASIMO's: the ground is, and clips that travel (a 4.4 m walk) or turn
  # are followed.
  lower: [-.inf, -.inf, 0.736, -0.785398, -0.785398, -.inf]
  upper: [.inf, .inf, 1.336, 0.785398, 0.785398, .inf]
servo_gains:
  # URDFs carry no transmissions: these actuators and gains are ours (first match wins).
  - {joints: "torso_[xy]", p: 2.0e+5, d: 6.0e+3}
  - {joints: torso_z, p: 1.0e+6, d: 1.4e+4}
  - {joints: "torso_roll", p: 5.0e+4, d: 1.0e+3}
  - {joints: "torso_pitch", p: 5.0e+4, d: 1.0e+3}
  - {joints: "torso_yaw", p: 2.0e+4, d: 3.0e+2}
  - {joints: torso_joint, p: 5.0e+3, d: 1.0e+2}
  - {joints: "*_shoulder_*", p: 2.0e+3, d: 45.0}
  - {joints: "*_elbow_joint", p: 1.0e+3, d: 13.0}
collision_pairs:
  drop_within: 0.005
  # Out of reach with the legs held: no controlled joint brings any part of the robot
  # near the knees and feet (the hands reach at most ~0.35 m below the pelvis, the knees
  # are 0.44 m below it; tests/test_robots.py checks this over random poses).
  # Skipping them keeps the broad phase cheap.
  remove: ["*_knee_*", "*_ankle_*"]
