"""Tests of the Meshcat overlay (cclik_drake/systems/meshcat_overlay.py)."""

from __future__ import annotations

import base64
import re
import struct

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.systems.framework import DiagramBuilder

from cclik_drake.exceptions import ConfigError
from cclik_drake.systems.meshcat_overlay import (
    MeshcatOverlay,
    distance_color,
    distance_level,
)

TASKS = ("left_wrist", "right_wrist")


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


def _unpack_value(packed: bytes):
    """Decode the ``value`` of a packed msgpack ``set_property`` message.

    Only what the overlay sends: booleans and arrays of float64.
    """
    start = packed.index(b"\xa5value") + len(b"\xa5value")
    head = packed[start]
    if head in (0xC2, 0xC3):
        return head == 0xC3
    assert 0x90 <= head <= 0x9F, f"unexpected msgpack type 0x{head:02x}"
    count = head - 0x90
    values, offset = [], start + 1
    for _ in range(count):
        assert packed[offset] == 0xCB
        values.append(struct.unpack(">d", packed[offset + 1:offset + 9])[0])
        offset += 9
    return values


def _translation(packed: bytes) -> np.ndarray:
    """Translation of a packed ``set_transform`` message (column-major 4x4 matrix)."""
    start = packed.index(b"\xa6matrix\xdc\x00\x10") + len(b"\xa6matrix\xdc\x00\x10")
    matrix = [struct.unpack(">d", packed[start + 9 * k + 1:start + 9 * k + 9])[0]
              for k in range(16)]
    return np.array(matrix[12:15])


def _make(meshcat, prefix, **kwargs):
    builder = DiagramBuilder()
    overlay = builder.AddSystem(MeshcatOverlay(meshcat=meshcat, task_names=TASKS,
                                               publish_period=0.1, prefix=prefix, **kwargs))
    diagram = builder.Build()
    return diagram, overlay


def _publish(diagram, overlay, *, distance, time=0.0, reference=None, achieved=None,
             context=None):
    context = context or diagram.CreateDefaultContext()
    context.SetTime(time)
    sub = overlay.GetMyMutableContextFromRoot(context)
    reference = np.arange(6.0) * 0.1 if reference is None else reference
    achieved = reference + 0.01 if achieved is None else achieved
    overlay.get_reference_position_input_port().FixValue(sub, reference)
    overlay.get_achieved_position_input_port().FixValue(sub, achieved)
    overlay.get_closest_pair_input_port().FixValue(
        sub, np.array([distance, 0.0, 0.0, 1.0, 0.2, 0.0, 1.0]))
    diagram.ForcedPublish(context)
    return context


def _visible_levels(meshcat, overlay) -> list[int]:
    return [k for k, path in enumerate(overlay.level_paths)
            if _unpack_value(meshcat._GetPackedProperty(path, "visible"))]


def test_ports_and_objects(meshcat):
    _, overlay = _make(meshcat, "t_objects")
    assert overlay.num_input_ports() == 3
    assert overlay.GetInputPort("reference_position").size() == 6
    assert overlay.GetInputPort("achieved_position").size() == 6
    assert overlay.GetInputPort("closest_pair").size() == 7
    assert overlay.prefix == "/t_objects"
    for path in overlay.reference_paths + overlay.achieved_paths + overlay.level_paths:
        assert meshcat.HasPath(path), path
    assert overlay.reference_paths[0] == "/t_objects/reference/left_wrist"
    assert overlay.achieved_paths[1] == "/t_objects/achieved/right_wrist"
    assert meshcat.HasPath(overlay.closest_pair_path)


def test_forced_publish_places_spheres(meshcat):
    diagram, overlay = _make(meshcat, "t_place")
    reference = np.array([0.1, 0.2, 0.3, -0.4, 0.5, 0.6])
    achieved = np.array([0.0, 0.1, 1.0, 0.4, -0.5, 0.7])
    _publish(diagram, overlay, distance=0.1, reference=reference, achieved=achieved)
    for k, path in enumerate(overlay.reference_paths):
        got = _translation(meshcat._GetPackedTransform(path))
        np.testing.assert_allclose(got, reference[3 * k:3 * k + 3])
    for k, path in enumerate(overlay.achieved_paths):
        got = _translation(meshcat._GetPackedTransform(path))
        np.testing.assert_allclose(got, achieved[3 * k:3 * k + 3])


def test_segment_spans_the_witness_points(meshcat):
    diagram, overlay = _make(meshcat, "t_segment")
    _publish(diagram, overlay, distance=0.1)  # Ca = (0, 0, 1), Cb = (0.2, 0, 1)
    np.testing.assert_allclose(
        _translation(meshcat._GetPackedTransform(overlay.closest_pair_path)),
        [0.1, 0.0, 1.0])
    scale = _unpack_value(meshcat._GetPackedProperty(
        f"{overlay.closest_pair_path}/scaled", "scale"))
    np.testing.assert_allclose(scale, [1.0, 1.0, 0.2])
    assert _unpack_value(meshcat._GetPackedProperty(overlay.closest_pair_path, "visible"))


