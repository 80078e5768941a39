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
"""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Meshcat

from cclik_drake.replay import finish_recording, save_html_replay, start_recording
from cclik_drake.runner import run_scenario
from cclik_drake.scenario import Scenario

_CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
_WINDOW = (800, 600)
_TIMEOUT_S = 90
_ATTEMPTS = 2


def _chromium() -> str | None:
    return next((path for name in _CHROMIUM_NAMES if (path := shutil.which(name))), None)


def _run_chromium(binary: str, page: Path, profile: Path, *action: str) -> tuple[str, str]:
    """Run headless Chromium on ``page`` with ``action`` flags; returns (stdout, stderr)."""
    command = [
        binary, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--disable-default-apps", "--disable-extensions", "--no-first-run",
        "--no-default-browser-check", "--host-resolver-rules=MAP * ~NOTFOUND",
        f"--user-data-dir={profile}", f"--window-size={_WINDOW[0]},{_WINDOW[1]}",
        "--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000",
        *action, page.resolve().as_uri(),
    ]
    # Headless Chromium occasionally hangs with a virtual-time budget (seen once in ~20
    # runs on a loaded 2-core machine, while the same page renders in seconds): one retry
    # with a fresh profile, so a hang of the browser is not reported as a replay bug.
    for attempt in range(_ATTEMPTS):
        try:
            result = subprocess.run(command, capture_output=True, text=True,
                                    timeout=_TIMEOUT_S, check=False)
            break
        except subprocess.TimeoutExpired:
            if attempt == _ATTEMPTS - 1:
                raise
            command[command.index(f"--user-data-dir={profile}")] = \
                f"--user-data-dir={profile}-retry{attempt + 1}"
    assert result.returncode == 0, f"chromium failed ({result.returncode}): {result.stderr[-2000:]}"
    return result.stdout, result.stderr


def _console_errors(stderr: str) -> list[str]:
    lines = [line for line in stderr.splitlines() if "CONSOLE" in line]
    return [line for line in lines if "Uncaught" in line or "PropertyBinding" in line]


@pytest.fixture(scope="module")
def replay(tmp_path_factory) -> Path:
    """A recorded 0.6 s run of the default scenario, saved as an HTML replay."""
    meshcat = Meshcat()
    scenario = Scenario(duration=0.6)
    scenario.visualization.meshcat = True
    scenario.reference.settle_time = 0.2
    run_scenario(scenario, meshcat=meshcat,
                 on_simulator=lambda simulator, handles: start_recording(handles, meshcat))
    finish_recording(meshcat)
    return save_html_replay(meshcat, tmp_path_factory.mktemp("replay") / "replay.html")


@pytest.fixture(scope="module")
def empty_scene(tmp_path_factory) -> Path:
    """The same viewer with nothing added: the background the robot is compared with."""
    return save_html_replay(Meshcat(), tmp_path_factory.mktemp("empty") / "empty.html",
                            publish_recording=False)


def _payloads(html: str) -> list[bytes]:
    return [base64.b64decode(chunk) for chunk in
            re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)]


def test_replay_is_self_contained_with_animation(replay):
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


def test_replay_screenshot_shows_robot(chromium, replay, empty_scene, tmp_path):
    from matplotlib.image import imread

    shots = {}
    for name, page in (("replay", replay), ("empty", empty_scene)):
        png = tmp_path / f"{name}.png"
        _, stderr = _run_chromium(chromium, page, tmp_path / f"profile_{name}",
                                  f"--screenshot={png}")
        assert png.is_file(), f"no screenshot: {stderr[-2000:]}"
        assert _console_errors(stderr) == []
        # Drop the alpha channel and the "Open Controls" bar at the top.
        shots[name] = imread(png)[30:, :, :3]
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
    white = replay_px.min(axis=-1) > 0.9  # the body's diffuse colour is 0.95 grey
    background_white = empty_px.min(axis=-1) > 0.9
    assert white.sum() - background_white.sum() > 100, "the white body is not visible"
