"""A merged or wild ``/joint_command`` stream: ``robot_driver_sim``'s protective stop.

The live tests run the driver alone as a process (config/experiment.yaml, a private ROS
domain, localhost discovery) and play the command senders from the test's probe node
(:class:`node_harness.RosProbe`): one publisher streaming a smooth motion, a second one
joining with another trajectory, then leaving; a single publisher stepping 0.5 rad. What is
asserted is what a user of the robot sees: no step of the reported ``/joint_states`` beyond
what the URDF velocity limits allow in one ``/joint_states`` period, the refusal, and
``/diagnostics`` saying why. The first tests check the step rule itself, without ROS.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from cbf_safety.experiment.closed_loop import ExperimentConfig
from cbf_safety.experiment.parameters import START_POSITIONS
from cbf_safety.ros.nodes.robot_driver_sim import RESUME_QUIET_S, StreamCheck
from support.fault_helpers import diagnostics_of, stamp_s
from support.node_harness import NodeProcesses, RosProbe

ROBOT = ExperimentConfig().robot()
NAMES = list(ROBOT.joint_names)
V_MAX = np.array(ROBOT.velocity_limit)
Q0 = np.array(START_POSITIONS)
PERIOD_S = 1.0 / 125.0  # robot_driver_sim rate in config/experiment.yaml
DELAY_S = 0.1
SEND_PERIOD_S = 0.01  # the probe's command streams, 100 Hz
MAX_STEP_S = 0.02  # longest time one command of theirs moves over
OK, ERROR = 0, 2
DEEP = 10_000

RAMP_A = np.array([0.3, 0.0, -0.2, 0.0, 0.1, 0.0])  # rad/s, well inside the limits
RAMP_B = np.array([-0.2, 0.1, 0.0, 0.2, 0.0, 0.0])
OFFSET_B = np.array([0.0, 0.25, 0.0, 0.0, 0.0, 0.0])


# ----------------------------------------------------------------------- the step rule


def test_a_stream_within_the_limits_passes_with_jittered_stamps_and_pauses():
    """At 99 % of v_max, each step over the time since the previous stamp (at most 16 ms).

    Cycles up to 7 ms late, and pauses of 0.2 s: as the safety filter integrates.
    """
    check = StreamCheck(V_MAX, NAMES)
    rng = np.random.default_rng(1)
    t, q = 100.0, Q0.copy()
    for i in range(500):  # 4 s at 125 Hz
        stamp = 100.0 + i * PERIOD_S + rng.uniform(0.0, 0.007) + 0.2 * (i // 100)
        q = q + 0.99 * V_MAX * min(stamp - t, 2 * PERIOD_S)
        t = stamp
        assert check.reason(t, q) is None, i
        check.accept(t, q)


def test_a_stream_beyond_the_limits_is_refused():
    """1 % overspeed, a 0.5 rad step, a catch-up step after a pause, bad stamps."""
    check = StreamCheck(V_MAX, NAMES)
    check.accept(100.0, Q0)
    fast = Q0 + 1.01 * V_MAX * PERIOD_S
    assert 'rad/s allows' in check.reason(100.0 + PERIOD_S, fast)
    stepped = Q0 + np.array([0.5, 0, 0, 0, 0, 0])
    assert check.reason(100.01, stepped).startswith(f'{NAMES[0]} commanded 0.5000 rad from '
                                                    'the command accepted 0.0100 s before')
    # After 1 s without commands, the robot holding, one step is credited at most 20 ms.
    assert check.reason(101.0, Q0 + 0.019 * V_MAX) is None
    assert check.reason(101.0, Q0 + 0.021 * V_MAX) is not None
    for stamp in (100.0, 99.99):  # repeated, backwards
        assert 'not after the previous accepted' in check.reason(stamp, Q0)
    # The first command of a stream: within one period of where the robot stands.
    assert check.start_reason(Q0, Q0 + 0.99 * V_MAX * PERIOD_S, PERIOD_S, 'rest') is None
    assert 'from rest' in check.start_reason(Q0, Q0 + 1.01 * V_MAX * PERIOD_S, PERIOD_S,
                                             'rest')


# ----------------------------------------------------------------------- live


class Sender:
    """A command publisher of the probe node: a ramp from ``start`` at ``rate`` (rad/s).

    As the safety filter does, each command moves over the time since the previous one's
    stamp, at most MAX_STEP_S: a sender the probe's loaded thread delays does not catch up.
    """

    def __init__(self, probe: RosProbe, start: np.ndarray, rate: np.ndarray,
                 publisher: Any = None) -> None:
        self.probe = probe
        self.publisher = publisher or probe.node.create_publisher(JointState, '/joint_command',
                                                                  100)
        self.q = np.array(start, dtype=float)
        self.rate = np.array(rate, dtype=float)
        self.sent: list[tuple[float, np.ndarray]] = []  # (stamp s, q)

    def send(self) -> None:
        """Publish the next command, stamped now."""
        now = self.probe.node.get_clock().now()
        t = now.nanoseconds * 1e-9
        if self.sent:
            self.q = self.q + self.rate * min(t - self.sent[-1][0], MAX_STEP_S)
        msg = JointState(name=NAMES, position=self.q.tolist())
        msg.header.stamp = now.to_msg()
        self.publisher.publish(msg)
        self.sent.append((t, self.q.copy()))


def stream(probe: RosProbe, senders: list[Sender], seconds: float) -> None:
    """Every sender sends one command each SEND_PERIOD_S, for ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for sender in senders:
            sender.send()
        probe.spin_for(SEND_PERIOD_S)


