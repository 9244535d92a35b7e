"""SSM's protective stop in the per-cycle supervisor (rule 6): the safety layer brakes itself.

The speed scale is a speed override the task obeys; the stop must not depend on it. These
tests feed a nominal that ignores the override (full acceleration along the line) and check
that the supervisor brakes once a person is within the protective separation distance of a
robot at rest, or once the person estimate or the measured joint state is not fresh.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cbf_safety.core.arm_safety_filter import ArmSafetyFilter
from cbf_safety.core.obstacle_states import ObstacleStates
from cbf_safety.core.separation_monitor import SeparationMonitor, protective_separation
from cbf_safety.core.simulated_robot import DelayLineRobot
from cbf_safety.core.supervisor import CycleSupervisor, SupervisorConfig, replay_journal
from cbf_safety.experiment.closed_loop import ExperimentConfig
import test_supervisor

EXPERIMENT = ExperimentConfig(method='ssm')
PERIOD = EXPERIMENT.filter.period_s
DELAY = EXPERIMENT.delay_s
A_MAX = float(EXPERIMENT.filter.max_joint_acceleration)
U_TOWARD_END = np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0])  # 3 m/s² along the line, +y
FAR = np.array([-1.5, 0.0, 0.5])

# Fixtures: the experiment's arm, and its joints with the flange on line_start, pointing down.
robot, q0 = test_supervisor.robot, test_supervisor.q0


def _supervisor(robot, q0, journal=None, monitor=True) -> CycleSupervisor:
    """SSM's supervisor (no obstacle rows), and ``sup.arm`` the robot its commands reach."""
    safety = ArmSafetyFilter(robot, EXPERIMENT.filter, q0)
    separation = (SeparationMonitor.for_robot(EXPERIMENT.ssm_config(), robot)
                  if monitor else None)
    sup = CycleSupervisor(safety, SupervisorConfig(delay_s=DELAY, obstacle_rows=False),
                          journal, separation=separation)
    sup.arm = DelayLineRobot(DELAY, q0, max_rate_hz=2000.0)
    return sup


def _person(stamp: float, position) -> ObstacleStates:
    return ObstacleStates(stamp, ['hand'], np.asarray(position, dtype=float).reshape(1, 3),
                          np.zeros((1, 3)), np.zeros((1, 3)))


def _cycle(sup: CycleSupervisor, t: float, person=FAR, person_stamp=None,
           measured_stamp=None, velocities=True):
    """One cycle: the robot measured (with velocities), the persons now, the plan at t + τ,
    the nominal pushing along the line whatever the speed scale says."""
    q, v = sup.arm.state(t)
    sup.on_measured(t if measured_stamp is None else measured_stamp, q,
                    v if velocities else None)
    sup.on_persons(_person(t if person_stamp is None else person_stamp, person))
    sup.on_plan(t + DELAY, sup.filter.q.copy(), sup.filter.v.copy())
    sup.on_nominal(t + DELAY, U_TOWARD_END)
    sup.on_obstacles(_person(t + DELAY, person))
    scale = sup.speed_scale(t)
    decision = sup.cycle(t)
    sup.arm.command(t, decision.command.q, decision.command.v)
    return decision, scale


def _moving(sup: CycleSupervisor, cycles: int = 40) -> float:
    """Run the arm up to speed with nobody near; return the time of the next cycle."""
    for i in range(1, cycles + 1):
        decision, scale = _cycle(sup, i * PERIOD)
        assert decision.status == 'optimal' and scale == 1.0
    assert np.abs(sup.filter.v).max() > 0.2
    return (cycles + 1) * PERIOD


def _flange(sup: CycleSupervisor, t: float) -> np.ndarray:
    return sup.filter.robot.positions(sup.arm.state(t)[0])[1]


def test_a_person_within_the_stopping_distance_brakes_the_arm_to_rest(robot, q0):
    """A hand 0.3 m from the flange (S_p at rest is 0.62 m): every cycle brakes at the
    joint limits until the arm is at rest, though the task keeps pushing; without the rule
    the same cycles go on at task speed."""
    config = EXPERIMENT.ssm_config()
    assert protective_separation(config, 0.0, 0.3) > 0.3 + 0.1  # within it, at rest too
    for monitor in (True, False):
        sup = _supervisor(robot, q0, monitor=monitor)
        t = _moving(sup)
        hand = _flange(sup, t) + np.array([0.3, 0.0, 0.0])
        speeds = [np.abs(sup.filter.v)]
        statuses = set()
        for i in range(60):  # 0.48 s: longer than the stop from full speed (0.25 s)
            decision, scale = _cycle(sup, t + i * PERIOD, hand)
            statuses.add(decision.status)
            speeds.append(np.abs(decision.command.v))
        if monitor:
            assert statuses == {'protective_stop'}
            assert decision.reason.startswith('SSM: a person within the protective')
            assert scale == 0.0
            for before, after in zip(speeds, speeds[1:]):  # the strongest stop, each joint
                assert np.all(after <= np.maximum(before - A_MAX * PERIOD, 0.0) + 1e-9)
            assert speeds[-1].max() == 0.0
        else:
            assert statuses == {'optimal'}
            assert speeds[-1].max() > 0.2


