"""Record a run in Meshcat and save it as a self-contained HTML replay.

The replay opens on a three-quarter front view that frames the robot
(:func:`robot_camera_view`: computed from the robot's geometry over the recorded
configurations, so it fits any robot), and its camera follows the robot's waist as it
travels (a small script added to the page; press F in the page to toggle).
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from pydrake.geometry import CalcObb, Meshcat, MeshcatAnimation

from cclik_drake.atomic_io import atomic_write_text
from cclik_drake.diagram_builder import ScenarioDiagram
from cclik_drake.exceptions import ConfigError

__all__ = [
    "CameraView",
    "finish_recording",
    "frame_box",
    "robot_camera_view",
    "save_html_replay",
    "set_camera_view",
    "start_recording",
]

_log = logging.getLogger(__name__)

# Meshcat's default camera: a three.js PerspectiveCamera with a 75 degree vertical
# field of view (meshcat's Viewer.create_camera).
MESHCAT_VERTICAL_FOV_DEG = 75.0
_MAX_SAMPLES = 60  # configurations of a recording used to size the view
_FOLLOWED_DESCRIPTOR = "waist"


class CameraView(NamedTuple):
    """Where the replay's camera starts, and what it follows.

    Attributes:
        camera: Camera position in the world [m].
        target: Point looked at (the orbit centre) in the world [m].
        follow_path: Meshcat path of the body followed (e.g.
            ``/drake/illustration/asimo/torso``).
        follow_point: Followed point in that body's frame [m] (the waist).
        follow_start: World position of that point in the framed configuration [m].
    """

    camera: np.ndarray
    target: np.ndarray
    follow_path: str
    follow_point: np.ndarray
    follow_start: np.ndarray


def frame_box(lower: np.ndarray, upper: np.ndarray, forward: np.ndarray, *,
              azimuth_deg: float = 35.0, elevation_deg: float = 15.0,
              vertical_fov_deg: float = MESHCAT_VERTICAL_FOV_DEG, aspect: float = 1.0,
              fill: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and target that frame a box from a three-quarter front view.

    The camera looks at the box centre from ``azimuth_deg`` to the left of ``forward``
    (the way the robot faces) and ``elevation_deg`` above it, as close as possible with
    every corner inside ``fill`` of the half field of view (z is up).

    Args:
        lower, upper: Box corners in the world [m].
        forward: Direction the robot faces (only its horizontal part is used).
        azimuth_deg: Angle from ``forward`` about z, towards the robot's left [deg].
        elevation_deg: Angle above the horizontal [deg].
        vertical_fov_deg: The camera's vertical field of view [deg].
        aspect: Width / height of the picture (1 is conservative for landscape views).
        fill: Largest fraction of the half field of view a corner may use [-].

    Returns:
        ``(camera, target)`` world positions [m].
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))
            and np.all(upper >= lower)):
        raise ConfigError(f"camera framing needs a finite box, got {lower} .. {upper}")
    heading = np.array([forward[0], forward[1], 0.0], float)
    if np.linalg.norm(heading) < 1e-9:
        heading = np.array([1.0, 0.0, 0.0])
    heading /= np.linalg.norm(heading)
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    left = np.array([-heading[1], heading[0], 0.0])
    horizontal = math.cos(a) * heading + math.sin(a) * left
    back = math.cos(e) * horizontal + np.array([0.0, 0.0, math.sin(e)])  # target -> camera
    right = np.cross(np.array([0.0, 0.0, 1.0]), back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    target = 0.5 * (lower + upper)
    corners = np.array([[x, y, z] for x in (lower[0], upper[0]) for y in (lower[1], upper[1])
                        for z in (lower[2], upper[2])]) - target
    tan_v = math.tan(math.radians(vertical_fov_deg) / 2.0) * fill
    tan_h = tan_v * aspect
    # A corner r is inside the view at distance d when |r.up| <= tan_v (d - r.back), and
    # likewise sideways: the smallest d that satisfies every corner.
    along = corners @ back
    distance = np.max(np.maximum(along + np.abs(corners @ up) / tan_v,
                                 along + np.abs(corners @ right) / tan_h))
    distance = max(float(distance), float(np.max(along)) + 0.05)
    return target + distance * back, target


def _body_points(plant, inspector, body) -> np.ndarray:
    """Corners of the oriented boxes of ``body``'s visual geometry, in its frame, (k, 3)."""
    points = []
    for geometry_id in plant.GetVisualGeometriesForBody(body):
        try:
            obb = CalcObb(inspector.GetShape(geometry_id))
        except RuntimeError:  # e.g. a mesh file that cannot be read: its origin only
            obb = None
        X_BG = inspector.GetPoseInFrame(geometry_id)
        if obb is None:
            points.append(X_BG.translation()[None, :])
            continue
        h = obb.half_width()
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        X_BO = X_BG @ obb.pose()
        points.append((X_BO.rotation().matrix() @ (signs * h).T).T + X_BO.translation())
    return np.concatenate(points) if points else np.zeros((0, 3))


