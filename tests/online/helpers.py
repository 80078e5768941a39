"""Helpers shared by the online tests."""

from __future__ import annotations

from cclik_drake.online.protocol import PoseFrame


def clip_frame(clip, index: int, *, seq: int | None = None, t: float | None = None,
               drop: tuple[str, ...] = ()) -> PoseFrame:
    """Frame ``index`` of ``clip`` as a pose frame (optionally without some joints)."""
    joints = {name: tuple(clip.positions[index, j].tolist())
              for j, name in enumerate(clip.joint_names) if name not in drop}
    return PoseFrame(seq=index if seq is None else seq,
                     t=float(clip.times[index]) if t is None else t, joints=joints,
                     rig=clip.rig)