def reported(states: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps (s), positions and velocities of the received /joint_states."""
    t = np.array([stamp_s(m) for _, m in states])
    return t, np.array([m.position for _, m in states]), np.array([m.velocity for _, m in states])


def largest_step(states: list) -> float:
    """Largest reported step between two /joint_states, in v_max × one period (≤ 1: within)."""
    t, q, _ = reported(states)
    ratio = np.max(np.abs(np.diff(q, axis=0)) / (V_MAX * PERIOD_S), axis=1)
    k = int(np.argmax(ratio))
    if ratio[k] > 1.0:  # say where
        print(f'step {ratio[k]:.3f} at {t[k + 1]:.6f} s: {q[max(k - 2, 0):k + 3]}, '
              f'stamps {t[max(k - 2, 0):k + 3]}')
    return float(ratio[k])


def start_driver(processes: NodeProcesses, probe: RosProbe) -> tuple[list, list]:
    """Start the driver; return the /joint_states and /diagnostics records once it reports."""
    states = probe.record('/joint_states', JointState, DEEP)
    diagnostics = probe.record('/diagnostics', DiagnosticArray, DEEP)
    processes.start('robot_driver_sim')
    assert probe.spin_until(lambda: states and diagnostics, 30.0), \
        processes.log('robot_driver_sim')
    return states, diagnostics


def driver_reports(diagnostics: list, since: float = -np.inf) -> list[dict]:
    """The driver's /diagnostics statuses received after monotonic time ``since``."""
    return [d for d in diagnostics_of(diagnostics, 'robot_driver_sim') if d['received'] > since]


def wait_for_subscription(probe: RosProbe, sender: Sender) -> None:
    """Wait until the driver's subscription matched the sender's publisher."""
    assert probe.spin_until(lambda: sender.publisher.get_subscription_count() > 0, 30.0)


def test_a_second_publisher_stops_the_robot_where_it_is_until_one_stream_starts_from_there(
        ros, capsys):
    """One stream is followed; a second one joining stops the robot; it resumes per the rule.

    (1) One publisher streams a smooth ramp: every command accepted, /joint_states follows it
    τ late, diagnostics OK. (2) A second publisher streams another trajectory: the driver
    stops within 0.5 s of that publisher's creation, holds the position it was at (exactly
    a command of the first stream) at zero velocity, ERROR diagnostics name the reason.
    (3) The second publisher is destroyed: the first stream, which moved on while refused,
    stays refused; once its sender restarts (a new publisher, as a restarted safety_filter)
    from the reported position, 1 s after the second one left, the driver takes its first
    command and follows it. No reported step beyond v_max × one period in all of it.
    """
    processes, probe = ros
    states, diagnostics = start_driver(processes, probe)
    a = Sender(probe, Q0, RAMP_A)
    wait_for_subscription(probe, a)

    # (1) one smooth stream
    stream(probe, [a], 1.5)
    probe.spin_for(0.3)
    report = driver_reports(diagnostics)[-1]
    assert report['level'] == OK and report['state'] == 'running', report
    assert report['refused_commands'] == '0' and report['protective_stops'] == '0', report
    assert len(a.sent) - int(report['accepted_commands']) <= 2, (len(a.sent), report)
    sent_t = np.array([t for t, _ in a.sent])
    sent_q = np.array([q for _, q in a.sent])
    t, q, _ = reported(states)
    lags = []
    for ti, qi in zip(t, q):
        match = np.flatnonzero(np.all(sent_q == qi, axis=1))
        if match.size:
            lags.append(ti - sent_t[match[0]])
    assert len(lags) > 100
    assert np.median(lags) == pytest.approx(DELAY_S, abs=0.01)
    assert largest_step(states) <= 1.0

    # (2) a second publisher, another trajectory
    b_created = time.monotonic()
    b_created_stamp = probe.node.get_clock().now().nanoseconds * 1e-9
    b = Sender(probe, a.q + OFFSET_B, RAMP_B)
    stream(probe, [a, b], 1.5)
    stopped = [d for d in driver_reports(diagnostics) if d['level'] == ERROR]
    assert stopped, driver_reports(diagnostics)[-3:]
    first = stopped[0]
    assert first['message'] == f'protective stop: {first["stop_reason"]}'
    assert ('2 publishers on /joint_command' in first['stop_reason']
            or 'rad/s allows' in first['stop_reason']), first
    assert first['state'] == 'protective_stop' and first['protective_stops'] == '1'
    stop_stamp = float(first['last_stop_stamp'])
    b_first_stamp = b.sent[0][0]
    assert stop_stamp - b_created_stamp < 0.5
    assert first['received'] - b_created < 1.0
    log = processes.log('robot_driver_sim')
    assert '[ERROR]' in log and f'protective stop: {first["stop_reason"]}' in log, log
    t, q, v = reported(states)
    held = q[-1]
    after = t > stop_stamp + 0.02
    assert after.sum() > 100
    assert np.all(q[after] == held) and np.all(v[after] == 0.0)
    assert np.any(np.all(sent_q == held, axis=1))  # a command of the first stream, held
    last = driver_reports(diagnostics)[-1]
    assert last['level'] == ERROR and int(last['refused_commands']) > 100, last
    assert last['command_publishers'] == '2', last
    assert largest_step(states) <= 1.0

    # (3) the second publisher leaves; the first stream (moved on) stays refused ...
    probe.node.destroy_publisher(b.publisher)
    destroyed = time.monotonic()
    stream(probe, [a], RESUME_QUIET_S + 0.5)
    after = driver_reports(diagnostics, destroyed)
    assert after and all(d['level'] == ERROR for d in after), after[-1:]
    assert after[-1]['command_publishers'] == '1'
    assert 'starting from the held position' in after[-1]['resume_needs'], after[-1]
    # ... until the sender restarts (a new publisher) and streams from the reported position
    held_now = reported(states)[1][-1]
    assert np.all(held_now == held)
    probe.node.destroy_publisher(a.publisher)
    a2 = Sender(probe, held_now, RAMP_A)
    wait_for_subscription(probe, a2)
    resync = time.monotonic()
    stream(probe, [a2], 1.0)
    probe.spin_for(0.3)
    resumed = driver_reports(diagnostics, resync)
    assert resumed[-1]['level'] == OK and resumed[-1]['state'] == 'running', (
        resumed[-1]['resume_needs'], processes.log('robot_driver_sim')[-3000:])
    assert resumed[-1]['protective_stops'] == '1'
    resumed_at = next(d['received'] for d in resumed if d['level'] == OK)
    t, q, v = reported(states)
    took = np.flatnonzero(np.all(q == a2.sent[0][1], axis=1))
    assert took.size, 'the restarted stream\'s first command never took effect'
    moving = (t > a2.sent[0][0] + DELAY_S + 0.05) & (t < a2.sent[-1][0] + DELAY_S)
    assert moving.sum() > 50
    a2_q = np.array([q for _, q in a2.sent])
    followed = [np.any(np.all(a2_q == qi, axis=1)) for qi in q[moving]]
    assert np.mean(followed) > 0.95  # reporting the new stream's commands, held τ
    assert q[moving][-1, 0] - q[moving][0, 0] > 0.5 * RAMP_A[0] * (t[moving][-1] - t[moving][0])
    step = largest_step(states)
    assert step <= 1.0, step
    with capsys.disabled():
        print(f'\nsecond publisher: stop {1e3 * (stop_stamp - b_first_stamp):.1f} ms after its '
              f'first command ({1e3 * (stop_stamp - b_created_stamp):.1f} ms after its '
              f'creation; {first["stop_reason"]!r}), ERROR diagnostics '
              f'{1e3 * (first["received"] - b_created):.0f} ms after; resumed at the restarted '
              f'sender\'s first command ({1e3 * (resumed_at - resync):.0f} ms to the OK report), '
              f'{resumed_at - destroyed:.2f} s after the second one left; largest reported step '
              f'{step:.3f} of v_max × {1e3 * PERIOD_S:g} ms')


def test_a_step_of_half_a_radian_from_one_publisher_is_refused_with_a_protective_stop(
        ros, capsys):
    """A single publisher jumping 0.5 rad on joint 1: refused, the robot holds, ERROR says why."""
    processes, probe = ros
    states, diagnostics = start_driver(processes, probe)
    a = Sender(probe, Q0, RAMP_A)
    wait_for_subscription(probe, a)
    stream(probe, [a], 1.0)
    before = len(a.sent)
    a.q = a.q + np.array([0.5, 0, 0, 0, 0, 0])
    stream(probe, [a], 1.0)
    probe.spin_for(0.3)

    report = driver_reports(diagnostics)[-1]
    assert report['level'] == ERROR and report['state'] == 'protective_stop', report
    assert report['stop_reason'].startswith(f'{NAMES[0]} commanded 0.5'), report
    assert 'rad/s allows' in report['stop_reason']
    assert report['protective_stops'] == '1'
    refused = int(report['refused_commands'])
    assert int(report['accepted_commands']) <= before
    assert len(a.sent) - before - refused <= 2, (len(a.sent) - before, report)
    log = processes.log('robot_driver_sim')
    errors = [line for line in log.splitlines() if line.startswith('[ERROR]')]
    assert len(errors) == 1, log
    assert f'[robot_driver_sim]: protective stop: {NAMES[0]} commanded 0.5' in errors[0], log
    t, q, v = reported(states)
    sent_q = np.array([q for _, q in a.sent])
    assert q[:, 0].max() < sent_q[before:, 0].min() - 0.4  # the robot never went there
    stop_stamp = float(report['last_stop_stamp'])
    after = t > stop_stamp + 0.02
    assert after.sum() > 100
    assert np.all(q[after] == q[-1]) and np.all(v[after] == 0.0)
    step = largest_step(states)
    assert step <= 1.0, step
    with capsys.disabled():
        print(f'\n0.5 rad step: stop {1e3 * (stop_stamp - a.sent[before][0]):.1f} ms after the '
              f'stepped command; largest reported step {step:.3f} of v_max × '
              f'{1e3 * PERIOD_S:g} ms')
