"""Small valid motion files (BVH, DeepMimic, ASF/AMC) that the robustness tests mangle."""

from __future__ import annotations

import json

# A tiny cm-scale BVH (1.7 m tall): an unknown rig, so it reads but needs a joint map.
GOOD_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 50 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 40 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 20 0
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 60 0 0 0 0 0 0 0 0 0 0
0 60 0 10 0 0 5 0 0 0 5 0
0 60 0 20 0 0 10 0 0 0 10 0
"""

# Every non-root joint of DeepMimic's humanoid3d, in ID order: (name, type, parent,
# attach [m], y-up). Round offsets of our own, same structure and row layout (44 numbers).
DEEPMIMIC_JOINTS = [
    ("root", "none", -1, (0, 0, 0)),
    ("chest", "spherical", 0, (0, 0.2, 0)),
    ("neck", "spherical", 1, (0, 0.2, 0)),
    ("right_hip", "spherical", 0, (0, 0, 0.1)),
    ("right_knee", "revolute", 3, (0, -0.4, 0)),
    ("right_ankle", "spherical", 4, (0, -0.4, 0)),
    ("right_shoulder", "spherical", 1, (0, 0.2, 0.2)),
    ("right_elbow", "revolute", 6, (0, -0.3, 0)),
    ("right_wrist", "fixed", 7, (0, -0.25, 0)),
    ("left_hip", "spherical", 0, (0, 0, -0.1)),
    ("left_knee", "revolute", 9, (0, -0.4, 0)),
    ("left_ankle", "spherical", 10, (0, -0.4, 0)),
    ("left_shoulder", "spherical", 1, (0, 0.2, -0.2)),
    ("left_elbow", "revolute", 12, (0, -0.3, 0)),
    ("left_wrist", "fixed", 13, (0, -0.25, 0)),
]
_WIDTH = {"spherical": 4, "revolute": 1, "fixed": 0}
DEEPMIMIC_ROW_LENGTH = 1 + 7 + sum(_WIDTH[kind] for _, kind, _, _ in DEEPMIMIC_JOINTS[1:])


def deepmimic_character() -> str:
    """A humanoid3d-shaped DeepMimic character file."""
    joints = [{"ID": k, "Name": name, "Type": kind, "Parent": parent,
               "AttachX": x, "AttachY": y, "AttachZ": z,
               "AttachThetaX": 0, "AttachThetaY": 0, "AttachThetaZ": 0}
              for k, (name, kind, parent, (x, y, z)) in enumerate(DEEPMIMIC_JOINTS)]
    return json.dumps({"Skeleton": {"Joints": joints}, "BodyDefs": []}, indent=1)


def deepmimic_row(duration: float = 1 / 30, elbow: float = 0.0) -> list[float]:
    """One frame row: standing, both elbows bent by ``elbow`` [rad]."""
    row = [duration, 0.0, 0.9, 0.0, 1.0, 0.0, 0.0, 0.0]
    for name, kind, _, _ in DEEPMIMIC_JOINTS[1:]:
        if kind == "spherical":
            row += [1.0, 0.0, 0.0, 0.0]
        elif kind == "revolute":
            row.append(elbow if name.endswith("elbow") else 0.0)
    return row


def deepmimic_motion(rows: list[list[float]] | None = None) -> str:
    """DeepMimic motion JSON, one row per line (default: 5 valid frames)."""
    if rows is None:
        rows = [deepmimic_row(elbow=0.2 * k) for k in range(4)] + [deepmimic_row(0.0)]
    body = ",\n".join("[" + ", ".join(repr(v) for v in row) + "]" for row in rows)
    return '{\n"Loop": "wrap",\n"Frames":\n[\n' + body + "\n]\n}\n"


GOOD_DEEPMIMIC = deepmimic_motion()

# A root and two bones (hand-written, inches), with an AMC of three frames.
GOOD_ASF = """:version 1.10
:name test
:units
  mass 1.0
  length 0.45
  angle deg
:root
  order TX TY TZ RX RY RZ
  axis XYZ
  position 0 0 0
  orientation 0 0 0
:bonedata
  begin
    id 1
    name upper
    direction 0 1 0
    length 10
    axis 0 0 0 XYZ
    dof rx ry rz
  end
  begin
    id 2
    name lower
    direction 1 0 0
    length 5
    axis 0 0 90 XYZ
    dof rx
  end
:hierarchy
  begin
    root upper
    upper lower
  end
"""

GOOD_AMC = """:FULLY-SPECIFIED
:DEGREES
1
root 0 16 0 0 0 0
upper 0 0 0
lower 0
2
root 0 16 0 0 0 0
upper 0 0 10
lower 20
3
root 0 16 0 0 0 0
upper 0 0 20
lower 40
"""

MINIMAL_SDF = """<?xml version="1.0"?>
<sdf version="1.9">
  <model name="box">
    <link name="base">
      <inertial><mass>1</mass></inertial>
    </link>
  </model>
</sdf>
"""
"""A valid SDFormat file that is not a 14-DOF humanoid."""
