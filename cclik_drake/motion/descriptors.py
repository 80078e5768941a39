"""The eight task descriptors of the paper's retargeting, shared by the motion pipeline.

Kept in this tiny, dependency-free module so that reading motions never imports the
heavier pydrake model modules.
"""

from __future__ import annotations

__all__ = ["DESCRIPTORS", "SEGMENTS"]

DESCRIPTORS: tuple[str, ...] = (
    "waist",
    "neck",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
)
"""Task descriptors in their canonical order (paper section IV: waist, neck, shoulders,
elbows and wrists of the human are tracked by the corresponding robot frames)."""

SEGMENTS: tuple[tuple[str, str], ...] = (
    ("waist", "neck"),
    ("neck", "left_shoulder"),
    ("neck", "right_shoulder"),
    ("left_shoulder", "left_elbow"),
    ("right_shoulder", "right_elbow"),
    ("left_elbow", "left_wrist"),
    ("right_elbow", "right_wrist"),
)
"""The kinematic chain over the descriptors as (parent, child) pairs, parents first."""
