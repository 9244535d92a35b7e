"""The per-cycle supervisor: stale inputs, unconfirmed and conflicting obstacles, a second
command publisher, re-anchoring to the robot, jittered cycles, and the journal's exact replay.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cbf_safety.core.arm_safety_filter import ArmSafetyFilter
from cbf_safety.core.inverse_kinematics import solve_pose
from cbf_safety.core.obstacle_states import CONFLICT, UNCONFIRMED, ObstacleStates, point_name
from cbf_safety.core.simulated_robot import DelayLineRobot
from cbf_safety.core.supervisor import (STATUSES, CycleSupervisor, DecisionSummary,
                                        SupervisorConfig, replay_journal)
from cbf_safety.experiment.closed_loop import FLANGE_DOWN, ExperimentConfig

EXPERIMENT = ExperimentConfig()
PERIOD = EXPERIMENT.filter.period_s
DELAY = EXPERIMENT.delay_s
V_MAX = float(EXPERIMENT.filter.max_joint_velocity)
A_MAX = float(EXPERIMENT.filter.max_joint_acceleration)
FAR = np.array([[-1.5, 0.0, 0.5]])
U_TOWARD_END = np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0])  # 3 m/s² along the line, +y


@pytest.fixture(scope='module')
def robot():
    """The experiment's arm with its control points."""
    return EXPERIMENT.robot()


@pytest.fixture(scope='module')
def q0(robot) -> np.ndarray:
    """Flange on line_start, pointing down."""
    return solve_pose(robot, EXPERIMENT.task.line_start, FLANGE_DOWN,
                      np.array(EXPERIMENT.start_guess))


def _supervisor(robot, q0, journal=None) -> CycleSupervisor:
    """A supervisor, and (``sup.arm``) the simulated robot its commands reach τ later."""
    safety = ArmSafetyFilter(robot, EXPERIMENT.filter, q0)
    sup = CycleSupervisor(safety, SupervisorConfig(delay_s=DELAY), journal)
    sup.arm = DelayLineRobot(DELAY, q0, max_rate_hz=2000.0)
    return sup


def _obstacles(stamp: float, names=('box',), positions=FAR) -> ObstacleStates:
    k = len(names)
    return ObstacleStates(stamp, list(names), np.asarray(positions, dtype=float).reshape(k, 3),
                          np.zeros((k, 3)), np.zeros((k, 3)))


def _feed(sup: CycleSupervisor, t: float, q, v, obstacles: ObstacleStates | None = None,
          u=U_TOWARD_END) -> None:
    """Fresh inputs for cycle t, as the pipeline would give them (all refer to t + τ)."""
    sup.on_measured(t, q)
    sup.on_plan(t + DELAY, q, v)
    sup.on_nominal(t + DELAY, u)
    sup.on_obstacles(obstacles if obstacles is not None else _obstacles(t + DELAY))


def _run(sup: CycleSupervisor, times, obstacles_at=None):
    """Cycle at ``times``: the robot (``sup.arm``) measured, the plan its state at t + τ
    (the chain: an exact prediction), each command sent to the robot."""
    decisions = []
    for t in times:
        obstacles = obstacles_at(t) if obstacles_at is not None else None
        sup.on_measured(t, sup.arm.state(t)[0])
        sup.on_plan(t + DELAY, sup.filter.q.copy(), sup.filter.v.copy())
        sup.on_nominal(t + DELAY, U_TOWARD_END)
        sup.on_obstacles(obstacles if obstacles is not None else _obstacles(t + DELAY))
        decision = sup.cycle(t)
        if decision is not None and decision.command is not None:
            sup.arm.command(t, decision.command.q, decision.command.v)
        decisions.append(decision)
    return decisions


def test_waiting_until_the_first_plan_then_optimal_with_fresh_inputs(robot, q0):
    """No command before a joint state; fresh inputs far from the robot: the QP's optimum."""
    sup = _supervisor(robot, q0)
    waiting = sup.cycle(0.0)
    assert waiting.status == 'waiting' and waiting.command is None
    decisions = _run(sup, PERIOD * np.arange(1, 20))
    assert all(d.status == 'optimal' for d in decisions)
    assert np.abs(decisions[-1].command.v).max() > 0.1  # it moves toward the line's end