def robot_camera_view(q: np.ndarray, *, model_path=None, obstacles: Sequence = (),
                      prefix: str = "illustration", azimuth_deg: float = 35.0,
                      elevation_deg: float = 15.0) -> CameraView:
    """The replay's view of a robot moving through the configurations ``q``.

    The view frames the robot's visual geometry over (up to 60 of) the configurations,
    each shifted so that its waist stands where it does in ``q[0]`` horizontally: the
    box the robot occupies as seen by a camera that follows the waist. The robot faces
    the x axis of its waist frame (ROS REP 103), as in ``q[0]``.

    Args:
        q: Joint positions, (N, nq) or (nq,), in the model's plant order [rad or m].
        model_path: The robot (default the bundled model); obstacles are not framed.
        obstacles: The scenario's obstacles (loaded so that names match; not framed).
        prefix: The Meshcat visualiser's prefix (``illustration`` in this package).
        azimuth_deg, elevation_deg: See :func:`frame_box`.

    Raises:
        ConfigError: ``q`` does not match the model, or is not finite.
    """
    from cclik_drake.model import load_robot_model

    diagram, robot = load_robot_model(model_path=model_path, obstacles=obstacles)
    plant = robot.plant
    q = np.atleast_2d(np.asarray(q, dtype=float))
    nq = plant.num_positions(robot.model_instance)
    if q.ndim != 2 or q.shape[1] != nq or q.shape[0] == 0 or not np.all(np.isfinite(q)):
        raise ConfigError(f"camera framing needs finite joint positions of shape (N, {nq}), "
                          f"got {q.shape}")
    samples = q[np.unique(np.linspace(0, len(q) - 1, min(len(q), _MAX_SAMPLES)).astype(int))]
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    inspector = robot.scene_graph.model_inspector()
    bodies = [plant.get_body(i) for i in plant.GetBodyIndices(robot.model_instance)]
    local = [(body, _body_points(plant, inspector, body)) for body in bodies]
    waist = robot.task_frames[_FOLLOWED_DESCRIPTOR]
    clouds, start, forward = [], None, None
    for row in samples:
        plant.SetPositions(plant_context, robot.model_instance, row)
        X_WF = waist.CalcPoseInWorld(plant_context)
        if start is None:
            start = X_WF.translation().copy()
            forward = X_WF.rotation().matrix()[:, 0]
        shift = np.array([start[0] - X_WF.translation()[0],
                          start[1] - X_WF.translation()[1], 0.0])
        for body, points in local:
            if len(points):
                X_WB = plant.EvalBodyPoseInWorld(plant_context, body)
                clouds.append((X_WB.rotation().matrix() @ points.T).T
                              + X_WB.translation() + shift)
    if not clouds:
        raise ConfigError("the robot has no visual geometry to frame")
    cloud = np.concatenate(clouds)
    camera, target = frame_box(cloud.min(axis=0), cloud.max(axis=0), forward,
                               azimuth_deg=azimuth_deg, elevation_deg=elevation_deg)
    body = waist.body()
    instance = plant.GetModelInstanceName(body.model_instance())
    X_BF = waist.GetFixedPoseInBodyFrame()
    return CameraView(camera=camera, target=target,
                      follow_path=f"/drake/{prefix}/{instance}/{body.name()}",
                      follow_point=X_BF.translation().copy(), follow_start=start)


