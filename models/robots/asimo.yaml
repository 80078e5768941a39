# The ASIMO-proportioned humanoid (models/sdf/asimo.sdf) as a robot description.
# Its SDF already has what a description adds to other models: the 6-DOF virtual torso
# chain (no floating base), drake:controller_gains on every joint, the virtual limits
# (docs in the SDF header) and drake:collision_filter_group entries for connected
# segments, so this file only names the descriptor frames. See docs/robots.md.
name: ASIMO (proportioned model)
model: ../sdf/asimo.sdf
frames:
  waist: {frame: waist}
  neck: {frame: neck}
  left_shoulder: {frame: left_shoulder}
  right_shoulder: {frame: right_shoulder}
  # SDFormat joint frames: the elbow descriptors are the elbow joints' child-side frames.
  left_elbow: {frame: left_elbow}
  right_elbow: {frame: right_elbow}
  left_wrist: {frame: left_wrist}
  right_wrist: {frame: right_wrist}
collision_pairs:
  # Discovery keeps every pair the SDF's filter groups leave (33): none is closer than
  # this at the neutral pose.
  drop_within: 0.005