@pytest.mark.parametrize('stale_input', ['plan', 'nominal', 'obstacles', 'future'])
def test_an_old_or_future_input_brakes_and_says_which(robot, q0, stale_input):
    """Any input older than obstacle_timeout at t + τ, or from the future: brake, say why."""
    sup = _supervisor(robot, q0)
    _run(sup, PERIOD * np.arange(1, 40))
    assert np.abs(sup.filter.v).max() > 0.05
    t = 40 * PERIOD
    q, v = sup.filter.q.copy(), sup.filter.v.copy()
    old = t + DELAY - 0.3
    sup.on_measured(t, q)
    sup.on_plan(old if stale_input == 'plan' else t + DELAY, q, v)
    sup.on_nominal(old if stale_input == 'nominal' else t + DELAY, U_TOWARD_END)
    stamp = {'obstacles': old, 'future': t + DELAY + 0.2}.get(stale_input, t + DELAY)
    sup.on_obstacles(_obstacles(stamp))
    decision = sup.cycle(t)
    assert decision.status == 'stale'
    expected = {'plan': 'joint state 0.300 s old', 'nominal': 'nominal acceleration 0.300 s',
                'obstacles': 'obstacle estimate 0.300 s old',
                'future': 'obstacle estimate stamped 0.200 s in the future'}[stale_input]
    assert decision.reason.startswith(expected), decision.reason
    speed_before = np.abs(v)
    assert np.all(np.abs(decision.command.v) <= np.maximum(speed_before - A_MAX * PERIOD, 0)
                  + 1e-12)


@pytest.mark.parametrize('skew_s, expected', [
    (-0.3, 'obstacle estimate 0.300 s old'),
    (0.2, 'obstacle estimate stamped 0.200 s in the future'),
    (-0.05, None), (0.04, None)])
def test_a_fresh_prediction_of_an_old_or_future_estimate_is_not_fresh(
        robot, q0, skew_s, expected):
    """The predictor stamps its prediction now + τ whatever the estimate's stamp: the stamp
    of the measurement behind it (``measured_s``) is judged against t, so a steady stream of
    estimates 0.3 s old (a lagging upstream, a mocap host's clock behind) or 0.2 s ahead (a
    clock ahead) brakes, while 50 ms behind or 40 ms ahead stays optimal."""
    sup = _supervisor(robot, q0)
    _run(sup, PERIOD * np.arange(1, 40))
    t = 40 * PERIOD
    q, v = sup.filter.q.copy(), sup.filter.v.copy()
    sup.on_measured(t, q)
    sup.on_plan(t + DELAY, q, v)
    sup.on_nominal(t + DELAY, U_TOWARD_END)
    fresh = _obstacles(t + DELAY)
    sup.on_obstacles(ObstacleStates(fresh.stamp_s, fresh.names, fresh.positions,
                                    fresh.velocities, fresh.accelerations, t + skew_s))
    decision = sup.cycle(t)
    if expected is None:
        assert decision.status == 'optimal', decision.reason
    else:
        assert decision.status == 'stale' and decision.reason.startswith(expected), \
            decision.reason


def test_an_unconfirmed_point_brakes_even_far_away(robot, q0):
    """A point whose motion nobody knows is never 'optimal at task speed': brake, name it."""
    sup = _supervisor(robot, q0)
    _run(sup, PERIOD * np.arange(1, 40))
    speed = np.abs(sup.filter.v).max()
    names = ('box', point_name('box', UNCONFIRMED))
    decisions = _run(sup, PERIOD * np.arange(40, 80), lambda t: _obstacles(
        t + DELAY, names, np.vstack([FAR, FAR + 0.5])))
    assert all(d.status == 'uncertain' for d in decisions)
    assert decisions[0].reason == 'box#unconfirmed: position known, motion not confirmed'
    assert np.abs(decisions[0].command.v).max() < speed  # braking from the first cycle
    assert np.all(decisions[-1].command.v == 0.0)  # at rest after 0.32 s (0.25 s needed)
    assert decisions[0].obstacles.count == 2  # both points reported (markers)