@pytest.mark.parametrize('fault, reason', [
    ('old person', 'SSM: person estimate 0.300 s old'),
    ('future person', 'SSM: person estimate stamped 0.200 s in the future'),
    ('old joint state', 'SSM: measured joint state 0.300 s old')])
def test_no_fresh_separation_is_a_protective_stop(robot, q0, fault, reason):
    """SSM cannot measure S without a fresh person estimate and joint state: it stops."""
    sup = _supervisor(robot, q0)
    t = _moving(sup)
    decision, scale = _cycle(
        sup, t, person_stamp={'old person': t - 0.3, 'future person': t + 0.2}.get(fault),
        measured_stamp=t - 0.3 if fault == 'old joint state' else None)
    assert decision.status == 'protective_stop' and scale == 0.0
    assert decision.reason.startswith(reason), decision.reason


def _slowing_hand(sup: CycleSupervisor, t: float) -> np.ndarray:
    """A hand ahead of the flange (where it heads) with 0 < s < 1 there: S_p at rest < S <
    S_p at the arm's speed."""
    q, v = sup.arm.state(t)
    snap = sup.filter.robot.snapshot(q, v)
    direction = snap.task_jacobian[:3] @ v
    direction /= np.linalg.norm(direction)
    flange = _flange(sup, t)
    radius = [EXPERIMENT.filter.obstacle_radius]

    def scale_at(d: float) -> float:
        return sup.separation.scale(snap.positions, snap.point_velocities(),
                                    [flange + d * direction], radius)

    band = [d for d in np.arange(0.5, 2.0, 0.01) if 0.0 < scale_at(d) < 1.0]
    assert band and band[-1] - band[0] > 0.05  # slowing down over more than 5 cm
    return flange + band[len(band) // 2] * direction


def test_a_person_at_a_middle_distance_slows_the_override_without_a_stop(robot, q0):
    """Between S_p at rest and S_p at the arm's speed: 0 < s < 1 and the QP still runs."""
    sup = _supervisor(robot, q0)
    t = _moving(sup, 60)
    decision, scale = _cycle(sup, t, _slowing_hand(sup, t))
    assert decision.status == 'optimal'
    assert 0.0 < scale < 1.0


def test_the_journal_replays_the_protective_stops_exactly(robot, q0, tmp_path):
    """Persons and measured velocities are journaled: a fresh supervisor decides the same."""
    path = tmp_path / 'inputs.jsonl'
    with path.open('w') as out:
        sup = _supervisor(robot, q0, lambda r: out.write(json.dumps(r) + '\n'))
        t = _moving(sup)
        hand = _flange(sup, t) + np.array([0.3, 0.0, 0.0])
        live = [_cycle(sup, t + i * PERIOD, hand)[0] for i in range(20)]
    records = [json.loads(line) for line in path.read_text().splitlines()]
    assert {r['kind'] for r in records} >= {'persons', 'measured'}
    replayed = replay_journal(records, _supervisor(robot, q0))
    assert len(replayed) == 40 + 20
    assert [d.status for d in replayed[40:]] == ['protective_stop'] * 20
    for a, b in zip(live, replayed[40:]):
        assert a.reason == b.reason
        np.testing.assert_array_equal(a.command.q, b.command.q)


def test_a_position_only_joint_state_is_differenced_not_taken_for_a_robot_at_rest(robot, q0):
    """A driver without velocities: SSM's speed is the measurements' difference (a robot at
    rest would leave the hand's S_p short by S_r + S_s); one measurement alone: a stop."""
    sup = _supervisor(robot, q0)
    t = _moving(sup, 60)
    hand = _slowing_hand(sup, t)
    q = sup.arm.state(t)[0]
    with_velocities = _cycle(sup, t, hand)[1]
    assert 0.0 < with_velocities < 1.0
    at_rest = sup.separation.scale(sup.filter.robot.snapshot(q, 0 * q).positions,
                                   np.zeros((len(robot.control_points), 3)), [hand],
                                   [EXPERIMENT.filter.obstacle_radius])
    assert at_rest == 1.0  # what zeros for velocities would say
    decision, positions_only = _cycle(sup, t + PERIOD, hand, velocities=False)
    assert decision.status == 'optimal'
    snap = sup.filter.robot.snapshot(*sup.arm.state(t + PERIOD))  # the true velocities
    truth = sup.separation.scale(snap.positions, snap.point_velocities(), [hand],
                                 [EXPERIMENT.filter.obstacle_radius])
    assert 0.0 < positions_only == pytest.approx(truth, rel=0.05)

    fresh = _supervisor(robot, q0)
    decision, scale = _cycle(fresh, PERIOD, velocities=False)
    assert decision.status == 'protective_stop' and scale == 0.0
    assert decision.reason == 'SSM: no measured joint velocities yet'