def set_camera_view(meshcat: Meshcat, view: CameraView) -> None:
    """Point ``meshcat``'s camera as ``view`` says (live viewers and later exports)."""
    meshcat.SetCameraPose(view.camera, view.target)

# Frame rate of a recording when no visualiser sets one [frames/s].
_DEFAULT_FRAMES_PER_SECOND = 30.0


def start_recording(handles: ScenarioDiagram | None, meshcat: Meshcat) -> MeshcatAnimation:
    """Start recording everything published to ``meshcat`` from now on.

    Call it before ``Simulator.Initialize`` (e.g. from ``run_scenario``'s
    ``on_simulator`` callback) so the initial frame is captured too. Any previous
    recording of ``meshcat`` is discarded. With the diagram's illustration visualiser
    the frame rate is ``1 / publish_period``; otherwise 30 frames/s.

    Args:
        handles: The built scenario (its ``meshcat_visualizer`` may be None), or None.
        meshcat: The Meshcat instance the diagram draws in.

    Returns:
        The recording (e.g. to change its loop mode before publishing).
    """
    meshcat.DeleteRecording()
    visualizer = handles.meshcat_visualizer if handles is not None else None
    if visualizer is not None:
        return visualizer.StartRecording(set_transforms_while_recording=True)
    meshcat.StartRecording(frames_per_second=_DEFAULT_FRAMES_PER_SECOND,
                           set_visualizations_while_recording=True)
    return meshcat.get_mutable_recording()


def finish_recording(meshcat: Meshcat) -> None:
    """Stop recording and send the recording to ``meshcat`` as its animation.

    After this the live viewer (and :func:`save_html_replay`) shows the animation with
    play / pause / time controls.
    """
    meshcat.StopRecording()
    meshcat.PublishRecording()


_FOLLOW_TEMPLATE = """
// cclik-drake: keep the camera on the robot while it travels (cclik_drake/replay.py).
(function () {
  const follow = __FOLLOW__;
  const THREE = MeshCat.THREE;
  const note = document.createElement("div");
  note.style.cssText = "position:fixed;left:8px;bottom:8px;z-index:10;font:12px sans-serif;" +
    "color:#333;background:rgba(255,255,255,0.7);padding:2px 6px;border-radius:3px";
  note.textContent = "camera follows the robot: press F to toggle";
  document.body.appendChild(note);
  let on = true;
  document.addEventListener("keydown", (event) => {
    if (event.key !== "f" && event.key !== "F") return;
    on = !on;
    note.textContent = on ? "camera follows the robot: press F to toggle"
                          : "camera fixed: press F to follow the robot";
  });
  // The scene (and the exported camera) arrive as embedded commands, asynchronously:
  // count them, and place the camera only once all are applied.
  let applied = 0, placed = false;
  const handle = viewer.handle_command_bytearray.bind(viewer);
  viewer.handle_command_bytearray = function (bytes) { handle(bytes); applied += 1; };
  function followed() {
    let node = viewer.scene_tree;
    for (const name of follow.path) {
      node = node.children[name];
      if (node === undefined) return null;
    }
    return node.object;
  }
  const update = viewer.animator.update.bind(viewer.animator);
  viewer.animator.update = function () {
    update();
    const body = followed();
    const camera = viewer.camera;
    if (applied < follow.commands || body === null || camera.parent === null) return;
    if (placed && !on) return;
    // three.js works y up; Drake's world (z up) is the frame of the scene tree's root.
    const world = viewer.scene_tree.object;
    world.updateWorldMatrix(true, false);
    body.updateWorldMatrix(true, false);
    const p = world.worldToLocal(body.localToWorld(new THREE.Vector3(...follow.point)));
    const want = new THREE.Vector3(p.x + follow.offset[0], p.y + follow.offset[1],
                                   follow.target[2]);
    // The orbit target and the camera position live in the camera parent's frame.
    const parent = camera.parent;
    parent.updateWorldMatrix(true, false);
    const target = parent.worldToLocal(world.localToWorld(want.clone()));
    if (!placed) {  // the framed view, moved with the robot if it is elsewhere now
      placed = true;
      const eye = want.clone().add(new THREE.Vector3(...follow.camera))
                      .sub(new THREE.Vector3(...follow.target));
      camera.position.copy(parent.worldToLocal(world.localToWorld(eye)));
      viewer.controls.target.copy(target);
    } else {  // move the target and the camera alike: the user's orbit and zoom stay
      const delta = target.sub(viewer.controls.target);
      if (delta.lengthSq() < 1e-12) return;
      viewer.controls.target.add(delta);
      camera.position.add(delta);
    }
    viewer.controls.update();
    viewer.set_dirty();
  };
})();
"""