def test_a_conflicting_source_is_an_error_and_every_plausible_position_is_kept_clear(
        robot, q0):
    """Two streams: 'conflict' (ERROR) every cycle, and the QP keeps clear of both points:
    the one on the flange's way holds the flange back, whichever stream is the true one."""
    flange = robot.snapshot(q0, np.zeros(robot.n)).task_position
    ahead = flange + np.array([0.0, 0.25, 0.0])  # on the line, in the flange's way
    names = ('box', point_name('box', CONFLICT))
    sup = _supervisor(robot, q0)
    decisions = _run(sup, PERIOD * np.arange(1, 250), lambda t: _obstacles(
        t + DELAY, names, np.vstack([FAR, ahead])))
    assert {d.status for d in decisions} == {'conflict'}
    assert decisions[0].reason.startswith('box#conflict: conflicting sources, kept clear of '
                                          'all 2 points (optimal')
    final = robot.snapshot(sup.filter.q, np.zeros(robot.n))
    radii = (np.array([p.radius for p in robot.control_points])
             + EXPERIMENT.filter.obstacle_radius)
    assert np.min(np.linalg.norm(final.positions - ahead, axis=1) - radii) > 0.0
    summary = DecisionSummary()
    summary.add(decisions[-1])
    assert summary.worst == 'conflict'


def test_a_second_command_publisher_brakes_and_is_an_error(robot, q0):
    """Another node on /joint_command: brake, 'conflict' (ERROR); alone again: the QP."""
    sup = _supervisor(robot, q0)
    _run(sup, PERIOD * np.arange(1, 40))
    sup.on_command_publishers(2)
    braking = _run(sup, PERIOD * np.arange(40, 45))
    assert {d.status for d in braking} == {'conflict'}
    assert braking[0].reason == '2 publishers on the command topic'
    summary = DecisionSummary()
    for d in braking:
        summary.add(d)
    assert summary.worst == 'conflict' and summary.counts == {'conflict': 5}
    sup.on_command_publishers(1)
    assert _run(sup, [45 * PERIOD])[0].status == 'optimal'


def test_a_restarted_robot_elsewhere_re_anchors_the_chain_without_a_step(robot, q0):
    """Joint states lost, then back from a re-homed robot 0.45 rad away: the first command
    after the restart lies within q̇_max (Δt + τ) of the measured position, never a jump."""
    sup = _supervisor(robot, q0)
    _run(sup, PERIOD * np.arange(1, 40))
    t_lost = 40 * PERIOD
    # Joint states stop: obstacles and nominal keep coming.
    for i in range(40, 120):
        t = i * PERIOD
        sup.on_nominal(t + DELAY, U_TOWARD_END)
        sup.on_obstacles(_obstacles(t + DELAY))
        decision = sup.cycle(t)
        if t - t_lost > 0.25:
            assert decision.status == 'stale' and decision.reason.startswith('joint state')
    assert np.all(sup.filter.v == 0.0)
    q_new = q0 + np.array([0.45, -0.3, 0.2, 0.0, 0.1, -0.4])
    sup.arm = DelayLineRobot(DELAY, q_new, max_rate_hz=2000.0)  # restarted, re-homed
    for i in range(120, 220):
        t = i * PERIOD
        measured = sup.arm.state(t)[0]
        decision = _run(sup, [t])[0]
        bound = V_MAX * (PERIOD + DELAY)
        step = np.abs(decision.command.q - measured).max()
        assert step <= bound + 1e-9, (i, step)
        if i == 120:
            assert decision.reanchored and decision.status == 'optimal'
    assert np.abs(sup.filter.v).max() > 0.1  # and it carries on from there


def test_a_chain_that_drifts_from_the_measured_robot_is_re_anchored(robot, q0):
    """A controller that did not follow (here: held still) leaves the chain farther than the
    velocity bound from the measurement: the chain restarts at the robot, at rest."""
    sup = _supervisor(robot, q0)
    held = q0.copy()
    reanchored = []
    for i in range(1, 200):
        t = i * PERIOD
        sup.on_measured(t, held)
        sup.on_plan(t + DELAY, sup.filter.q.copy(), sup.filter.v.copy())
        sup.on_nominal(t + DELAY, U_TOWARD_END)
        sup.on_obstacles(_obstacles(t + DELAY))
        decision = sup.cycle(t)
        reanchored.append(decision.reanchored)
        bound = V_MAX * (PERIOD + DELAY) + sup.config.reanchor_tolerance_rad
        assert np.abs(decision.command.q - held).max() <= bound + 1e-9
    assert any(reanchored)


