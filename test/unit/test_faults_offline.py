"""The fault classes of the safety-faults issue, injected into the offline loop's timeline.

The offline loop runs the same per-cycle supervisor as the ``safety_filter`` node, so each
fault's outcome here is the deployed one (test_faults_live.py checks each once over DDS).
Deterministic and fast: synthetic recordings from :mod:`fault_scenarios`, the experiment's
default configuration. Clearance is sphere to sphere, no margin, of the robot as it was (the
delayed, measured joint positions) against the true obstacle.

Measured with the code before the supervisor (the numbers the README's fault table gives):
a lunge at 4-10 m/s reached the flange (-9.4 / -3.9 mm, 17-31 cycles in contact) because the
tracker rejected every sample of a fast mover; a spoof stream first on the topic hid the
real box, which walked into the arm (-129 mm, 146 cycles).
"""

from __future__ import annotations

import numpy as np
import pytest

from support import fault_scenarios as scenarios
from cbf_safety.core.supervisor import STATUS_CODES
from cbf_safety.experiment.closed_loop import ExperimentConfig, LoopFaults, run_closed_loop

CONFIG = ExperimentConfig()
ROBOT = CONFIG.robot()
RADII = np.array([p.radius for p in ROBOT.control_points]) + CONFIG.filter.obstacle_radius
PERIOD = CONFIG.filter.period_s
V_MAX = float(CONFIG.filter.max_joint_velocity)
A_MAX = float(CONFIG.filter.max_joint_acceleration)
UNCERTAIN, CONFLICT = STATUS_CODES['uncertain'], STATUS_CODES['conflict']
OPTIMAL, STALE = STATUS_CODES['optimal'], STATUS_CODES['stale']


def _seconds(log) -> np.ndarray:
    return log.t - log.t[0]


@pytest.mark.parametrize('speed', [2.0, 5.0, 10.0])
def test_a_lunge_faster_than_max_speed_is_re_acquired_and_kept_clear_of(speed):
    """A hand at 2, 5, 10 m/s toward the moving flange (max_speed is 3 m/s): the tracker
    re-acquires it within a few samples, the filter brakes while its motion is unknown
    (never 'optimal' then), and the arm keeps clear of it. Before: contact at >= 4 m/s."""
    log = run_closed_loop(CONFIG, *scenarios.lunge(speed), obstacle_name='box')
    distance = log.distance_actual.min(axis=1)
    assert distance.min() > 0.0, distance.min()
    seconds = _seconds(log)
    lunge = (seconds > 2.0) & (seconds < 2.5)
    if speed > CONFIG.tracker.max_speed:
        uncertain = np.flatnonzero(lunge & (log.status == UNCERTAIN))
        assert 0 < uncertain.size <= 14  # 8 ms cycles: re-acquired and confirmed in 0.11 s
        assert log.rejected_samples.get('jump', 0) <= 4
    assert np.any(log.status[seconds > 3.0] == OPTIMAL)  # back to work once it stands


def test_an_obstacle_reappearing_from_an_occlusion_is_re_acquired_and_kept_clear_of():
    """Occluded 1 s, it reappears 1 m away walking at 2 m/s toward the flange: stale brake,
    then uncertain for a few cycles (a new track without a velocity yet), then the QP;
    no contact."""
    log = run_closed_loop(CONFIG, *scenarios.reappearance(), obstacle_name='box')
    assert log.distance_actual.min() > 0.0
    seconds = _seconds(log)
    assert np.all(log.status[(seconds > 1.8) & (seconds < 2.5)] == STALE)
    after = (seconds >= 2.5) & (seconds < 2.6)
    assert np.any(log.status[after] == UNCERTAIN)
    assert np.any(log.status[(seconds > 2.6) & (seconds < 3.0)] != UNCERTAIN)


@pytest.mark.parametrize('spoof_first', [True, False])
def test_two_sources_on_one_topic_are_a_conflict_and_both_are_kept_clear_of(spoof_first):
    """A spoof stream and the real box on one topic: whichever came first, the filter
    reports a conflict while both publish and keeps clear of both. Before: with the spoof
    first, the tracker followed it and the real box walked into the arm (-129 mm)."""
    recording, truth = scenarios.two_sources(spoof_first=spoof_first)
    log = run_closed_loop(CONFIG, *recording, obstacle_name='box')
    clearance = scenarios.clearance(log, *truth, RADII)
    assert clearance.min() > 0.0, clearance.min()
    seconds = _seconds(log)
    both = (seconds > 1.2) & (seconds < 5.9)
    assert np.mean(log.status[both] == CONFLICT) > 0.95


