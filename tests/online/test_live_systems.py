"""LiveReferenceSource and CommandSender in Drake diagrams, fed in memory."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator

from cclik_drake.exceptions import ConfigError
from cclik_drake.online.command_sender import CommandSender, CommandSenderConfig
from cclik_drake.online.live_reference_source import LiveReferenceSource
from cclik_drake.online.online_reference import OnlineReference, stats_dict
from cclik_drake.online.protocol import encode_pose, parse_command
from cclik_drake.online.streaming import StreamConfig, build_streaming_diagram, stream
from cclik_drake.online.transport import InMemoryPoseSource, InMemorySink, ReceivedDatagram
from tests.online.helpers import clip_frame

PERIOD = 0.005


def _source(robot_dims, queue, task_names=("waist", "neck", "left_wrist", "right_wrist")):
    reference = OnlineReference(robot_dims, task_names=task_names)
    return LiveReferenceSource(reference=reference, queue=queue, period=PERIOD,
                               offset=PERIOD - 0.001)


def test_source_outputs_equal_the_pipeline_on_the_same_datagrams(robot_dims, default_clip):
    queue = InMemoryPoseSource()
    source = _source(robot_dims, queue)
    simulator = Simulator(source)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    reference = source.reference
    state = reference.initial_state()
    for k in range(40):  # updates at 0.004 + k * PERIOD
        update_time = 0.004 + k * PERIOD
        pushed = []
        if k % 3 == 0:
            frame = clip_frame(default_clip, 60 + k)
            queue.push(frame, arrival_time=float(k))
            pushed.append(ReceivedDatagram(encode_pose(frame), float(k)))
        simulator.AdvanceTo(update_time + 1e-4)
        state = reference.update(state, pushed, update_time)
        position, velocity = reference.task_output(state)
        np.testing.assert_array_equal(
            source.get_reference_position_output_port().Eval(context), position)
        np.testing.assert_array_equal(
            source.get_reference_velocity_output_port().Eval(context), velocity)
    stats = stats_dict(source.get_stats_output_port().Eval(context))
    assert stats["accepted"] == 14 and stats["seq"] == 60 + 39 and stats["arrival_time"] == 39


def test_source_is_deterministic_given_the_queue_contents(robot_dims, default_clip):
    outputs = []
    for _ in range(2):
        queue = InMemoryPoseSource()
        source = _source(robot_dims, queue)
        simulator = Simulator(source)
        simulator.Initialize()
        for k in range(30):
            queue.push(clip_frame(default_clip, 100 + 2 * k), arrival_time=0.0)
            simulator.AdvanceTo((k + 1) * PERIOD)
        outputs.append(source.get_reference_position_output_port().Eval(
            simulator.get_context()).copy())
    np.testing.assert_array_equal(outputs[0], outputs[1])


def test_invalid_source_and_sender_parameters(robot_dims):
    reference = OnlineReference(robot_dims)
    with pytest.raises(ConfigError):
        LiveReferenceSource(reference=reference, queue=InMemoryPoseSource(), period=0.0)
    for bad in (CommandSenderConfig(publish_lag=0.005), CommandSenderConfig(names_every=0)):
        with pytest.raises(ConfigError):
            CommandSender(joint_names=["a"], num_pairs=1, period=0.005, sink=None, config=bad)


def _build(queue, sink, **changes):
    config = StreamConfig(realtime_rate=0.0)
    config.scenario.servo.enabled = changes.pop("servo", False)
    for key, value in changes.items():
        setattr(config.reference, key, value)
    return build_streaming_diagram(config=config, queue=queue, sink=sink)


def test_a_frame_is_reflected_in_the_command_of_the_next_controller_step(default_clip):
    """Drained 1 ms before the controller step, used by it, sent 1 ms after it."""
    queue, sink = InMemoryPoseSource(), InMemorySink()
    handles = _build(queue, sink)
    simulator = Simulator(handles.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.0101)  # commands at 0.001 and 0.006 (waiting)
    frame = clip_frame(default_clip, 0, seq=0, t=42.0)
    queue.push(frame)  # drained at 0.014, used by the step at 0.015, sent at 0.016
    simulator.AdvanceTo(0.0265)  # after the send at 0.026, before the step at 0.030
    messages = [parse_command(payload) for _, payload in sink.datagrams]
    assert [m.seq for m in messages] == list(range(6))
    assert [m.t_frame for m in messages] == [None] * 3 + [42.0] * 3
    assert [round(m.t, 6) for m in messages] == [0.001, 0.006, 0.011, 0.016, 0.021, 0.026]
    assert messages[0].joint_names == handles.clik_robot.joint_names
    assert all(m.joint_names is None for m in messages[1:])
    assert messages[0].mode == "waiting" and messages[3].mode == "resuming"
    assert all(m.min_distance is not None and m.min_distance > 0 for m in messages[1:])
    # q and qdot are the controller's outputs at the send time.
    clik_context = handles.clik.GetMyContextFromRoot(simulator.get_context())
    np.testing.assert_array_equal(
        messages[-1].q, handles.clik.get_commanded_position_output_port().Eval(clik_context))
    log = handles.sender.log
    assert log.sent == 6 and log.reflected_frames == 1 and log.latencies().size == 1
    assert log.step_times().size >= 5


def test_stream_runs_in_memory_and_summarises(default_clip):
    """The whole loop unpaced for 1 s of controller time, with servos: 200 commands."""
    queue, sink = InMemoryPoseSource(), InMemorySink()
    for i in range(0, 60, 2):
        queue.push(clip_frame(default_clip, i))
    config = StreamConfig(realtime_rate=0.0)
    summary = stream(config, duration=1.0, queue=queue, sink=sink)
    assert len(sink.datagrams) == 200 and summary.status.commands_sent == 200
    report = summary.to_dict()
    json.dumps(report)
    assert report["frames"]["accepted"] == 30 and not summary.interrupted
    assert report["latency_ms"]["count"] == 1  # all frames drained at the first update
    assert summary.status.mode == "resting"  # no frame for the last 0.99 s


def test_stream_config_loads_from_yaml():
    text = """
