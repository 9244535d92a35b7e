"""The seven nodes as real processes over DDS on loopback (Section VII, Fig. 11).

Each test runs its nodes as console scripts with ``config/experiment.yaml``, on a private
ROS domain with localhost discovery, and stops every process group in its teardown. The
test talks to them through its own rclpy node (:class:`node_harness.RosProbe`).
"""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path

import numpy as np
import yaml
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from cbf_safety.ros import launcher
from cbf_safety.experiment.bag_io import ResultBagWriter
from cbf_safety.experiment.closed_loop import ExperimentConfig
from cbf_safety.experiment.parameters import NODES, START_POSITIONS, load_parameter_file, specs_for
from support.node_harness import CONFIG, ROOT, RosProbe

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
PIPELINE = ('robot_driver_sim', 'delay_predictor', 'nominal_trajectory', 'safety_filter',
            'obstacle_tracker')
RATE_HZ = 125.0  # safety_filter rate in config/experiment.yaml


def stamp_s(msg) -> float:
    """Header stamp of a message, s."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def diagnostics_of(probe: RosProbe, name: str) -> list[dict[str, str]]:
    """Key-values (plus 'level' and 'message') of every received status of ``name``."""
    out = []
    for _, array in probe.received.get('/diagnostics', []):
        for status in array.status:
            if status.name == name:
                entry = {kv.key: kv.value for kv in status.values}
                entry.update(level=str(status.level[0]), message=status.message)
                out.append(entry)
    return out


def _plain(value):
    """Return a parameter value as plain Python (lists for arrays)."""
    return list(value) if isinstance(value, (list, tuple)) or hasattr(value, 'tolist') \
        else value


def write_track_bag(folder: Path, seconds: float, rate_hz: float,
                    start_ns: int = 1_700_000_000_000_000_000, lead_in_s: float = 0.0) -> int:
    """Write a small bag: a TransformStamped track moving along x at 0.1 m/s; return count.

    With ``lead_in_s``, a String on /test/lead_in precedes the track by that long.
    """
    count = int(seconds * rate_hz)
    with ResultBagWriter(folder) as bag:
        bag.add_topic('/vicon/box/box', 'geometry_msgs/msg/TransformStamped')
        if lead_in_s:
            bag.add_topic('/test/lead_in', 'std_msgs/msg/String')
            bag.write('/test/lead_in', start_ns - round(lead_in_s * 1e9),
                      bag.message('std_msgs/msg/String', data='lead-in'))
        for i in range(count):
            stamp = start_ns + round(i * 1e9 / rate_hz)
            bag.write_transform('/vicon/box/box', stamp + 3_000_000, stamp,
                                (1.0 + 0.1 * i / rate_hz, 0.0, 0.5))
    return count


# ----------------------------------------------------------------------- start and stop


def test_every_node_declares_its_parameters_and_stops_cleanly_on_sigint(ros, tmp_path):
    """All seven nodes declare their parameters, run with the file's values, exit 0 on SIGINT.

    Every parameter of the table, with its description, range and read-only flag.
    """
    processes, probe = ros
    write_track_bag(tmp_path / 'track', seconds=1.0, rate_hz=50.0)
    extra = {'bag_player': (f'bag:={tmp_path / "track"}', 'loop:=true'),
             'bag_recorder': (f'output:={tmp_path / "recorded"}',)}
    running_overrides = {'bag_player': {'bag': str(tmp_path / 'track'), 'loop': True},
                         'bag_recorder': {'output': str(tmp_path / 'recorded')}}
    from_file = load_parameter_file(CONFIG)
    for node in NODES:
        processes.start(node, *extra.get(node, ()))
    for node in NODES:
        client = probe.parameters(node, timeout=30.0)
        specs = specs_for(node)
        listed = probe.result(client.list_parameters()).result.names
        assert {s.name for s in specs} <= set(listed), node
        described = probe.result(client.describe_parameters([s.name for s in specs]))
        for spec, descriptor in zip(specs, described.descriptors):
            assert descriptor.name == spec.name
            assert descriptor.description == spec.description, spec.name
            assert descriptor.read_only == spec.read_only, spec.name
            if isinstance(spec.default, float) and spec.low is not None:
                assert descriptor.type == ParameterType.PARAMETER_DOUBLE
                (bounds,) = descriptor.floating_point_range
                assert (bounds.from_value, bounds.to_value) == (spec.low, spec.high)
            if isinstance(spec.default, int) and not isinstance(spec.default, bool):
                (bounds,) = descriptor.integer_range
                assert (bounds.from_value, bounds.to_value) == (spec.low, spec.high)
        values = probe.result(client.get_parameters([s.name for s in specs])).values
        running = {s.name: _plain(parameter_value_to_python(v)) for s, v in zip(specs, values)}
        expected = dict(from_file[node])
        expected.update(running_overrides.get(node, {}))
        assert running == expected, node
    codes = processes.stop_all()
    assert codes == {node: 0 for node in NODES}, {n: processes.log(n) for n in NODES}
    for node in NODES:
        assert 'Traceback' not in processes.log(node), processes.log(node)


@pytest.mark.parametrize('node, override, named', [
    ('safety_filter', 'control_points:=[nope, elbow, forearm_mid, wrist, flange]', "'nope'"),
    ('safety_filter', 'gamma:=0.0', 'gamma must be > 0'),
    ('safety_filter', 'controller_joints:=[joint_1, joint_2, joint_3, joint_4, joint_5, J6]',
     'unknown: J6'),
    ('safety_filter', 'limb_starts:=[2, 3]', 'limb_starts (2), limb_ends (1)'),
    ('robot_driver_sim', 'robot_description:=/nonexistent/arm.urdf', '/nonexistent/arm.urdf'),
])
def test_a_bad_parameter_at_start_exits_2_with_one_line(ros, node, override, named):
    """An unusable start value ends the node with status 2 and one line naming it."""
    processes, _ = ros
    process = processes.start(node, override)
    assert process.wait(30.0) == 2
    log = processes.log(node)
    assert 'Traceback' not in log
    fatal = [line for line in log.splitlines() if 'FATAL' in line]
    assert len(fatal) == 1 and named in fatal[0], log


def test_the_safety_filter_starts_with_a_persons_limbs(ros):
    """limb_starts/limb_ends/limb_radii at start: declared as given, logged, exit 0."""
    processes, probe = ros
    limbs = {'limb_starts': [2, 3, 1, 1], 'limb_ends': [4, 5, 2, 3],
             'limb_radii': [0.06, 0.06, 0.07, 0.07]}
    processes.start('safety_filter', *(f'{name}:={value}' for name, value in limbs.items()))
    client = probe.parameters('safety_filter', timeout=30.0)
    values = probe.result(client.get_parameters(list(limbs))).values
    assert {name: _plain(parameter_value_to_python(v)) for name, v in zip(limbs, values)} \
        == limbs
    described = probe.result(client.describe_parameters(['limb_starts']))
    assert described.descriptors[0].type == ParameterType.PARAMETER_INTEGER_ARRAY
    assert probe.spin_until(lambda: 'limbs 2-4, 3-5, 1-2, 1-3' in
                            processes.log('safety_filter'), 10.0), processes.log('safety_filter')
    assert processes.stop_all() == {'safety_filter': 0}


# ----------------------------------------------------------------------- the pipeline


@pytest.mark.parametrize('layout', ['separate', 'pipeline'])
def test_pipeline_moves_the_robot_along_its_line_safely_and_takes_a_new_gamma(ros, layout):
    """The pipeline on a slice of walk_around: on rate, along the line, clear; γ set live.

    Tracker, predictor, nominal task, filter and simulated robot, fed by the player:
    commands at the filter's rate, the flange travels along the line, every control-point
    sphere stays clear of the recorded obstacle, γ set while running shows in
    /diagnostics while a bad γ is refused with a reason; when the obstacle data stop, the
    robot is braked to a stop and held; SIGINT ends every process cleanly. Both layouts:
    every node its own process, and all five in one ``pipeline`` process.
    """
    processes, probe = ros

    def log(node: str) -> str:
        return processes.log(node if layout == 'separate' else 'pipeline')

    commands = probe.record('/joint_command', JointState)
    states = probe.record('/joint_states', JointState)
    mocap = probe.record('/vicon/box/box', TransformStamped, qos_profile_sensor_data)
    barrier = probe.record('/safety_filter/barrier', Float64MultiArray)
    probe.record('/diagnostics', DiagnosticArray)
    for node in (PIPELINE if layout == 'separate' else ['pipeline']):
        processes.start(node)
    filter_params = probe.parameters('safety_filter', timeout=30.0)
    for node in PIPELINE:
        probe.parameters(node, timeout=30.0)  # every node is up, in either layout
    processes.start('bag_player', f'bag:={ROOT / "bags" / "walk_around"}', 'start_offset:=3.0')
    assert probe.spin_until(lambda: len(mocap) > 0, 30.0), processes.log('bag_player')
    assert probe.spin_until(lambda: any(d['fallback'] == 'optimal' for d in diagnostics_of(
        probe, 'safety_filter')), 10.0), log('safety_filter')
    started = time.monotonic()
    probe.spin_for(8.0)

    # Commands at ≈ the configured rate (their stamps are the filter's cycle times). The
    # grid itself is the bench's to measure (missed deadlines); on this shared machine a
    # loaded run skips cycles (medians of 8.8 and 9.7 ms seen under CPU steal), so this
    # only tells the configured 125 Hz from another rate.
    stamps = np.array([stamp_s(m) for t, m in commands if t >= started])
    period = np.median(np.diff(stamps))
    assert period == pytest.approx(1.0 / RATE_HZ, rel=0.25)
    assert stamps.size / (stamps[-1] - stamps[0]) > 0.6 * RATE_HZ  # on a shared machine
    reported = [float(d['rate_hz']) for d in diagnostics_of(probe, 'safety_filter')[-20:]]
    assert 0.6 * RATE_HZ < np.median(reported) < 1.1 * RATE_HZ  # its own count, node clock

    # The robot (its reported joint states) follows the line task: along y at x, z of the
    # line, the flange pointing down.
    robot = ExperimentConfig().robot()
    moving = [(stamp_s(m), np.array(m.position)) for t, m in states if t >= started]
    flange = np.array([robot.frame_position(q, 'tool0') for _, q in moving])
    assert np.ptp(flange[:, 1]) > 0.3, 'the flange did not travel along the line'
    off_line = np.hypot(flange[:, 0] - 0.8, flange[:, 2] - 0.5)
    assert np.median(off_line) < 0.03

    # Every control-point sphere stays outside the obstacle sphere (recorded positions,
    # actual joint positions, no margin).
    track_t = np.array([stamp_s(m) for _, m in mocap])
    track_p = np.array([[m.transform.translation.x, m.transform.translation.y,
                         m.transform.translation.z] for _, m in mocap])
    radii = np.array([p.radius for p in robot.control_points]) + 0.05
    clearance = []
    for t, q in moving:
        if track_t[0] <= t <= track_t[-1]:
            obstacle = np.array([np.interp(t, track_t, track_p[:, i]) for i in range(3)])
            points = robot.snapshot(q, np.zeros(robot.n)).positions
            clearance.append(np.min(np.linalg.norm(points - obstacle, axis=1) - radii))
    assert len(clearance) > 100 and min(clearance) > 0.0
    # h per control point, in the order of control_points, names in the layout.
    names = 'upper_arm_mid,elbow,forearm_mid,wrist,flange'
    assert all(m.layout.dim[0].label == names and len(m.data) == 5 for _, m in barrier)
    assert sum(all(map(math.isfinite, m.data)) for t, m in barrier if t >= started) > 100

    # γ at run time: accepted and reported; refused with a reason, old value kept.
    result = probe.result(filter_params.set_parameters([Parameter('gamma', value=2.0)]))
    assert result.results[0].successful
    assert probe.spin_until(lambda: diagnostics_of(probe, 'safety_filter')[-1]['gamma'] == '2',
                            2.0)
    for bad, reason in ((-1.0, 'gamma'), (math.nan, 'gamma'), ('fast', 'DOUBLE')):
        result = probe.result(filter_params.set_parameters([Parameter('gamma', value=bad)]))
        assert not result.results[0].successful
        assert reason in result.results[0].reason
    (value,) = probe.result(filter_params.get_parameters(['gamma'])).values
    assert value.double_value == 2.0
    probe.spin_for(0.5)
    assert diagnostics_of(probe, 'safety_filter')[-1]['gamma'] == '2'

    # No more obstacle data: the filter brakes to a stop and holds there.
    processes.stop('bag_player')
    probe.spin_for(1.5)
    last = diagnostics_of(probe, 'safety_filter')[-1]
    assert last['fallback'] == 'stale' and last['level'] == '1', last
    recent = [m for t, m in commands if t > time.monotonic() - 0.3]
    assert len(recent) > 10
    for m in recent:
        assert np.all(np.array(m.velocity) == 0.0)
        assert np.array_equal(m.position, recent[0].position)

    codes = processes.stop_all()  # SIGINT, as ros2 launch sends it
    assert set(codes.values()) == {0}, {key: processes.log(key)[-2000:] for key in codes}
    for key in codes:
        assert 'Traceback' not in processes.log(key), processes.log(key)


# ----------------------------------------------------------------------- the robot driver


def test_robot_driver_delays_the_commands_and_holds_the_last_one_when_they_stop(ros):
    """The driver reports q_cmd(t − τ), then holds the last command at rest.

    The URDF is latched on /robot_description for late subscribers.
    """
    processes, probe = ros
    states = probe.record('/joint_states', JointState)
    processes.start('robot_driver_sim')
    command_pub = probe.node.create_publisher(JointState, '/joint_command', 10)
    assert probe.spin_until(lambda: command_pub.get_subscription_count() > 0 and states, 30.0)
    q0 = np.array(START_POSITIONS)
    assert np.allclose(states[-1][1].position, q0)
    names = list(ExperimentConfig().robot().joint_names)
    sent = []
    for i in range(100):  # 1 s at 100 Hz, joint 1 ramping at 0.2 rad/s
        now = probe.node.get_clock().now()
        q = q0 + np.array([0.002 * (i + 1), 0, 0, 0, 0, 0])
        msg = JointState(name=names, position=q.tolist(), velocity=[0.2, 0, 0, 0, 0, 0])
        msg.header.stamp = now.to_msg()
        command_pub.publish(msg)
        sent.append((now.nanoseconds * 1e-9, q[0]))
        probe.spin_for(0.01)
    stopped = time.monotonic()
    probe.spin_for(1.5)

    # While streaming: the reported position is the command sent ≈ τ = 0.1 s before.
    sent_t, sent_q = np.array(sent).T
    lags = []
    for _, m in states:
        t, q = stamp_s(m), m.position[0]
        if sent_q[0] < q < sent_q[-1]:
            k = int(np.argmin(np.abs(sent_q - q)))
            assert sent_q[k] == pytest.approx(q, abs=1e-9)  # an exact command, held
            lags.append(t - sent_t[k])
    assert len(lags) > 50
    assert np.median(lags) == pytest.approx(0.1, abs=0.01)

    # Stopped: the last command, held, at rest.
    held = [m for t, m in states if t > stopped + 0.3]
    assert len(held) > 50
    for m in held:
        assert np.allclose(m.position, q0 + [0.2, 0, 0, 0, 0, 0], atol=1e-12)
        assert np.all(np.array(m.velocity) == 0.0)

    description = probe.record('/robot_description', String, LATCHED)
    assert probe.spin_until(lambda: description, 5.0)
    assert '<robot' in description[0][1].data


# ----------------------------------------------------------------------- bags


def test_bag_recorder_writes_every_message_it_received_on_sigterm(ros, tmp_path):
    """The bag closed on SIGTERM holds all N messages published at 100 Hz, in order.

    A latched /robot_description is recorded too, as latched.
    """
    processes, probe = ros
    output = tmp_path / 'recorded'
    processes.start('bag_recorder', f'output:={output}', "topics:=['/test/counter']")
    description_pub = probe.node.create_publisher(String, '/robot_description', LATCHED)
    description_pub.publish(String(data='<robot name="test"/>'))
    counter_pub = probe.node.create_publisher(String, '/test/counter', 10)
    assert probe.spin_until(lambda: counter_pub.get_subscription_count() > 0
                            and description_pub.get_subscription_count() > 0, 30.0)
    probe.spin_for(0.5)  # for the recorder's side of the match, too
    count = 250
    for i in range(count):  # 2.5 s at 100 Hz
        counter_pub.publish(String(data=str(i)))
        probe.spin_for(0.01)
    probe.spin_for(0.5)
    assert processes.stop('bag_recorder', signal.SIGTERM) == 0, processes.log('bag_recorder')

    store = get_typestore(Stores.ROS2_JAZZY)
    reader = Reader(output)
    reader.open()
    try:
        by_topic: dict[str, list[str]] = {}
        for conn, _, raw in reader.messages():
            by_topic.setdefault(conn.topic, []).append(
                store.deserialize_cdr(raw, conn.msgtype).data)
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
    finally:
        reader.close()
    assert by_topic['/test/counter'] == [str(i) for i in range(count)]
    assert by_topic['/robot_description'] == ['<robot name="test"/>']
    assert qos['/robot_description'].durability.name == 'TRANSIENT_LOCAL'
    assert 'wrote 251 messages' in processes.log('bag_recorder')
    assert 'Failed to publish log message to rosout' not in processes.log('bag_recorder')


def test_bag_player_keeps_stamps_publishes_clock_and_exits_when_done(ros, tmp_path):
    """With publish_clock: stamps kept, /clock from the bag, recorded spacing, exit 0 at end.

    Every message arrives, spaced as recorded, the player ends by itself, and a node run
    with use_sim_time (the driver) stamps its messages with the bag's clock.
    """
    processes, probe = ros
    # The lead-in gives the track's subscription time to match the player's publisher in
    # turn (discovery on a loaded machine can take a second).
    count = write_track_bag(tmp_path / 'track', seconds=1.0, rate_hz=50.0, lead_in_s=1.5)
    # Keep all of it: with the default 10-deep history a probe stalled for 0.2 s on a loaded
    # machine lost one of 50 messages before taking them (the player had sent every one).
    received = probe.record('/vicon/box/box', TransformStamped, 1000)
    probe.record('/test/lead_in', String)
    clock = probe.record('/clock', Clock)
    states = probe.record('/joint_states', JointState)
    processes.start('robot_driver_sim', 'use_sim_time:=true')
    assert probe.spin_until(lambda: probe.node.count_publishers('/joint_states'), 30.0)
    player = processes.start('bag_player', f'bag:={tmp_path / "track"}', 'publish_clock:=true')
    assert probe.spin_until(lambda: player.poll() is not None, 30.0)
    probe.spin_for(0.2)
    assert player.returncode == 0, processes.log('bag_player')
    assert len(received) == count
    stamps_ns = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                          for _, m in received])
    assert stamps_ns[0] == 1_700_000_000 * 10**9 and np.all(np.diff(stamps_ns) == 20_000_000)
    stamps = stamps_ns * 1e-9
    arrivals = np.array([t for t, _ in received])
    assert arrivals[-1] - arrivals[0] == pytest.approx(stamps[-1] - stamps[0], abs=0.1)
    ticks = np.array([m.clock.sec + m.clock.nanosec * 1e-9 for _, m in clock])
    assert ticks.size > count and np.all(np.diff(ticks) >= 0)
    assert ticks[-1] == pytest.approx(stamps[-1] + 0.003, abs=0.002)  # the last log time
    # A node with use_sim_time runs on that clock: its stamps lie in the bag's time range
    # (from the lead-in's start; the probe may have missed the first /clock ticks).
    sim = np.array([stamp_s(m) for _, m in states])
    bag_start = stamps[0] - 1.5 - 0.05
    assert sim.size > 50, sim.size
    outside = sim[(sim < bag_start) | (sim > ticks[-1])]
    assert outside.size == 0, (f'{outside.size} of {sim.size} stamps outside [{bag_start:.3f}, '
                               f'{ticks[-1]:.3f}]: {outside[:5]}')


def test_robot_description_may_be_urdf_text_as_ros_carries_it(ros, tmp_path):
    """``robot_description`` holding the URDF text itself (as the ROS parameter and topic
    carry it), from a parameter file: the driver starts, latches that text, and reports
    the arm's joints; the filter starts on the same text."""
    processes, probe = ros
    bundled = (ROOT / 'cbf_safety' / 'urdf' / 'fanuc_cr15ia_like.urdf').read_text()
    text = bundled.replace('<robot name="fanuc_cr15ia_like"', '<robot name="arm_from_text"')
    assert text != bundled  # so the latched text can only be the parameter's
    params = tmp_path / 'urdf_text.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'robot_description': text}}}))
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    descriptions = probe.record('/robot_description', String, latched)
    states = probe.record('/joint_states', JointState)
    for node in ('robot_driver_sim', 'safety_filter'):  # this file only
        launcher.NodeProcesses.start(processes, node, params_file=params)
    assert probe.spin_until(lambda: descriptions and states, 30.0), \
        processes.log('robot_driver_sim')
    assert descriptions[0][1].data == text
    assert list(states[-1][1].name) == list(ExperimentConfig().robot().joint_names)
    probe.parameters('safety_filter', timeout=30.0)
    assert processes.processes['safety_filter'].poll() is None, processes.log('safety_filter')