def test_a_restarted_robot_elsewhere_gets_no_command_step_beyond_the_velocity_bound():
    """Joint states lost 2.0-3.0 s; meanwhile the robot is re-homed 0.45 rad away. On
    resume the chain starts from the robot: no command lies farther from the measured
    position than q̇_max (Δt + τ). Before: the first command was 0.4-0.5 rad away."""
    offset = (0.45, -0.3, 0.2, 0.0, 0.1, -0.4)
    faults = LoopFaults(joint_state_gaps=((2.0, 3.0),), robot_restarts=((2.5, offset),))
    log = run_closed_loop(CONFIG, *scenarios.parked_far(), obstacle_name='box', faults=faults)
    seconds = _seconds(log)
    assert log.reanchored >= 1
    assert np.all(log.status[(seconds > 2.3) & (seconds < 3.0)] == STALE)
    # Against the robot as measured, wherever the measurement reached the filter.
    seen = (seconds < 2.0) | (seconds >= 3.0)
    bound = V_MAX * (PERIOD + CONFIG.delay_s) + 1e-9
    step = np.abs(log.q_cmd - log.q_actual).max(axis=1)[seen]
    assert step.max() <= bound, (step.max(), bound)
    assert np.abs(log.v_cmd[seconds > 3.5]).max() > 0.1  # the task resumed


def test_a_second_command_publisher_brakes_the_robot_to_rest_until_it_is_gone():
    """Another publisher on the command topic 2.0-3.0 s: 'conflict' every cycle, at rest
    within q̇_max/q̈_max, then the task resumes."""
    faults = LoopFaults(command_publishers=((2.0, 3.0, 2),))
    log = run_closed_loop(CONFIG, *scenarios.parked_far(), obstacle_name='box', faults=faults)
    seconds = _seconds(log)
    window = (seconds >= 2.0) & (seconds < 3.0)
    assert np.all(log.status[window] == CONFLICT)
    assert np.abs(log.v_cmd[window & (seconds > 2.0 + V_MAX / A_MAX + PERIOD)]).max() == 0.0
    assert np.abs(log.v_cmd[seconds > 3.5]).max() > 0.1


def test_jittered_cycles_keep_every_stamp_velocity_within_the_limit():
    """Cycles 1-65 ms apart: the velocity and acceleration a driver computes from two
    consecutive commands' stamps stay within the limits (before: 2.43 rad/s for 2)."""
    rng = np.random.default_rng(7)
    gaps = rng.choice([0.001, 0.006, 0.008, 0.008, 0.008, 0.010, 0.03, 0.065], size=700)
    faults = LoopFaults(cycle_times_s=tuple(np.cumsum(gaps)))
    log = run_closed_loop(CONFIG, *scenarios.parked_far(), obstacle_name='box', faults=faults)
    dt = np.diff(log.t)[:, None]
    assert np.abs(log.v_cmd).max() > 0.2
    assert np.abs(np.diff(log.q_cmd, axis=0) / dt).max() <= V_MAX * (1 + 1e-9)
    assert np.abs(np.diff(log.v_cmd, axis=0) / dt).max() <= A_MAX * (1 + 1e-9)


@pytest.mark.parametrize('speed', [3.0, 8.0])
def test_a_pursuer_beyond_escape_meets_an_arm_that_brakes_or_retreats(speed):
    """A body crossing the flange's place at 3 and 8 m/s, on through the line (a fall). At
    3 m/s the arm gets out of the way; at 8 m/s no arm at these limits can, and the filter
    brakes (the motion is unconfirmed for the first 0.1 s) and then escapes: in contact the
    arm's own speed toward the body stays below the task's 0.25 m/s, as ISO/TS 15066 asks
    of a contact that cannot be avoided (protective stop: at least slow)."""
    log = run_closed_loop(CONFIG, *scenarios.pursuit(speed), obstacle_name='box')
    distance = log.distance_actual.min(axis=1)
    if speed <= 3.0:
        assert distance.min() > 0.0
        return
    contact = np.flatnonzero(distance < 0.0)
    assert contact.size > 0  # not avoidable: the test would be wrong otherwise
    for i in contact:
        k = int(np.argmin(log.distance_actual[i]))
        now, before = ROBOT.positions(log.q_actual[i])[0][k], \
            ROBOT.positions(log.q_actual[i - 1])[0][k]
        body = log.obstacle_recorded[i]
        toward = (np.linalg.norm(before - body) - np.linalg.norm(now - body)) / PERIOD
        assert toward < CONFIG.task.speed, (i, toward)
