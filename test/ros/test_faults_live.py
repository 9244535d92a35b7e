"""The safety-faults issue's classes once over DDS, with the whole pipeline as processes.

The tracker alone (a fast mover, a second mocap publisher) is test_faults_tracker.py, the
driver alone (a merged command stream) test_faults_command.py; the same classes offline are
test_faults_offline.py. Here: the node's decisions are the supervisor's (its input log
replays to the same commands), the solver asked for is the one that runs, a lunge faster
than ``max_speed`` is kept clear of, a second publisher on ``/joint_command`` stops the
robot, a robot restarted elsewhere gets no command step, and the commands' stamp velocities
stay within the limits on this loaded machine.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import TransformStamped
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState

from support import fault_scenarios as scenarios
from cbf_safety.core.arm_safety_filter import ArmSafetyFilter
from cbf_safety.core.supervisor import STATUSES, CycleSupervisor, replay_journal
from cbf_safety.experiment.bag_io import ResultBagWriter
from cbf_safety.experiment.parameters import (experiment_config, filter_config,
                                              load_parameter_file, supervisor_config)
from support.fault_helpers import (OBSTACLE_TOPIC, STAMP_TOLERANCE, clearances, command_arrays,
                                   write_pieces)
from support.node_harness import CONFIG, NodeProcesses, RosProbe
from test_faults import LAYOUTS, Recording, start_pipeline

_FILE = load_parameter_file(CONFIG)
SF = _FILE['safety_filter']
V_MAX = float(SF['max_joint_velocity'][0])
A_MAX = float(SF['max_joint_acceleration'][0])
DELAY = float(SF['delay'])
PERIOD = 1.0 / float(SF['rate'])
ERROR = 2


def _start(processes: NodeProcesses, probe: RosProbe, layout: str = 'separate',
           **filter_overrides: str) -> Recording:
    """The pipeline in ``layout``, the filter with node-scoped overrides (separate only)."""
    return start_pipeline(processes, probe, layout,
                          tuple(f'{k}:={v}' for k, v in filter_overrides.items()))


def _play(processes: NodeProcesses, probe: RosProbe, bag: Path, timeout: float = 60.0) -> None:
    player = processes.start('bag_player', f'bag:={bag}')
    assert probe.spin_until(lambda: player.poll() is not None, timeout), \
        processes.log('bag_player')
    assert player.returncode == 0, processes.log('bag_player')


def _stamp_rates(commands) -> tuple[float, float]:
    """Largest |Δq|/Δstamp and |Δv|/Δstamp between consecutive commands."""
    _, stamps, q, v = command_arrays(commands)
    dt = np.diff(stamps)[:, None]
    assert np.all(dt > 0.0)
    return (float(np.abs(np.diff(q, axis=0) / dt).max()),
            float(np.abs(np.diff(v, axis=0) / dt).max()))


def test_the_node_is_the_supervisor_its_input_log_replays_to_the_same_commands(ros, tmp_path):
    """walk_around 4.5-9 s (the box comes to the line) through the pipeline, the filter
    with ``qp_solver:=daqp`` and ``input_log``: /diagnostics name daqp as the solver that
    runs; the log fed to a fresh supervisor offline gives every command the robot received,
    to 1e-9 (in fact bit for bit); consecutive commands' stamp velocities stay within the
    limits however the cycles jittered."""
    processes, probe = ros
    journal = tmp_path / 'inputs.jsonl'
    run = _start(processes, probe, qp_solver='daqp', input_log=str(journal))
    _play(processes, probe, write_pieces(tmp_path / 'piece', [(4.5, 9.0)]))
    probe.spin_for(0.5)
    assert processes.stop('safety_filter') == 0, processes.log('safety_filter')
    probe.spin_for(0.3)
    reports = run.filter_reports()
    assert reports and {r['qp_solver'] for r in reports} == {'daqp'}
    counts = {name: sum(int(r.get(f'{name}_cycles', 0)) for r in reports) for name in STATUSES}
    assert counts['optimal'] > 300, counts

    config = experiment_config(_FILE)
    values = dict(SF, qp_solver='daqp')
    safety = ArmSafetyFilter(config.robot(), filter_config(values), np.zeros(6),
                             barriers=config.barriers())  # the node's: the link capsules
    assert safety.qp.solver == 'daqp'
    records = [json.loads(line) for line in journal.read_text().splitlines()]
    # Each input with its stamp and the node-clock time it arrived, in arrival order.
    received = np.array([r['received'] for r in records])
    assert np.all(np.diff(received) >= 0.0)
    assert {r['kind'] for r in records} >= {'plan', 'measured', 'obstacles', 'nominal',
                                            'publishers', 'cycle'}
    decisions = replay_journal(records, CycleSupervisor(safety, supervisor_config(values)))
    by_stamp = {round(d.stamp_s * 1e9): d for d in decisions}
    _, stamps, q, v = command_arrays(run.commands)
    assert len(stamps) > 400
    worst = 0.0
    for stamp, q_live, v_live in zip(stamps, q, v):
        decision = by_stamp[round(stamp * 1e9)]
        worst = max(worst, float(np.abs(decision.command.q - q_live).max()),
                    float(np.abs(decision.command.v - v_live).max()))
    assert worst <= 1e-9
    # Every command the node sent once the probe was matched reached it, in order.
    # Compared in whole nanoseconds, as the stamps travel: a float second and its message
    # stamp (rounded to the ns) may differ in the last bit, which at the window's ends
    # would drop a command that did arrive.
    first, last = round(stamps[0] * 1e9), round(stamps[-1] * 1e9)
    sent = [d.stamp_s for d in decisions if first <= round(d.stamp_s * 1e9) <= last]
    assert len(sent) == len(stamps)
    rate_q, rate_v = _stamp_rates(run.commands)
    assert rate_q <= V_MAX * (1 + STAMP_TOLERANCE) and rate_v <= A_MAX * (1 + STAMP_TOLERANCE)
    print(f'\nreplayed {len(decisions)} commands, largest difference {worst:.1e}; '
          f'stamp velocity {rate_q:.3f} rad/s, acceleration {rate_v:.3f} rad/s²')


@pytest.mark.parametrize('layout', LAYOUTS)
def test_a_lunge_faster_than_max_speed_is_kept_clear_of_live(ros, tmp_path, layout):
    """A hand lunging at 5 m/s at the flange (max_speed 3 m/s): no contact over DDS."""
    processes, probe = ros
    bag = tmp_path / 'lunge'
    stamps, logs, positions = scenarios.lunge(5.0)
    with ResultBagWriter(bag) as writer:
        writer.add_topic(OBSTACLE_TOPIC, 'geometry_msgs/msg/TransformStamped')
        for stamp, log, p in zip(stamps, logs, positions):
            writer.write_transform(OBSTACLE_TOPIC, round(log * 1e9), round(stamp * 1e9), p)
    run = _start(processes, probe, layout)
    _play(processes, probe, bag)
    probe.spin_for(0.3)
    distances = clearances(run.states, run.mocap)
    assert distances.size > 300
    statuses = {r['fallback'] for r in run.filter_reports()}
    assert 'uncertain' in statuses  # the motion was unknown for a few samples: it braked
    assert distances.min() > 0.0, distances.min()
    print(f'\nlunge 5 m/s live: min clearance {distances.min() * 1000:.1f} mm, '
          f'statuses {sorted(statuses)}')


@pytest.mark.parametrize('layout', LAYOUTS)
def test_a_second_command_publisher_stops_the_robot_with_an_error(ros, tmp_path, layout):
    """Another node publishes on /joint_command: within 0.5 s the filter reports ERROR
    'conflict', brakes to rest and holds; once it is gone the task resumes."""
    processes, probe = ros
    run = _start(processes, probe, layout)
    processes.start('bag_player', f'bag:={write_pieces(tmp_path / "far", [(9.5, 30.0)])}')

    def moving() -> bool:
        return bool(run.commands) and float(np.abs(run.commands[-1][1].velocity).max()) > 0.1

    assert probe.spin_until(moving, 30.0)
    intruder = probe.node.create_publisher(JointState, '/joint_command', 10)
    appeared = time.monotonic()
    assert probe.spin_until(lambda: any(
        r['level'] == ERROR and r['fallback'] == 'conflict' and r['received'] > appeared
        for r in run.filter_reports()), 5.0), [
            (round(r['received'] - appeared, 2), r['message'], r.get('command_publishers'))
            for r in run.filter_reports()][-5:] + [processes.log('safety_filter')[-3000:]]
    detected = min(r['received'] for r in run.filter_reports()
                   if r['fallback'] == 'conflict') - appeared
    probe.spin_for(1.0)
    received, _, q, v = command_arrays(run.commands)
    held = received > appeared + 0.5 + V_MAX / A_MAX
    assert held.sum() > 20 and np.all(v[held] == 0.0)
    assert np.ptp(q[held], axis=0).max() == 0.0
    report = next(r for r in run.filter_reports() if r['fallback'] == 'conflict')
    assert report['message'].startswith('conflict: 2 publishers on the command topic')
    probe.node.destroy_publisher(intruder)
    gone = time.monotonic()
    assert probe.spin_until(lambda: bool(run.commands) and run.commands[-1][0] > gone
                            and float(np.abs(run.commands[-1][1].velocity).max()) > 0.05,
                            10.0), 'the task did not resume'
    # The robot itself moves again: the driver's protective stop (it refused the merged
    # stream) ends once the filter's chain is back at the held position.

    def robot_moves() -> bool:
        later = [np.array(m.position) for t, m in run.states if t > gone]
        return len(later) > 2 and float(np.ptp(np.array(later), axis=0).max()) > 0.01

    assert probe.spin_until(robot_moves, 10.0), processes.log('robot_driver_sim')[-2000:]
    resumed = time.monotonic() - gone
    print(f'\nsecond publisher: conflict reported {detected:.2f} s after it appeared, '
          f'then at rest and held; the robot moving again {resumed:.2f} s after it left')


def test_a_robot_restarted_elsewhere_gets_no_command_step(ros, tmp_path):
    """The driver is killed while the robot moves and started again re-homed 0.4 rad away:
    the filter re-anchors its chain to the robot, and no command ever lies farther from
    the last measured position it had than q̇_max (Δt + τ + the measurement's age) + 2 cm
    of tolerance. Checked on the filter's own input log (what it saw, when), whose
    commands are the live ones (the first test of this file)."""
    processes, probe = ros
    journal = tmp_path / 'inputs.jsonl'
    run = _start(processes, probe, input_log=str(journal))
    processes.start('bag_player', f'bag:={write_pieces(tmp_path / "far", [(9.5, 30.0)])}')

    def moving() -> bool:
        return bool(run.commands) and float(np.abs(run.commands[-1][1].velocity).max()) > 0.1

    assert probe.spin_until(moving, 30.0)
    assert processes.stop('robot_driver_sim', signal.SIGKILL) == -signal.SIGKILL
    probe.spin_for(1.0)
    q_last = np.array(run.states[-1][1].position)
    rehomed = q_last + np.array([0.4, -0.25, 0.2, 0.0, 0.1, -0.3])
    restarted, restarted_wall = time.monotonic(), time.time()  # the nodes' clock: wall time
    processes.start('robot_driver_sim', 'initial_positions:=[' + ', '.join(
        f'{x:.6f}' for x in rehomed) + ']')
    assert probe.spin_until(lambda: any(
        r['received'] > restarted and r.get('reanchored', '0') != '0'
        for r in run.filter_reports()), 15.0), processes.log('safety_filter')
    probe.spin_for(1.5)
    # The probe may discover the new driver seconds late on a loaded machine: wait for it.
    assert probe.spin_until(lambda: sum(t > restarted for t, _ in run.states) > 50, 15.0)
    assert processes.stop('safety_filter') == 0, processes.log('safety_filter')

    config = experiment_config(_FILE)
    safety = ArmSafetyFilter(config.robot(), filter_config(SF), np.zeros(6),
                             barriers=config.barriers())
    supervisor = CycleSupervisor(safety, supervisor_config(SF))
    records = [json.loads(line) for line in journal.read_text().splitlines()]
    worst, reanchored, measured, where = 0.0, 0, None, None
    for record in records:
        replay_journal([record], supervisor)  # one record at a time, to see each cycle
        if record['kind'] == 'measured':
            measured = (record['stamp'], np.array(record['q']))
        elif record['kind'] == 'cycle' and measured is not None and supervisor.filter.q.size:
            if supervisor.last_stamp != record['now']:
                continue  # no command this cycle (waiting, or the clock did not advance)
            age = max(record['now'] - measured[0], 0.0)
            bound = V_MAX * (2 * PERIOD + DELAY + age) + 0.02
            ratio = float(np.abs(supervisor.filter.q - measured[1]).max()) / bound
            if ratio > worst:
                worst, where = ratio, (record['now'], age, supervisor.filter.q.tolist(),
                                       measured[1].tolist())
    reanchored = sum(int(r.get('reanchored', 0)) for r in run.filter_reports())
    assert reanchored >= 1
    assert worst <= 1.0, where
    # The robot moves on from where it was re-homed, never jumping back: between any two
    # reported states (as far apart as discovery lets the probe see them) no joint moved
    # faster than the limit, and the first is within reach of the re-homed pose.
    after = [(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, np.array(m.position))
             for t, m in run.states if t > restarted]
    assert len(after) > 50
    stamps = np.array([t for t, _ in after])
    positions = np.array([q for _, q in after])
    speeds = np.abs(np.diff(positions, axis=0)) / np.diff(stamps)[:, None]
    assert speeds.max() <= V_MAX * (1 + STAMP_TOLERANCE), speeds.max()
    assert np.abs(positions[0] - rehomed).max() <= V_MAX * (stamps[0] - restarted_wall) + 1e-6
    print(f'\nrestart re-homed 0.4 rad away: re-anchored {reanchored}x, largest command '
          f'distance to the measured robot {worst:.2f} of its bound')


@pytest.mark.parametrize('layout', LAYOUTS)
def test_a_second_mocap_source_is_a_conflict_the_filter_reports_as_an_error(ros, tmp_path, layout):
    """A second node publishes another box position on the mocap topic while the bag plays:
    the tracker reports a conflict, and the filter's /diagnostics say ERROR 'conflict'
    naming ``box#conflict`` while it lasts, keeping clear of both (commands keep flowing,
    within the limits); when it stops, the filter is back to OK."""
    processes, probe = ros
    run = _start(processes, probe, layout)
    processes.start('bag_player', f'bag:={write_pieces(tmp_path / "far", [(9.5, 30.0)])}')
    assert probe.spin_until(lambda: any(r['fallback'] == 'optimal'
                                        for r in run.filter_reports()), 30.0)
    spoof = probe.node.create_publisher(TransformStamped, OBSTACLE_TOPIC,
                                        qos_profile_sensor_data)
    clock = probe.node.get_clock()
    started = time.monotonic()

    def conflicts() -> list[dict]:
        return [r for r in run.filter_reports()
                if r['received'] > started and r['fallback'] == 'conflict']

    # At least 2 s, and until the filter has reported the conflict 3 times (a loaded machine
    # may take a while to match the new publisher and to deliver the reports).
    while time.monotonic() - started < 2.0 or (len(conflicts()) < 3
                                               and time.monotonic() - started < 15.0):
        msg = TransformStamped()
        msg.header.stamp = clock.now().to_msg()
        msg.header.frame_id = 'world'
        msg.transform.translation.x, msg.transform.translation.y = -1.2, -1.0
        msg.transform.translation.z, msg.transform.rotation.w = 0.8, 1.0
        spoof.publish(msg)
        probe.spin_for(0.01)
    probe.node.destroy_publisher(spoof)
    stopped = time.monotonic()
    assert probe.spin_until(lambda: any(r['fallback'] == 'optimal' and r['received'] > stopped
                                        for r in run.filter_reports()), 10.0)
    assert conflicts(), 'no conflict reported'
    first = conflicts()[0]['received']
    during = [r for r in run.filter_reports() if first <= r['received'] < stopped]
    assert during and all(r['level'] == ERROR and r['fallback'] == 'conflict'
                          for r in during), [(r['fallback'], r['message']) for r in during]
    assert all('box#conflict' in r['message'] for r in during)
    received, _, _, v = command_arrays(run.commands)
    # Commands kept flowing (not a stop): at least a quarter of the 125 Hz on a loaded machine.
    assert np.sum((received > started) & (received < stopped)) > 0.25 * 2.0 / PERIOD
    rate_q, rate_v = _stamp_rates(run.commands)
    assert rate_q <= V_MAX * (1 + STAMP_TOLERANCE) and rate_v <= A_MAX * (1 + STAMP_TOLERANCE)
    flowing = int(np.sum((received > started) & (received < stopped)))
    print(f'\nsecond mocap source: first ERROR conflict {first - started:.2f} s after it '
          f'started, then {len(during)} reports all conflict; {flowing} commands in the '
          f'{stopped - started:.1f} s it published')
