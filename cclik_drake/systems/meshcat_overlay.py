"""A Meshcat overlay: reference and achieved task descriptors, and the closest pair."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import Context, EventStatus, LeafSystem

from cclik_drake.exceptions import ConfigError

__all__ = [
    "ACHIEVED_RGBA",
    "MeshcatOverlay",
    "REFERENCE_RGBA",
    "distance_color",
    "distance_level",
]

REFERENCE_RGBA = Rgba(1.0, 0.55, 0.0, 0.45)
"""Colour of the reference descriptor spheres (translucent orange)."""

ACHIEVED_RGBA = Rgba(0.15, 0.45, 1.0, 0.85)
"""Colour of the achieved descriptor spheres (blue)."""

# Shortest drawn segment [m], so coincident witness points (contact) stay visible.
_MIN_SEGMENT_LENGTH = 1e-3


def distance_color(distance: float, safe_distance: float = 0.05) -> tuple[float, float, float]:
    """Colour of a signed distance: green when safe, through yellow, to red at contact.

    With ``s = clip(distance / safe_distance, 0, 1)``, the colour is red ``(1, 0, 0)``
    at ``s = 0`` (touching or penetrating), yellow ``(1, 1, 0)`` at ``s = 0.5`` and green
    ``(0, 1, 0)`` at ``s = 1`` (``distance >= safe_distance``), linear in between.

    Args:
        distance: Signed distance [m] (negative: penetration).
        safe_distance: Distance at and beyond which the colour is pure green [m].

    Returns:
        ``(r, g, b)`` in [0, 1].
    """
    s = float(np.clip(distance / safe_distance, 0.0, 1.0)) if np.isfinite(distance) else 1.0
    if s >= 0.5:
        return (2.0 * (1.0 - s), 1.0, 0.0)
    return (1.0, 2.0 * s, 0.0)


def distance_level(distance: float, num_levels: int, safe_distance: float = 0.05) -> int:
    """Index of the colour level drawn for ``distance``: 0 is red, ``num_levels - 1`` green.

    The continuous map of :func:`distance_color` is sampled at ``num_levels`` evenly
    spaced values of ``s``; this returns the nearest one.

    Args:
        distance: Signed distance [m]; non-finite counts as safe.
        num_levels: Number of colour levels (>= 2).
        safe_distance: Distance of pure green [m].
    """
    s = float(np.clip(distance / safe_distance, 0.0, 1.0)) if np.isfinite(distance) else 1.0
    return int(round(s * (num_levels - 1)))


class MeshcatOverlay(LeafSystem):
    """Draws task descriptors and the closest checked pair in Meshcat.

    Each reference descriptor is a translucent orange sphere, each achieved descriptor
    a smaller blue sphere, and the closest pair's witness points are joined by a thin
    cylinder coloured by the pair's signed distance (see :func:`distance_color`: green at
    ``>= safe_distance``, yellow halfway, red at contact or penetration).

    .. pydrake_system::

        name: MeshcatOverlay
        input_ports:
        - reference_position
        - achieved_position
        - closest_pair

    ``reference_position`` (3 nt) and ``achieved_position`` (3 nt) are descriptor
    positions in world [m], in ``task_names`` order; ``closest_pair`` (7) is
    ``[d, p_WCa (3), p_WCb (3)]`` as produced by ``KinematicsMonitor`` (a non-finite
    ``d`` hides the segment).

    Every Meshcat object is created in the constructor (and created again by an
    initialization event, in case the scene was cleared between runs); the periodic and
    forced publish events only set transforms and properties, always with
    ``time_in_recording=context.get_time()``, so a Meshcat recording (started with
    ``Meshcat.StartRecording`` or ``MeshcatVisualizer.StartRecording``) replays the
    overlay too. The system keeps no per-context Python state.

    Meshcat animations can change transforms and properties but not materials, so the
    segment's colour is drawn from ``num_color_levels`` pre-made segments of which
    exactly one is visible: the colour map is quantised to that many levels.

    Scene tree under ``/<prefix>``: ``reference/<task>``, ``achieved/<task>``,
    ``closest_pair`` (placed at the segment midpoint, z along the segment),
    ``closest_pair/scaled`` (z scaled to the segment length) and
    ``closest_pair/scaled/level_<k>`` (k = 0 red ... num_color_levels - 1 green).

    Args:
        meshcat: The Meshcat instance to draw in.
        task_names: Descriptor names, in input order (nt of them).
        publish_period: Period of the publish event [s].
        reference_radius: Radius of the reference spheres [m].
        achieved_radius: Radius of the achieved spheres [m].
        prefix: Meshcat path prefix (no leading slash needed).
        segment_radius: Radius of the closest-pair cylinder [m].
        safe_distance: Distance drawn pure green [m].
        num_color_levels: Number of colour levels of the segment (>= 2).

    Raises:
        ConfigError: Empty task list, non-positive period, radii or distance, a bad
            prefix or fewer than two colour levels.
    """

    def __init__(self, *, meshcat: Meshcat, task_names: Sequence[str], publish_period: float,
                 reference_radius: float = 0.025, achieved_radius: float = 0.018,
                 prefix: str = "overlay", segment_radius: float = 0.004,
                 safe_distance: float = 0.05, num_color_levels: int = 11) -> None:
        super().__init__()
        task_names = tuple(str(name) for name in task_names)
        if not task_names:
            raise ConfigError("MeshcatOverlay needs at least one task name")
        for label, value in (("publish_period", publish_period),
                             ("reference_radius", reference_radius),
                             ("achieved_radius", achieved_radius),
                             ("segment_radius", segment_radius),
                             ("safe_distance", safe_distance)):
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"MeshcatOverlay {label} must be > 0, got {value}")
        if int(num_color_levels) < 2:
            raise ConfigError(f"MeshcatOverlay num_color_levels must be >= 2, "
                              f"got {num_color_levels}")
        root = "/" + str(prefix).strip("/")
        if root == "/":
            raise ConfigError("MeshcatOverlay prefix must not be empty")
        self._meshcat = meshcat
        self._task_names = task_names
        self._reference_radius = float(reference_radius)
        self._achieved_radius = float(achieved_radius)
        self._segment_radius = float(segment_radius)
        self._safe_distance = float(safe_distance)
        self._num_levels = int(num_color_levels)
        self._root = root
        self._reference_paths = tuple(f"{root}/reference/{name}" for name in task_names)
        self._achieved_paths = tuple(f"{root}/achieved/{name}" for name in task_names)
        self._pair_path = f"{root}/closest_pair"
        self._scaled_path = f"{self._pair_path}/scaled"
        self._level_paths = tuple(f"{self._scaled_path}/level_{k:02d}"
                                  for k in range(self._num_levels))

        nt = len(task_names)
        self._reference_input = self.DeclareVectorInputPort("reference_position", 3 * nt)
        self._achieved_input = self.DeclareVectorInputPort("achieved_position", 3 * nt)
        self._pair_input = self.DeclareVectorInputPort("closest_pair", 7)
        self.DeclarePeriodicPublishEvent(float(publish_period), 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)
        self.DeclareInitializationPublishEvent(self._initialize)
        self._create_objects()

    @property
    def task_names(self) -> tuple[str, ...]:
        """Descriptor names, in input order."""
        return self._task_names

    @property
    def prefix(self) -> str:
        """Root Meshcat path of the overlay (with a leading slash)."""
        return self._root

    @property
    def reference_paths(self) -> tuple[str, ...]:
        """Meshcat paths of the reference spheres, in task order."""
        return self._reference_paths

    @property
    def achieved_paths(self) -> tuple[str, ...]:
        """Meshcat paths of the achieved spheres, in task order."""
        return self._achieved_paths

    @property
    def closest_pair_path(self) -> str:
        """Meshcat path of the closest-pair segment (the transformed group)."""
        return self._pair_path

    @property
    def level_paths(self) -> tuple[str, ...]:
        """Meshcat paths of the segment's colour levels, red (0) to green (last)."""
        return self._level_paths

    def level_rgba(self, level: int) -> Rgba:
        """Colour of segment colour level ``level`` (0 red ... last green)."""
        distance = self._safe_distance * level / (self._num_levels - 1)
        r, g, b = distance_color(distance, self._safe_distance)
        return Rgba(r, g, b, 1.0)

    def get_reference_position_input_port(self):
        """The ``reference_position`` input port (3 nt) [m]."""
        return self._reference_input

    def get_achieved_position_input_port(self):
        """The ``achieved_position`` input port (3 nt) [m]."""
        return self._achieved_input

    def get_closest_pair_input_port(self):
        """The ``closest_pair`` input port (7): ``[d, p_WCa, p_WCb]`` [m]."""
        return self._pair_input

    def _create_objects(self) -> None:
        meshcat = self._meshcat
        for path in self._reference_paths:
            meshcat.SetObject(path, Sphere(self._reference_radius), REFERENCE_RGBA)
        for path in self._achieved_paths:
            meshcat.SetObject(path, Sphere(self._achieved_radius), ACHIEVED_RGBA)
        # A unit-length cylinder along z, centred; the "scaled" group stretches it.
        for level, path in enumerate(self._level_paths):
            meshcat.SetObject(path, Cylinder(self._segment_radius, 1.0),
                              self.level_rgba(level))
            meshcat.SetProperty(path, "visible", False)
        meshcat.SetProperty(self._pair_path, "visible", False)

    def _initialize(self, context: Context) -> EventStatus:
        self._create_objects()
        return self._publish(context)

    def _publish(self, context: Context) -> EventStatus:
        meshcat = self._meshcat
        t = context.get_time()
        reference = self._reference_input.Eval(context).reshape(-1, 3)
        achieved = self._achieved_input.Eval(context).reshape(-1, 3)
        for path, p_WR in zip(self._reference_paths, reference, strict=True):
            meshcat.SetTransform(path, RigidTransform(p_WR), t)
        for path, p_WA in zip(self._achieved_paths, achieved, strict=True):
            meshcat.SetTransform(path, RigidTransform(p_WA), t)

        pair = self._pair_input.Eval(context)
        distance = float(pair[0])
        p_WCa, p_WCb = pair[1:4], pair[4:7]
        if not (np.isfinite(distance) and np.all(np.isfinite(pair[1:]))):
            meshcat.SetProperty(self._pair_path, "visible", False, t)
            return EventStatus.Succeeded()
        X_WS, length = _segment_pose(p_WCa, p_WCb)
        meshcat.SetTransform(self._pair_path, X_WS, t)
        meshcat.SetProperty(self._scaled_path, "scale", [1.0, 1.0, length], t)
        shown = distance_level(distance, self._num_levels, self._safe_distance)
        for level, path in enumerate(self._level_paths):
            meshcat.SetProperty(path, "visible", level == shown, t)
        meshcat.SetProperty(self._pair_path, "visible", True, t)
        return EventStatus.Succeeded()


def _segment_pose(p_WCa: np.ndarray, p_WCb: np.ndarray) -> tuple[RigidTransform, float]:
    """Pose (midpoint, z along Ca -> Cb) and drawn length [m] of the segment Ca-Cb."""
    p_CaCb = np.asarray(p_WCb, dtype=float) - np.asarray(p_WCa, dtype=float)
    length = float(np.linalg.norm(p_CaCb))
    if length > 1e-9:
        R_WS = RotationMatrix.MakeFromOneVector(p_CaCb, 2)
    else:
        R_WS = RotationMatrix()
    p_WM = 0.5 * (np.asarray(p_WCa, dtype=float) + np.asarray(p_WCb, dtype=float))
    return RigidTransform(R_WS, p_WM), max(length, _MIN_SEGMENT_LENGTH)