def test_jittered_cycles_keep_stamp_velocities_and_accelerations_within_the_limits(robot, q0):
    """Cycles 1-65 ms apart (a loaded machine): what a driver computes from consecutive
    commands' stamps, Δq/Δt and Δv/Δt, stays within q̇_max and q̈_max."""
    rng = np.random.default_rng(3)
    gaps = rng.choice([0.001, 0.004, 0.008, 0.008, 0.008, 0.012, 0.03, 0.065], size=600)
    times = 0.01 + np.cumsum(gaps)
    sup = _supervisor(robot, q0)
    decisions = _run(sup, times)
    stamps = np.array([d.stamp_s for d in decisions])
    q = np.array([d.command.q for d in decisions])
    v = np.array([d.command.v for d in decisions])
    dt = np.diff(stamps)[:, None]
    assert np.abs(v).max() > 0.9 * V_MAX  # the test drives the arm to its limit
    assert np.abs(np.diff(q, axis=0) / dt).max() <= V_MAX * (1 + 1e-9)
    assert np.abs(np.diff(v, axis=0) / dt).max() <= A_MAX * (1 + 1e-9)


def test_the_journal_replays_to_the_same_commands_bit_for_bit(robot, q0, tmp_path):
    """Every input and cycle written as JSON lines, fed to a fresh supervisor: same commands."""
    path = tmp_path / 'inputs.jsonl'
    with path.open('w') as out:
        sup = _supervisor(robot, q0, lambda r: out.write(json.dumps(r) + '\n'))
        sup.cycle(0.0)
        live = _run(sup, PERIOD * np.arange(1, 60))
        sup.on_command_publishers(2)
        live += _run(sup, PERIOD * np.arange(60, 70), lambda t: _obstacles(
            t + DELAY, ('box', 'box#unconfirmed'), np.vstack([FAR, FAR])))
    records = [json.loads(line) for line in path.read_text().splitlines()]
    replayed = replay_journal(records, _supervisor(robot, q0))
    assert len(replayed) == len(live) == 69
    for a, b in zip(live, replayed):
        assert a.status == b.status and a.reason == b.reason
        np.testing.assert_array_equal(a.command.q, b.command.q)
        np.testing.assert_array_equal(a.command.v, b.command.v)
    with pytest.raises(ValueError, match='unknown journal record kind'):
        replay_journal([{'kind': 'teleport'}], _supervisor(robot, q0))


def test_statuses_rank_from_best_to_worst():
    """The summary keeps the worst status of its cycles and its reason."""
    assert STATUSES.index('optimal') < STATUSES.index('stale') < STATUSES.index('conflict')


def test_a_robot_that_holds_still_re_anchors_the_chain_to_it_within_a_few_cycles(robot, q0):
    """A controller in a protective stop holds still and refuses steps: the prediction says
    so (it stays at the held position), and the chain restarts there, at rest, as soon as
    the two part by more than q̇_max (t − t_m) + tolerance; then it stays with the robot,
    so the controller's resume rule (a command within a period's motion) can be met."""
    # The robot measured here is held; the plan (a predictor's) says the same.
    sup = _supervisor(robot, q0)
    _run(sup, PERIOD * np.arange(1, 60))  # moving
    held = sup.filter.q.copy()
    first = None
    for i in range(60, 120):
        t = i * PERIOD
        sup.on_measured(t, held)
        sup.on_plan(t + DELAY, held, np.zeros(robot.n))  # measured at t: it stood still
        sup.on_nominal(t + DELAY, U_TOWARD_END)
        sup.on_obstacles(_obstacles(t + DELAY))
        decision = sup.cycle(t)
        if decision.reanchored and first is None:
            first = i
        if first is not None:  # from then on the chain stays near the robot
            tolerance = sup.config.follow_tolerance_rad
            assert np.abs(decision.command.q - held).max() <= \
                tolerance + V_MAX * (DELAY + 2 * PERIOD)
    assert first is not None and first - 60 <= 3


# ----------------------------------------------------------------------- joint-space nominal