@pytest.mark.parametrize(("distance", "level"), [
    (0.2, 10), (0.05, 10), (0.025, 5), (0.0, 0), (-0.03, 0), (0.01, 2)])
def test_colour_follows_distance(meshcat, distance, level):
    diagram, overlay = _make(meshcat, "t_colour")
    _publish(diagram, overlay, distance=distance)
    assert _visible_levels(meshcat, overlay) == [level]
    rgba = overlay.level_rgba(level)
    np.testing.assert_allclose((rgba.r(), rgba.g(), rgba.b()), distance_color(level * 0.005))


def test_colour_changes_between_publishes(meshcat):
    diagram, overlay = _make(meshcat, "t_change")
    context = _publish(diagram, overlay, distance=0.08)
    assert _visible_levels(meshcat, overlay) == [10]
    _publish(diagram, overlay, distance=-0.01, context=context, time=0.1)
    assert _visible_levels(meshcat, overlay) == [0]


def test_no_pair_hides_segment(meshcat):
    diagram, overlay = _make(meshcat, "t_hidden")
    _publish(diagram, overlay, distance=0.01)
    _publish(diagram, overlay, distance=np.inf)
    assert not _unpack_value(meshcat._GetPackedProperty(overlay.closest_pair_path,
                                                        "visible"))


def test_two_contexts_are_independent(meshcat):
    diagram, overlay = _make(meshcat, "t_contexts")
    first = _publish(diagram, overlay, distance=0.1)
    _publish(diagram, overlay, distance=-0.1)
    assert _visible_levels(meshcat, overlay) == [0]
    diagram.ForcedPublish(first)
    assert _visible_levels(meshcat, overlay) == [10]


def test_periodic_publish_in_simulation(meshcat):
    from pydrake.systems.analysis import Simulator

    diagram, overlay = _make(meshcat, "t_sim")
    context = diagram.CreateDefaultContext()
    sub = overlay.GetMyMutableContextFromRoot(context)
    overlay.get_reference_position_input_port().FixValue(sub, np.full(6, 0.3))
    overlay.get_achieved_position_input_port().FixValue(sub, np.full(6, 0.3))
    overlay.get_closest_pair_input_port().FixValue(sub, np.r_[0.03, np.zeros(3), np.ones(3)])
    meshcat.Delete("/t_sim")
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(0.25)  # the initialization event re-creates the deleted objects
    assert meshcat.HasPath(overlay.level_paths[0])
    assert _visible_levels(meshcat, overlay) == [6]


def test_recording_captures_overlay(meshcat):
    """With a recording on, the overlay's transforms and properties are keyframed."""
    diagram, overlay = _make(meshcat, "t_record")
    meshcat.DeleteRecording()
    meshcat.StartRecording(frames_per_second=10.0)
    context = _publish(diagram, overlay, distance=0.1, time=0.0)
    _publish(diagram, overlay, distance=-0.1, time=0.5, context=context)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    html = meshcat.StaticHtml()
    meshcat.DeleteRecording()
    payloads = [base64.b64decode(chunk) for chunk in
                re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)]
    animation = next(p for p in payloads if b"set_animation" in p)
    assert b"/t_record/reference/left_wrist" in animation
    assert b"/t_record/closest_pair/scaled/level_00" in animation
    assert b"/t_record/closest_pair/scaled/level_10" in animation
    for track in (b".position", b".visible", b".scale"):
        assert track in animation


def test_distance_color_mapping():
    assert distance_color(0.05) == (0.0, 1.0, 0.0)
    assert distance_color(1.0) == (0.0, 1.0, 0.0)
    assert distance_color(np.inf) == (0.0, 1.0, 0.0)
    assert distance_color(0.025) == (1.0, 1.0, 0.0)
    assert distance_color(0.0) == (1.0, 0.0, 0.0)
    assert distance_color(-0.2) == (1.0, 0.0, 0.0)
    greens = [distance_color(d)[1] for d in np.linspace(0.0, 0.025, 6)]
    reds = [distance_color(d)[0] for d in np.linspace(0.025, 0.05, 6)]
    assert np.all(np.diff(greens) > 0) and np.all(np.diff(reds) < 0)
    assert distance_color(0.1, safe_distance=0.2) == (1.0, 1.0, 0.0)
    assert distance_level(0.05, 11) == 10 and distance_level(-1.0, 11) == 0
    assert distance_level(np.nan, 5) == 4


@pytest.mark.parametrize("kwargs", [
    {"publish_period": 0.0}, {"task_names": ()}, {"reference_radius": -1.0},
    {"prefix": "/"}, {"num_color_levels": 1}, {"safe_distance": 0.0}])
def test_bad_parameters_raise(meshcat, kwargs):
    params = {"meshcat": meshcat, "task_names": TASKS, "publish_period": 0.1,
              "prefix": "t_bad"} | kwargs
    with pytest.raises(ConfigError):
        MeshcatOverlay(**params)