def _follow_script(view: CameraView, commands: int) -> str:
    """The page script that keeps the camera on the followed point (Meshcat's viewer).

    Once the page's ``commands`` embedded scene commands are applied, the camera is put
    at ``view`` (shifted horizontally with the followed point); then, every animation
    frame, the orbit target is put at the followed point's horizontal position plus its
    offset in the framed configuration (height unchanged), and the camera is moved by
    the same amount: the user's orbit and zoom are kept.
    """
    settings = json.dumps({
        "path": [p for p in view.follow_path.split("/") if p],
        "point": view.follow_point.tolist(),
        "offset": (view.target - view.follow_start).tolist(),
        "camera": view.camera.tolist(),
        "target": view.target.tolist(),
        "commands": commands,
    })
    return _FOLLOW_TEMPLATE.replace("__FOLLOW__", settings)


_EMBEDDED_COMMAND = 'fetch("data:application/octet-binary;base64,'
_APPLY_COMMAND = "viewer.handle_command_bytearray("


def _add_follow_script(html: str, view: CameraView) -> str:
    """``html`` with the follow script run before its first embedded scene command."""
    first = html.find("\n" + _EMBEDDED_COMMAND)
    if first < 0 or "var viewer = new MeshCat.Viewer(" not in html[:first]:
        raise ConfigError("unexpected Meshcat HTML export (no embedded scene commands "
                          "after the viewer): cannot add the camera-follow script")
    commands = html.count(_APPLY_COMMAND, first)
    return html[:first] + _follow_script(view, commands) + html[first:]


def save_html_replay(meshcat: Meshcat, path: str | os.PathLike[str], *,
                     publish_recording: bool = True, view: CameraView | None = None) -> Path:
    """Write the current Meshcat scene, with its recording, as one self-contained file.

    The file is ``meshcat.StaticHtml()``: the viewer code, every object and the
    animation embedded, so it opens in a browser with no server and no network. The
    write is atomic (a reader never sees a partial file).

    Args:
        meshcat: The Meshcat instance holding the scene.
        path: Output ``.html`` file; parent folders are created.
        publish_recording: Publish the recording first (harmless if already published;
            pass False to snapshot the scene without the animation).
        view: Open on this camera view (:func:`robot_camera_view`) and follow the robot;
            None keeps Meshcat's camera as it is.

    Returns:
        The written path.
    """
    if publish_recording:
        meshcat.PublishRecording()
    if view is not None:
        set_camera_view(meshcat, view)
    html = meshcat.StaticHtml()
    if view is not None:
        html = _add_follow_script(html, view)
    target = Path(path)
    atomic_write_text(target, html)
    _log.info("wrote HTML replay %s (%.1f MB)", target, len(html) / 1e6)
    return target