def _run_joint(sup: CycleSupervisor, times, target, obstacles_at=None, target_age_s=0.0):
    """As :func:`_run`, with a streamed joint target as the nominal (stamped t + τ − age)."""
    decisions = []
    for t in times:
        sup.on_measured(t, sup.arm.state(t)[0])
        sup.on_plan(t + DELAY, sup.filter.q.copy(), sup.filter.v.copy())
        sup.on_joint_target(t + DELAY - target_age_s, target)
        obstacles = obstacles_at(t) if obstacles_at is not None else _obstacles(t + DELAY)
        sup.on_obstacles(obstacles)
        decision = sup.cycle(t)
        if decision is not None and decision.command is not None:
            sup.arm.command(t, decision.command.q, decision.command.v)
        decisions.append(decision)
    return decisions


def test_a_streamed_joint_target_is_reached_within_the_limits(robot, q0) -> None:
    """MoveIt Servo's stream as the nominal: the arm goes there, no faster than allowed."""
    sup = _supervisor(robot, q0)
    target = q0 + np.array([0.4, -0.2, 0.1, 0.0, 0.0, 0.0])
    decisions = _run_joint(sup, PERIOD * np.arange(400), target)  # 3.2 s
    assert {d.status for d in decisions} == {'optimal'}
    np.testing.assert_allclose(decisions[-1].command.q, target, atol=2e-3)
    velocities = np.array([d.command.v for d in decisions])
    assert np.abs(velocities).max() <= V_MAX + 1e-9
    # A task-space nominal again: the line task takes over (the flange accelerates along +y).
    t = PERIOD * 400
    _feed(sup, t, sup.filter.q.copy(), sup.filter.v.copy())
    command = sup.cycle(t).command
    jac = robot.snapshot(command.q, command.v).task_jacobian
    assert (jac[:3] @ command.acceleration)[1] > 0.5


def test_a_joint_target_toward_a_person_stops_short_of_them(robot, q0) -> None:
    """The target lies beyond an obstacle on the way: the arm stops clear of it."""
    sup = _supervisor(robot, q0)
    flange = robot.snapshot(q0, np.zeros(robot.n)).positions[-1]
    beyond = q0 + np.array([0.6, 0.0, 0.0, 0.0, 0.0, 0.0])  # joint 1 swings the flange
    swept = robot.snapshot(q0 + np.array([0.25, 0.0, 0.0, 0.0, 0.0, 0.0]),
                           np.zeros(robot.n)).positions[-1]
    column = np.array([swept + [0.0, 0.0, dz] for dz in np.linspace(-0.6, 0.6, 13)])
    names = [f'person{i}' for i in range(len(column))]
    decisions = _run_joint(sup, PERIOD * np.arange(400), beyond,
                           lambda t: _obstacles(t + DELAY, names, column))
    distances = np.array([d.command.distance.min() for d in decisions])
    assert distances.min() > 0.0
    assert abs(decisions[-1].command.q[0] - beyond[0]) > 0.2  # stopped well short
    assert np.linalg.norm(flange - swept) > 0.1  # the column was really in the way


def test_a_stale_joint_target_brakes(robot, q0) -> None:
    sup = _supervisor(robot, q0)
    decisions = _run_joint(sup, PERIOD * np.arange(5), q0 + 0.3, target_age_s=1.0)
    assert {d.status for d in decisions} == {'stale'}
    assert 'joint target' in decisions[-1].reason and 'old' in decisions[-1].reason


def test_a_malformed_joint_target_is_refused_and_the_old_one_kept(robot, q0) -> None:
    from cbf_safety.core.errors import BadInputError
    sup = _supervisor(robot, q0)
    sup.on_joint_target(0.0, q0 + 0.1)
    for bad in (np.zeros(5), np.full(robot.n, np.nan)):
        with pytest.raises(BadInputError, match='joint target'):
            sup.on_joint_target(0.01, bad)
    np.testing.assert_allclose(sup.joint_target.target[0], q0 + 0.1)


def test_the_journal_replays_a_joint_space_run_exactly(robot, q0, tmp_path) -> None:
    records = []
    sup = _supervisor(robot, q0, records.append)
    sent = [d.command.q for d in _run_joint(sup, PERIOD * np.arange(150), q0 + 0.2)]
    path = tmp_path / 'journal.jsonl'
    path.write_text(''.join(json.dumps(r) + '\n' for r in records))
    again = _supervisor(robot, q0)
    replayed = replay_journal((json.loads(line) for line in path.read_text().splitlines()),
                              again)
    assert len(replayed) == len(sent)
    assert max(np.abs(d.command.q - q).max() for d, q in zip(replayed, sent)) <= 1e-12
