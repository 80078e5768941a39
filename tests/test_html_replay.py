"""Tests of the HTML replay (cclik_drake/replay.py), rendered in a real headless Chromium.

The replay is a short run of the default scenario recorded with
:func:`~cclik_drake.replay.start_recording` and saved by
:func:`~cclik_drake.replay.save_html_replay`. Chromium (Debian's ``chromium``, which
``.ci/run`` installs) opens it from ``file://`` with every network feature off; WebGL
runs on SwiftShader, so no GPU or display is needed. The scene counts as loaded when

* the dumped DOM holds the three.js canvas that Meshcat creates in ``#meshcat-pane``,
* the page logged no uncaught error and no ``THREE.PropertyBinding`` warning (which
  three.js prints when an animation track names a property that does not exist, i.e.
  when part of the recording would silently not play), and
* a screenshot differs from a screenshot of an *empty* Meshcat scene (same viewer,
  same camera) in a robot-sized region, and shows the robot's white body.

The view: the robot, framed from a three-quarter front view, fills most of
the picture's height around its middle, and still does after it has travelled 1.5 m
(the camera follows it; without the follow script the same page loses it).
"""

from __future__ import annotations

import base64
import math
import os
import re
import shutil
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Meshcat

from cclik_drake.exceptions import ConfigError
from cclik_drake.replay import (
    CameraView,
    finish_recording,
    frame_box,
    robot_camera_view,
    save_html_replay,
    start_recording,
)
from cclik_drake.runner import run_scenario
from cclik_drake.scenario import Scenario

_CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
_WINDOW = (800, 600)
# A render takes 2-21 s here, even with three renders in parallel on 2 cores. Headless
# Chromium sometimes never ends a virtual-time budget (2 of 36 renders with three in
# parallel; both attempts of one render in a CI run): the render hangs before the
# screenshot. Each attempt is bounded well above a slow render, and a hung attempt is
# retried with a fresh profile, so a browser hang is not reported as a replay bug.
_TIMEOUT_S = 45
_ATTEMPTS = 4


def _chromium() -> str | None:
    return next((path for name in _CHROMIUM_NAMES if (path := shutil.which(name))), None)


def _run_chromium(binary: str, page: Path, profile: Path, *action: str) -> tuple[str, str]:
    """Run headless Chromium on ``page`` with ``action`` flags; returns (stdout, stderr)."""
    flags = [
        binary, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--disable-default-apps", "--disable-extensions", "--no-first-run",
        "--no-default-browser-check", "--host-resolver-rules=MAP * ~NOTFOUND",
        f"--window-size={_WINDOW[0]},{_WINDOW[1]}",
        "--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000",
        *action,
    ]
    for attempt in range(_ATTEMPTS):
        suffix = f"-retry{attempt}" if attempt else ""
        # Its own process group, so that a hung browser's renderer and GPU processes are
        # killed with it rather than left loading the machine.
        process = subprocess.Popen([*flags, f"--user-data-dir={profile}{suffix}",
                                    page.resolve().as_uri()],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                   start_new_session=True)
        try:
            stdout, stderr = process.communicate(timeout=_TIMEOUT_S)
            break
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.communicate()
    else:
        pytest.fail(f"chromium hung {_ATTEMPTS} times in a row ({_TIMEOUT_S} s each) on {page}")
    assert process.returncode == 0, f"chromium failed ({process.returncode}): {stderr[-2000:]}"
    return stdout, stderr


def _console_errors(stderr: str) -> list[str]:
    lines = [line for line in stderr.splitlines() if "CONSOLE" in line]
    return [line for line in lines if "Uncaught" in line or "PropertyBinding" in line]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, CameraView]:
    """A recorded 0.6 s run of the default scenario, saved as an HTML replay."""
    meshcat = Meshcat()
    scenario = Scenario(duration=0.6)
    scenario.visualization.meshcat = True
    scenario.reference.settle_time = 0.2
    result = run_scenario(scenario, meshcat=meshcat, on_simulator=lambda simulator,
                          handles: start_recording(handles, meshcat))
    finish_recording(meshcat)
    view = robot_camera_view(result.record.q)
    path = save_html_replay(meshcat, tmp_path_factory.mktemp("replay") / "replay.html",
                            view=view)
    return path, view


@pytest.fixture(scope="module")
def replay(recorded) -> Path:
    return recorded[0]


@pytest.fixture(scope="module")
def empty_scene(recorded, tmp_path_factory) -> Path:
    """The same viewer and camera with nothing added: the background of the robot."""
    return save_html_replay(Meshcat(), tmp_path_factory.mktemp("empty") / "empty.html",
                            publish_recording=False, view=recorded[1])