listen: 127.0.0.1:0
send: 127.0.0.1:9999
source_lead: 0.0015
scenario:
  clik: {num_tasks: 4, method: {name: weighting}}
  servo: {enabled: false}
reference: {cutoff_hz: 4.0, silence_timeout: 1.0, rest_to_neutral: true}
command: {names_every: 1}
"""
    config = yaml_load_typed(schema=StreamConfig, data=text, defaults=StreamConfig())
    config.validate()
    assert config.scenario.clik.num_tasks == 4 and config.reference.cutoff_hz == 4.0
    assert config.scenario.servo.time_step == 0.0025  # the stream default is kept
    bad = StreamConfig(source_lead=0.0045)
    with pytest.raises(ConfigError):
        bad.validate()


def test_stream_builds_its_controller_through_make_controller(monkeypatch):
    """The live diagram's controller comes from the shared path (a tagged method config
    from YAML included), and drake_diffik is refused in one line."""
    from cclik_drake.core.methods import select_method
    from cclik_drake.online import streaming

    built = []
    make = streaming.make_controller
    monkeypatch.setattr(streaming, "make_controller",
                        lambda **kw: built.append(kw["config"]) or make(**kw))
    text = """
scenario:
  clik: {num_tasks: 4, method: !WeightingMethod {weighting: {rho: 0.5}}}
  servo: {enabled: false}
"""
    config = yaml_load_typed(schema=StreamConfig, data=text, defaults=StreamConfig())
    handles = build_streaming_diagram(config=config, queue=InMemoryPoseSource(), sink=None)
    assert built == [config.scenario.clik]
    assert handles.clik._method.weighting.rho == 0.5
    config.scenario.clik.method = select_method(config.scenario.clik.method, "drake_diffik")
    with pytest.raises(ConfigError, match="not 'drake_diffik'"):
        build_streaming_diagram(config=config, queue=InMemoryPoseSource(), sink=None)
