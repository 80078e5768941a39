"""Record a run in Meshcat and save it as a self-contained HTML replay."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from pydrake.geometry import Meshcat, MeshcatAnimation

from cclik_drake.atomic_io import atomic_write_text
from cclik_drake.diagram_builder import ScenarioDiagram

__all__ = ["finish_recording", "save_html_replay", "start_recording"]

_log = logging.getLogger(__name__)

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


def save_html_replay(meshcat: Meshcat, path: str | os.PathLike[str], *,
                     publish_recording: bool = True) -> Path:
    """Write the current Meshcat scene, with its recording, as one self-contained file.

    The file is ``meshcat.StaticHtml()``: the viewer code, every object and the
    animation embedded, so it opens in a browser with no server and no network. The
    write is atomic (a reader never sees a partial file).

    Args:
        meshcat: The Meshcat instance holding the scene.
        path: Output ``.html`` file; parent folders are created.
        publish_recording: Publish the recording first (harmless if already published;
            pass False to snapshot the scene without the animation).

    Returns:
        The written path.
    """
    if publish_recording:
        meshcat.PublishRecording()
    html = meshcat.StaticHtml()
    target = Path(path)
    atomic_write_text(target, html)
    _log.info("wrote HTML replay %s (%.1f MB)", target, len(html) / 1e6)
    return target