@pytest.fixture(scope="module")
def travelling(tmp_path_factory) -> tuple[Path, Path, Path]:
    """The robot walking 1.5 m forward in 1 s, played once: (replay, same page without
    the follow script, empty scene with the same camera)."""
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role
    from pydrake.systems.framework import DiagramBuilder

    from cclik_drake.model import add_robot_model

    meshcat = Meshcat()
    builder = DiagramBuilder()
    robot = add_robot_model(builder)
    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, robot.scene_graph, meshcat,
        MeshcatVisualizerParams(role=Role.kIllustration, prefix="illustration"))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = robot.plant.GetMyMutableContextFromRoot(context)
    x = robot.position_index("torso_x")
    recording = visualizer.StartRecording()
    recording.set_loop_mode(recording.LoopMode.kLoopOnce)
    recording.set_clamp_when_finished(True)
    trajectory = []
    for k, forward in enumerate(np.linspace(0.0, 1.5, 31)):
        q = np.array(robot.q_neutral)
        q[x] = forward
        trajectory.append(q)
        context.SetTime(k / 30)
        robot.plant.SetPositions(plant_context, robot.model_instance, q)
        visualizer.ForcedPublish(visualizer.GetMyContextFromRoot(context))
    visualizer.StopRecording()
    visualizer.PublishRecording()
    view = robot_camera_view(np.array(trajectory))
    folder = tmp_path_factory.mktemp("travelling")
    page = save_html_replay(meshcat, folder / "walk.html", publish_recording=False,
                            view=view)
    html = page.read_text()
    start = html.index("// cclik-drake: keep the camera on the robot")
    end = html.index("})();", start) + len("})();")
    fixed = folder / "walk_fixed_camera.html"
    fixed.write_text(html[:start] + html[end:])
    empty = save_html_replay(Meshcat(), folder / "empty.html", publish_recording=False,
                             view=view)
    return page, fixed, empty


def _payloads(html: str) -> list[bytes]:
    return [base64.b64decode(chunk) for chunk in
            re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)]


def test_frame_box_fits_every_corner_tightly():
    lower, upper = np.array([-0.2, -0.3, 0.0]), np.array([0.3, 0.3, 1.6])
    forward = np.array([np.cos(0.7), np.sin(0.7), 0.0])
    camera, target = frame_box(lower, upper, forward, azimuth_deg=35, elevation_deg=15,
                               fill=0.8)
    np.testing.assert_allclose(target, 0.5 * (lower + upper))
    # An independent pinhole projection: camera looking at the target, z up.
    look = (target - camera) / np.linalg.norm(target - camera)
    side = np.cross(look, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    up = np.cross(side, look)
    corners = np.array([[a, b, c] for a in (lower[0], upper[0]) for b in (lower[1], upper[1])
                        for c in (lower[2], upper[2])]) - camera
    depth = corners @ look
    tan_half = np.tan(np.radians(75.0) / 2)
    usage = np.maximum(np.abs(corners @ up), np.abs(corners @ side)) / (depth * tan_half)
    assert np.all(depth > 0) and usage.max() == pytest.approx(0.8, abs=1e-9)
    # Three-quarter front: in front of the robot, 35 degrees to its left, 15 above.
    horizontal = (camera - target)[:2] / np.linalg.norm((camera - target)[:2])
    cross = forward[0] * horizontal[1] - forward[1] * horizontal[0]
    assert np.degrees(np.arctan2(cross, forward[:2] @ horizontal)) == pytest.approx(35.0)
    back = (camera - target) / np.linalg.norm(camera - target)
    assert np.degrees(np.arcsin(back[2])) == pytest.approx(15.0)


def test_robot_camera_view_follows_the_waist_whatever_the_travel():
    from cclik_drake.model import load_robot_model

    _, robot = load_robot_model()
    q = np.tile(robot.q_neutral, (20, 1))
    still = robot_camera_view(q)
    q[:, robot.position_index("torso_x")] = np.linspace(0.0, 8.0, 20)  # far beyond a room
    q[:, robot.position_index("torso_y")] = 1.0
    walking = robot_camera_view(q)
    offset = np.array([0.0, 1.0, 0.0])  # where q[0] stands
    np.testing.assert_allclose(walking.camera, still.camera + offset, atol=1e-9)
    np.testing.assert_allclose(walking.target, still.target + offset, atol=1e-9)
    np.testing.assert_allclose(walking.follow_start, still.follow_start + offset, atol=1e-9)
    assert walking.follow_path == "/drake/illustration/asimo/torso"
    # In front of the robot (it faces +x), looking at about waist height, ~1-3 m away.
    assert still.camera[0] - still.target[0] > 0.5
    assert 0.4 < still.target[2] < 1.0
    assert 1.0 < np.linalg.norm(still.camera - still.target) < 3.0
    with pytest.raises(ConfigError, match="shape"):
        robot_camera_view(np.zeros((3, 5)))


def test_replay_is_self_contained_with_animation(recorded):
    replay, view = recorded
    html = replay.read_text()
    assert html.lstrip().lower().startswith("<!doctype html>")
    assert not re.search(r"<script[^>]+src=[\"']?https?:", html), "loads a remote script"
    assert not re.search(r"<link[^>]+href=[\"']?https?:", html), "loads a remote stylesheet"
    payloads = _payloads(html)
    objects = b"".join(p for p in payloads if b"set_object" in p)
    assert b"/illustration/" in objects and b"/overlay/reference/" in objects
    animation = next(p for p in payloads if b"set_animation" in p)
    assert b"/illustration/" in animation and b"/overlay/achieved/" in animation
    assert b"/overlay/closest_pair/scaled/level_" in animation
    assert view.follow_path.encode() in animation  # the body the camera follows
    assert "camera follows the robot" in html


def test_save_html_replay_is_atomic(tmp_path):
    target = tmp_path / "sub" / "scene.html"
    assert save_html_replay(Meshcat(), target) == target and target.is_file()
    before = target.read_text()
    with pytest.raises(RuntimeError, match="export failed"):
        save_html_replay(_Broken(), target)
    assert target.read_text() == before
    assert sorted(p.name for p in target.parent.iterdir()) == ["scene.html"]


class _Broken:
    """A Meshcat stand-in whose HTML export fails."""

    def PublishRecording(self):
        pass

    def StaticHtml(self):
        raise RuntimeError("export failed")


@pytest.fixture(scope="module")
def chromium() -> str:
    binary = _chromium()
    if binary is None:
        pytest.skip("no Chromium binary on PATH (tried "
                    f"{', '.join(_CHROMIUM_NAMES)}); .ci/run installs Debian's chromium")
    return binary


def test_replay_dom_has_meshcat_canvas(chromium, replay, tmp_path):
    dom, stderr = _run_chromium(chromium, replay, tmp_path / "profile", "--dump-dom")
    assert 'id="meshcat-pane"' in dom
    assert re.search(r'<canvas[^>]*data-engine="three\.js', dom), "no three.js canvas"
    assert _console_errors(stderr) == []


def _screenshots(chromium, pages: dict[str, Path], tmp_path) -> dict[str, np.ndarray]:
    from matplotlib.image import imread

    shots = {}
    for name, page in pages.items():
        png = tmp_path / f"{name}.png"
        _, stderr = _run_chromium(chromium, page, tmp_path / f"profile_{name}",
                                  f"--screenshot={png}")
        assert png.is_file(), f"no screenshot: {stderr[-2000:]}"
        assert _console_errors(stderr) == []
        # Drop the alpha channel, the "Open Controls" bar at the top and the follow note
        # at the bottom.
        shots[name] = imread(png)[30:-30, :, :3]
    return shots


def _robot_box(shot: np.ndarray, empty: np.ndarray) -> tuple[float, float, float]:
    """(fraction of pixels, height fraction, centre column fraction) of what differs
    from the empty scene."""
    changed = np.abs(shot - empty).sum(axis=-1) > 0.15
    if not changed.any():
        return 0.0, 0.0, math.nan
    rows, cols = np.nonzero(changed)
    height, width = changed.shape
    return (float(changed.mean()), (rows.max() - rows.min()) / height,
            0.5 * (cols.min() + cols.max()) / width)


def test_replay_screenshot_shows_robot(chromium, replay, empty_scene, tmp_path):
    shots = _screenshots(chromium, {"replay": replay, "empty": empty_scene}, tmp_path)
    replay_px, empty_px = shots["replay"], shots["empty"]
    assert replay_px.shape == empty_px.shape
    assert replay_px.std() > 0.01, "blank screenshot: the WebGL scene did not render"
    changed = np.abs(replay_px - empty_px).sum(axis=-1) > 0.15
    assert changed.mean() > 0.002, f"only {changed.mean():.4%} of pixels differ from empty"
    rows, cols = np.nonzero(changed)
    height, width = changed.shape
    # A standing robot: taller than wide, around the middle of the view.
    assert rows.max() - rows.min() > 0.15 * height
    assert abs(0.5 * (cols.min() + cols.max()) - 0.5 * width) < 0.25 * width
    # Framed: it fills most of the height and a fair part of the picture.
    fraction, tall, centre = _robot_box(replay_px, empty_px)
    assert tall > 0.5, f"the robot spans only {tall:.0%} of the picture height"
    assert abs(centre - 0.5) < 0.15 and fraction > 0.05
    white = replay_px.min(axis=-1) > 0.9  # the body's diffuse colour is 0.95 grey
    background_white = empty_px.min(axis=-1) > 0.9
    assert white.sum() - background_white.sum() > 100, "the white body is not visible"


def test_replay_camera_follows_a_travelling_robot(chromium, travelling, tmp_path):
    page, fixed, empty = travelling
    shots = _screenshots(chromium, {"walk": page, "fixed": fixed, "empty": empty}, tmp_path)
    # The one-second walk is over (played once, clamped): the robot stands 1.5 m ahead.
    fraction, tall, centre = _robot_box(shots["walk"], shots["empty"])
    assert tall > 0.5 and abs(centre - 0.5) < 0.15 and fraction > 0.05, \
        (fraction, tall, centre)
    # Control: with the camera left where it started, the robot is no longer framed.
    fraction, tall, centre = _robot_box(shots["fixed"], shots["empty"])
    assert not (tall > 0.5 and abs(centre - 0.5) < 0.15 and tall < 0.95), \
        (fraction, tall, centre)
