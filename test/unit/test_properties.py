"""Property-based tests of the core (issue 6): random states, obstacles, limits and samples.

Hypothesis draws the inputs; every test asserts what must hold for *any* of them:

* :class:`SafetyFilterQP`: the command is finite and in the box; an OPTIMAL answer meets
  every row; a fallback says why; NaN/Inf data end in STOP within the finite bounds.
* :class:`ArmSafetyFilter` (eq. (18)): finite command within the acceleration and velocity
  limits; an OPTIMAL answer meets every eq. (17) row, rebuilt here independently.
* Both: the filter falls back only when it must (a QP with a point 1e-4 inside every row is
  OPTIMAL; finite data never need STOP, since the relaxed QP is always feasible). The
  shrunk reproducers of what ProxQP once got wrong here (an answer at the iteration cap
  thrown away, feasible point-boxes called infeasible) are explicit examples.
* :class:`ObstacleTracker`: never raises, finite estimates, every sample counted.
* :class:`SavitzkyGolayDifferentiator`, :class:`DelayPredictor`, :class:`LineTask`: finite
  outputs for finite inputs.

The runs are derandomised and use no example database, so CI sees the same examples every
time; the example counts keep the file to seconds.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, Phase, event, example, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from cbf_safety.core.arm_safety_filter import ArmSafetyFilter, ArmSafetyFilterConfig, ObstacleSet
from cbf_safety.core.barriers import DistanceVelocityBarrier
from cbf_safety.core.delay_predictor import DelayPredictor, DelayPredictorConfig
from cbf_safety.core.nominal_task import LineTask, LineTaskConfig
from cbf_safety.core.obstacle_tracker import (REJECTION_REASONS, ObstacleTracker,
                                              ObstacleTrackerConfig)
from cbf_safety.core.robot_model import RobotModel, bundled_urdf_path
from cbf_safety.core.safety_filter import ITERATION_CAP_NOTE, FilterStatus, SafetyFilterQP
from cbf_safety.core.savitzky_golay import SavitzkyGolayDifferentiator
from cbf_safety.experiment.closed_loop import ExperimentConfig

BOX_TOL = 1e-9      # the command is clipped to the box: only rounding is allowed
ROW_TOL = 1e-7      # SafetyFilterSettings.feasibility_tol
CBF_TOL = 1e-6      # eq. (17) rows rebuilt here, from the same inputs


def _settings(examples: int) -> settings:
    """Reproducible, database-less settings; no deadline (the CI machine is loaded)."""
    return settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _finite(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def _vector(n: int, lo: float, hi: float) -> st.SearchStrategy[np.ndarray]:
    return st.lists(_finite(lo, hi), min_size=n, max_size=n).map(np.array)


def _matrix(rows: int, cols: int, lo: float, hi: float) -> st.SearchStrategy[np.ndarray]:
    return _vector(rows * cols, lo, hi).map(lambda x: x.reshape(rows, cols))


# --------------------------------------------------------------------------------------------
# 1. SafetyFilterQP on small random problems
# --------------------------------------------------------------------------------------------

@st.composite
def qp_problems(draw: st.DrawFn, n: int | None = None) -> dict[str, np.ndarray]:
    """A random QP: PSD H (possibly singular or zero), finite g/A/b, a box lower <= upper.

    Rows and bounds are drawn over several orders of magnitude, so feasible, barely feasible
    and infeasible problems (a row no input in the box can meet, or rows that contradict each
    other) all occur.
    """
    n = draw(st.integers(1, 6)) if n is None else n
    m = draw(st.integers(0, 12))
    rank = draw(st.integers(0, n))
    factor = draw(_matrix(n, rank, -3.0, 3.0))
    h_scale = 10.0 ** draw(st.integers(-3, 3))
    hessian = h_scale * factor @ factor.T
    gradient = draw(_vector(n, -1e3, 1e3))
    a = draw(_matrix(m, n, -10.0, 10.0))
    zero_rows = draw(st.lists(st.booleans(), min_size=m, max_size=m))
    if m:
        a[np.array(zero_rows, dtype=bool)] = 0.0
    b = draw(_vector(m, -100.0, 100.0))
    center = draw(_vector(n, -50.0, 50.0))
    width = draw(_vector(n, 0.0, 50.0))
    point_box = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    width[np.array(point_box, dtype=bool)] = 0.0
    lower = center - width
    upper = center + width
    stop = draw(_vector(n, -100.0, 100.0))
    return {'hessian': hessian, 'gradient': gradient, 'a': a, 'b': b, 'lower': lower,
            'upper': upper, 'stop': stop}


def _solve(qp: SafetyFilterQP, p: dict[str, np.ndarray]):
    return qp.solve(p['hessian'], p['gradient'], p['a'], p['b'], p['lower'], p['upper'],
                    stop=p['stop'])


def _strictly_feasible(p: dict[str, np.ndarray], margin: float) -> bool:
    """Whether some u in the box meets every row by ``margin`` (an LP, HiGHS)."""
    a, b = p['a'], p['b']
    if a.shape[0] == 0:
        return True
    bounds = list(zip(p['lower'], p['upper']))
    lp = linprog(np.zeros(a.shape[1]), A_ub=-a, b_ub=-(b + margin), bounds=bounds,
                 method='highs')
    return lp.status == 0


def _assert_in_box(u: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
    """Check u against the finite bounds (a NaN bound constrains nothing here)."""
    assert np.all(np.isfinite(u)), u
    low = np.where(np.isfinite(lower), lower, -np.inf)
    high = np.where(np.isfinite(upper), upper, np.inf)
    assert np.all(u >= low - BOX_TOL), (u, lower)
    assert np.all(u <= high + BOX_TOL), (u, upper)


@_settings(150)
@given(st.integers(1, 6).flatmap(lambda n: st.lists(qp_problems(n), min_size=1, max_size=3)))
def test_qp_answer_is_finite_in_the_box_and_optimal_means_feasible(problems) -> None:
    """Any QP, solved in a row on one warm-started filter: finite u in the box; honest status.

    OPTIMAL: every row A u >= b holds (to the filter's 1e-7) and max_violation says so.
    RELAXED / STOP: a reason is given.
    """
    n = problems[0]['gradient'].shape[0]
    qp = SafetyFilterQP(n, 4)
    for p in problems:
        result = _solve(qp, p)
        event(f'QP status {result.status.value}')
        assert result.u.shape == (n,)
        _assert_in_box(result.u, p['lower'], p['upper'])
        assert math.isfinite(result.max_violation) and result.max_violation >= 0.0
        if result.status is FilterStatus.OPTIMAL:
            assert np.all(p['a'] @ result.u >= p['b'] - ROW_TOL), (p['a'] @ result.u - p['b'])
            assert result.max_violation <= ROW_TOL
            assert result.reason in ('', ITERATION_CAP_NOTE)
        else:
            assert result.reason, result


def _qp(hessian, gradient, a, b, lower, upper) -> dict[str, np.ndarray]:
    """A QP problem dict from lists (for the explicit reproducers)."""
    n = len(gradient)
    return {'hessian': np.array(hessian, dtype=float), 'gradient': np.array(gradient, float),
            'a': np.array(a, dtype=float).reshape(-1, n), 'b': np.array(b, dtype=float),
            'lower': np.array(lower, dtype=float), 'upper': np.array(upper, dtype=float),
            'stop': np.zeros(n)}


@settings(_settings(150), phases=(Phase.explicit, Phase.generate),
          report_multiple_bugs=False)
@example(problem=_qp([[1e-7]], [1e-7], [], [], [-1.0], [1.0]))
@example(problem=_qp([[0.0, 0.0], [0.0, 100.0]], [1.0, 0.0], [[0.0, 0.0]], [1.0],
                     [-2.0, 0.0], [2.0, 0.0]))
@given(qp_problems())
def test_qp_falls_back_only_when_it_must(problem) -> None:
    """Finite data: a QP with a point 1e-4 inside every row is OPTIMAL; never STOP.

    The relaxed QP (rows softened, box hard) is feasible whenever the box is not empty, so
    with finite data the ladder should end at RELAXED at the latest.
    """
    n = problem['gradient'].shape[0]
    result = _solve(SafetyFilterQP(n, 4), problem)
    if _strictly_feasible(problem, 1e-4):
        assert result.status is FilterStatus.OPTIMAL, result.reason
    assert result.status is not FilterStatus.STOP, result.reason


def test_qp_relaxed_fallback_with_a_linear_task_retreats() -> None:
    """Found by the property above: H = 0 once scaled g up by 1e6 and the relaxed QP failed.

    Row -u >= 0 cannot be met in the box {1}: the relaxed QP must answer (RELAXED, u = 1),
    not the STOP of a failed solve.
    """
    result = _solve(SafetyFilterQP(1, 4), _qp([[0.0]], [13.0], [[-1.0]], [0.0], [1.0], [1.0]))
    assert result.status is FilterStatus.RELAXED, result.reason
    np.testing.assert_allclose(result.u, [1.0])


_NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
_POISONS = st.lists(st.tuples(st.integers(0, 200), _NON_FINITE), min_size=1, max_size=3)


def _poisoned(problem: dict[str, np.ndarray], key: str,
              poisons: list[tuple[int, float]]) -> dict[str, np.ndarray]:
    """The problem with NaN/±Inf written into ``problem[key]`` (indices modulo its size)."""
    problem = {name: value.copy() for name, value in problem.items()}
    flat = problem[key].reshape(-1)
    for index, value in poisons:
        # +Inf as a lower or -Inf as an upper bound would empty the box (a refused
        # configuration, ConfigError): NaN is used there instead.
        if (key, value) in (('lower', math.inf), ('upper', -math.inf)):
            value = math.nan
        flat[index % flat.size] = value
    return problem


@_settings(150)
@example(problem=_qp([[0.0]], [0.0], [], [], [1.0], [1.0]), key='upper',
         poisons=[(0, math.nan)])  # once u = clip(stop, 1, 0) = 0, below the lower bound
@given(qp_problems(), st.sampled_from(['hessian', 'gradient', 'a', 'b', 'lower', 'upper']),
       _POISONS)
def test_qp_with_non_finite_data_stops_within_the_box(problem, key, poisons) -> None:
    """NaN or ±Inf anywhere in H, g, A, b or the box: STOP with a reason, u finite in the box.

    "In the box" means within every finite bound (a NaN bound constrains nothing).
    """
    if problem[key].size == 0:
        return
    problem = _poisoned(problem, key, poisons)
    result = _solve(SafetyFilterQP(problem['gradient'].shape[0], 4), problem)
    assert result.status is FilterStatus.STOP
    assert result.reason
    _assert_in_box(result.u, problem['lower'], problem['upper'])


# --------------------------------------------------------------------------------------------
# 2. ArmSafetyFilter.step, eq. (18), on the bundled arm
# --------------------------------------------------------------------------------------------

EXPERIMENT = ExperimentConfig()
ROBOT = RobotModel(bundled_urdf_path('fanuc_cr15ia_like'), EXPERIMENT.control_points, 'tool0')
N = ROBOT.n
K = len(ROBOT.control_points)
RADII = np.array([p.radius for p in ROBOT.control_points])
MAX_OBSTACLES = 4


@pytest.fixture(scope='module')
def arm_filter() -> ArmSafetyFilter:
    """One filter for all examples (re-configured and reset per example, as a node would)."""
    return ArmSafetyFilter(ROBOT, EXPERIMENT.filter, np.zeros(N), max_obstacles=MAX_OBSTACLES)


@st.composite
def filter_configs(draw: st.DrawFn) -> ArmSafetyFilterConfig:
    """Random gains, radii and per-joint limits of the eq. (18) filter."""
    return ArmSafetyFilterConfig(
        gamma=draw(_finite(0.1, 100.0)),
        a_max=draw(_finite(0.5, 10.0)),
        obstacle_radius=draw(_finite(0.0, 0.2)),
        safety_margin=draw(_finite(0.0, 0.1)),
        max_joint_velocity=draw(_vector(N, 0.1, 4.0)),
        max_joint_acceleration=draw(_vector(N, 0.5, 30.0)),
        period_s=draw(st.sampled_from([0.001, 0.004, 0.008, 0.02])),
        rotation_weight=draw(_finite(0.01, 1.0)),
        regularization=draw(st.sampled_from([1e-6, 1e-3, 1e-1])),
        joint_damping=draw(_finite(0.0, 10.0)))


@st.composite
def arm_cases(draw: st.DrawFn):
    """A configuration, a chain and planning state, obstacles and u_des.

    Joint positions lie within the URDF limits; velocities reach 1.5 times the configured
    q̇_max (a limit lowered at run time). Each obstacle is either anywhere within 2 m of the
    base or at a surface gap of -0.1 .. 1 m from a control point's sphere (so overlapping,
    touching and binding pairs occur); speeds reach 3 m/s and accelerations 10 m/s².
    """
    config = draw(filter_configs())
    vmax = np.asarray(config.max_joint_velocity)
    q = np.array([draw(_finite(lo, hi)) for lo, hi in zip(ROBOT.position_lower,
                                                          ROBOT.position_upper)])
    v = np.array([draw(_finite(-1.5 * x, 1.5 * x)) for x in vmax])
    plan_v = v if draw(st.booleans()) else np.array(
        [draw(_finite(-1.5 * x, 1.5 * x)) for x in vmax])
    count = draw(st.integers(0, MAX_OBSTACLES))
    positions, velocities, accelerations = [], [], []
    snap = ROBOT.snapshot(q, plan_v)
    for _ in range(count):
        anchor = draw(st.integers(-1, K - 1))
        if anchor < 0:
            position = draw(_vector(3, -2.0, 2.0))
        else:  # a surface gap of -0.1 .. 1 m to that control point's sphere (with the margin)
            direction = draw(_vector(3, -1.0, 1.0))
            norm = float(np.linalg.norm(direction))
            direction = direction / norm if norm > 1e-6 else np.array([0.0, 0.0, 1.0])
            gap = draw(st.one_of(_finite(-0.1, 1.0), _finite(0.0, 0.05)))
            reach = RADII[anchor] + config.obstacle_radius + config.safety_margin + gap
            position = snap.positions[anchor] + max(reach, 0.0) * direction
        positions.append(position)
        velocities.append(_clip_norm(draw(_vector(3, -3.0, 3.0)), 3.0))
        accelerations.append(_clip_norm(draw(_vector(3, -10.0, 10.0)), 10.0))
    obstacles = ObstacleSet(np.reshape(positions, (count, 3)),
                            np.reshape(velocities, (count, 3)),
                            np.reshape(accelerations, (count, 3)))
    u_des = draw(_vector(6, -20.0, 20.0))
    return config, q, v, plan_v, obstacles, u_des


def _clip_norm(x: np.ndarray, limit: float) -> np.ndarray:
    norm = float(np.linalg.norm(x))
    return x * (limit / norm) if norm > limit else x


def _cbf_rows(config: ArmSafetyFilterConfig, q: np.ndarray, v: np.ndarray,
              obstacles: ObstacleSet) -> tuple[np.ndarray, np.ndarray]:
    """Every eq. (17) row ḣ >= -γh as A q̈ >= b, pair by pair, from the filter's inputs."""
    snap = ROBOT.snapshot(q, v)
    positions, jacobians = snap.positions.copy(), snap.jacobians.copy()
    jdot_qdot = snap.jdot_qdot.copy()
    a_rows, b_rows = [], []
    for j in range(obstacles.count):
        for i in range(K):
            radius = RADII[i] + config.obstacle_radius + config.safety_margin
            rows = DistanceVelocityBarrier(config.a_max, radius).rows(
                positions[i][None], (jacobians[i] @ v)[None], jacobians[i][None],
                jdot_qdot[i][None], obstacles.positions[j][None],
                obstacles.velocities[j][None], obstacles.accelerations[j][None])
            a, b = rows.constraint(config.gamma)
            a_rows.append(a[0])
            b_rows.append(b[0])
    return np.reshape(a_rows, (-1, N)), np.array(b_rows)


@_settings(120)
@given(arm_cases(), st.integers(1, 3))
def test_arm_filter_command_is_finite_within_limits_and_safe_or_reported(
        arm_filter: ArmSafetyFilter, case, steps: int) -> None:
    """Eq. (18) at any state: finite command within the joint limits; OPTIMAL meets eq. (17).

    The acceleration is within ±q̈_max; the new velocity within ±q̇_max, or, where the old
    one was already beyond (a lowered limit), no faster than before; the position follows
    q + q̇Δt + ½q̈Δt² (no jump). An OPTIMAL command meets every control-point/obstacle row
    ḣ >= -γh (radii + obstacle_radius + safety_margin); any other status is a reported
    fallback (RELAXED or STOP, with a reason). After the first step the filter plans at its
    own command (warm-started QP), as without the predictor.
    """
    config, q, v, plan_v, obstacles, u_des = case
    arm_filter.configure(config)
    arm_filter.reset(q, v)
    vmax = np.asarray(config.max_joint_velocity)
    amax = np.asarray(config.max_joint_acceleration)
    dt = config.period_s
    plan_q = q
    for _ in range(steps):
        command = arm_filter.step(plan_q, plan_v, obstacles, u_des)
        for value in (command.q, command.v, command.acceleration):
            assert value.shape == (N,) and np.all(np.isfinite(value)), command
        acceleration = command.acceleration
        assert np.all(np.abs(acceleration) <= amax + BOX_TOL), (acceleration, amax)
        within = np.abs(v) <= vmax
        assert np.all(np.abs(command.v[within]) <= vmax[within] + BOX_TOL), (v, command.v)
        assert np.all(np.abs(command.v[~within]) <= np.abs(v[~within]) + BOX_TOL), (
            v, command.v)
        np.testing.assert_allclose(command.v, v + acceleration * dt, rtol=0, atol=1e-12)
        np.testing.assert_allclose(command.q, q + v * dt + 0.5 * acceleration * dt * dt,
                                   rtol=0, atol=1e-12)
        if obstacles.count:
            assert np.all(np.isfinite(command.barrier)) and np.all(
                np.isfinite(command.distance))
        result = command.result
        event(f'arm status {result.status.value}, {obstacles.count} obstacles')
        if result.status is FilterStatus.OPTIMAL:
            a, b = _cbf_rows(config, plan_q, plan_v, obstacles)
            slack = a @ acceleration - b
            event(f'binding eq. (17) rows: {int(np.sum(slack <= 1e-6 * (1 + np.abs(b))))}')
            assert np.all(slack >= -CBF_TOL), slack
        else:
            assert result.status in (FilterStatus.RELAXED, FilterStatus.STOP)
            assert result.reason, result
        q, v = command.q, command.v
        plan_q, plan_v = q, v


_SMALL = ArmSafetyFilterConfig(gamma=1.0, a_max=1.0, obstacle_radius=0.0, safety_margin=0.0,
                               max_joint_velocity=1.0, max_joint_acceleration=1.0,
                               period_s=0.001, regularization=1e-6, joint_damping=0.0)
_Z6 = np.zeros(6)
#: Obstacle at the base moving up at 1 m/s, arm at rest at q = 0: STOP ('relaxed QP failed').
_CASE_RELAXED_FAILS = (replace(_SMALL, rotation_weight=0.03125), _Z6, _Z6, _Z6,
                       ObstacleSet(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]),
                                   np.zeros((1, 3))), _Z6)
#: No obstacle at all, q3 = 1 rad, joints 1 and 6 at their velocity limit: RELAXED.
_CASE_BOX_ONLY = (replace(_SMALL, rotation_weight=1.0), np.array([0.0, 0, 1, 0, 0, 0]),
                  np.array([1.0, 0, 0, 0, 0, 1]), _Z6, ObstacleSet.empty(),
                  np.array([0.0, 0, 0, 0, 0, 2]))
#: Found in CI: ProxQP's relaxed answer at its iteration cap sat just outside the box and
#: was thrown away (STOP); clipped into the box it is the escape (RELAXED).
_CASE_RELAXED_OUT_OF_BOX = (
    ArmSafetyFilterConfig(
        gamma=92.61710940018179, a_max=7.793553106916368, obstacle_radius=0.07647760689728574,
        safety_margin=0.09220399080749718,
        max_joint_velocity=np.array([1.02, 0.58941589, 0.87122723, 2.51502642, 0.1, 0.6]),
        max_joint_acceleration=np.array([1.1993548, 13.35901708, 0.57594452, 5.21977515,
                                         5.39960167, 12.40394155]),
        period_s=0.004, rotation_weight=0.49202104200291985, regularization=0.1,
        joint_damping=5.3753903338747395e-257),
    np.array([-2.58638384, 1e-08, 1.00514824, -0.601871169, -1.01805532, -1.72121161e-07]),
    np.array([-1.14092947, 0.707741895, -1.05437903, 0.0, 0.0, 0.0]),
    np.array([-1.14092947, 0.707741895, -1.05437903, 0.0, 0.0, 0.0]),
    ObstacleSet(np.array([[-0.06373428, -0.03953406, 1.37862056]]),
                np.array([[0.0, 0.0, 2.63431034]]),
                np.array([[-8.36373284, -2.79085693, -4.71795406]])),
    np.array([-2.32360984, 18.6366041, 0.0, -6.92629185, 0.0, 0.0]))


@settings(_settings(150), phases=(Phase.explicit, Phase.generate),
          report_multiple_bugs=False)
@example(case=_CASE_RELAXED_FAILS)
@example(case=_CASE_BOX_ONLY)
@example(case=_CASE_RELAXED_OUT_OF_BOX)
@given(arm_cases())
def test_arm_filter_falls_back_only_when_it_must(arm_filter: ArmSafetyFilter, case) -> None:
    """Eq. (18) with eq. (17) rows and the joint box strictly feasible (1e-4): OPTIMAL.

    Whatever the rows, the relaxed QP is feasible (the box is never empty), so STOP, the
    strongest brake, should not be needed with finite data.
    """
    config, q, v, plan_v, obstacles, u_des = case
    arm_filter.configure(config)
    arm_filter.reset(q, v)
    lower, upper = arm_filter.acceleration_box()
    result = arm_filter.step(q, plan_v, obstacles, u_des).result
    a, b = _cbf_rows(config, q, plan_v, obstacles)
    if _strictly_feasible({'a': a, 'b': b, 'lower': lower, 'upper': upper}, 1e-4):
        assert result.status is FilterStatus.OPTIMAL, result.reason
    assert result.status is not FilterStatus.STOP, result.reason


# --------------------------------------------------------------------------------------------
# 3. ObstacleTracker on arbitrary sample sequences
# --------------------------------------------------------------------------------------------

_WILD = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, 1e-300, 1e300, -1e300, math.nan, math.inf, -math.inf]))


@st.composite
def sample_sequences(draw: st.DrawFn):
    """Sequences of (name, stamp, position, now) mixing plausible and hostile values.

    Stamps mostly advance from the previous one by a gap that may be zero, negative, tiny
    (down to one ulp), a period, many periods or enormous; otherwise they are any float
    (NaN, ±Inf, huge). Positions mostly follow a bounded walk; otherwise anything.
    """
    length = draw(st.integers(1, 60))
    stamp = draw(st.sampled_from([0.0, 1.0, 1.7e9, 1e15]))
    position = draw(_vector(3, -2.0, 2.0))
    out = []
    for _ in range(length):
        name = draw(st.sampled_from(['a', 'b']))
        kind = draw(st.integers(0, 9))
        if kind < 7:
            gap = draw(st.one_of(
                st.sampled_from([0.0, -0.01, 0.01, 0.0101, 0.02, 0.2, 0.21, 1.0, 1e6]),
                _finite(-1.0, 1.0), _finite(0.0, 1e-12), st.just('ulp')))
            stamp = float(np.nextafter(stamp, math.inf)) if gap == 'ulp' else stamp + gap
            sample_stamp = stamp
        else:
            sample_stamp = draw(_WILD)
        if draw(st.integers(0, 9)) < 7:
            position = position + draw(_vector(3, -0.05, 0.05))
            sample = position
        else:
            sample = np.array([draw(_WILD) for _ in range(3)])
        now = draw(st.one_of(st.none(), st.just(sample_stamp), _WILD))
        out.append((name, sample_stamp, sample, now))
    return out


def _assert_estimate_finite(estimate) -> None:
    if estimate is None:
        return
    assert math.isfinite(estimate.stamp_s), estimate
    for field in ('position', 'velocity', 'acceleration'):
        value = getattr(estimate, field)
        assert value.shape == (3,) and np.all(np.isfinite(value)), (field, estimate)


# Expected on hostile input: |p| of a 1e300 sample overflows (it is then rejected as out of
# the workspace) and one-ulp stamp gaps make the Savitzky-Golay fit rank deficient.
@pytest.mark.filterwarnings('ignore:overflow encountered:RuntimeWarning')
@pytest.mark.filterwarnings('ignore::numpy.exceptions.RankWarning')
@_settings(150)
@given(sample_sequences())
def test_tracker_never_raises_counts_every_sample_and_estimates_stay_finite(samples) -> None:
    """Any samples (NaN, Inf, huge, repeated or backward stamps): no exception, finite output.

    Every sample is either accepted or rejected with one of the documented reasons, and
    accepted + rejected equals the samples given; every estimate is None or finite.
    """
    tracker = ObstacleTracker(ObstacleTrackerConfig(), ['a', 'b'])
    for given_count, (name, stamp, position, now) in enumerate(samples, start=1):
        reason = tracker.add_sample(name, stamp, position, now_s=now)
        assert reason is None or reason in REJECTION_REASONS
        assert tracker.accepted + sum(tracker.rejected.values()) == given_count
        for query in (stamp, now if now is not None else stamp, math.nan, math.inf):
            for estimate in tracker.estimates(query).values():
                _assert_estimate_finite(estimate)
    assert 0.0 <= tracker.rejection_rate <= 1.0
    event(f'tracker accepted {min(tracker.accepted, 10)}{"+" if tracker.accepted >= 10 else ""}')


# --------------------------------------------------------------------------------------------
# 4. Savitzky-Golay, delay predictor, line task on finite inputs
# --------------------------------------------------------------------------------------------

PERIOD = 0.01


@st.composite
def increasing_stamps(draw: st.DrawFn, min_size: int = 1, max_size: int = 40) -> list[float]:
    """Strictly increasing stamps: gaps near a period, of many periods, or small but positive.

    A gap of 0 stands for the smallest possible step (one ulp of the stamp).
    """
    start = draw(st.sampled_from([0.0, 3.5, 1.7e9]))
    gaps = draw(st.lists(st.one_of(
        _finite(0.95 * PERIOD, 1.05 * PERIOD),
        st.integers(2, 500).map(lambda k: k * PERIOD),
        _finite(1e-6, 10.0), st.just(0.0)), min_size=min_size - 1, max_size=max_size - 1))
    stamps = [start]
    for gap in gaps:
        stamps.append(max(stamps[-1] + gap, float(np.nextafter(stamps[-1], math.inf))))
    return stamps


@pytest.mark.filterwarnings('ignore::numpy.exceptions.RankWarning')  # one-ulp stamp gaps
@_settings(100)
@given(st.integers(2, 15).flatmap(lambda w: st.tuples(st.just(w), st.integers(1, w - 1))),
       st.integers(1, 4), increasing_stamps(), st.data())
def test_savitzky_golay_estimates_are_finite(window_order, dim, stamps, data) -> None:
    """Finite samples at strictly increasing stamps (gaps of any length): finite estimates."""
    window, order = window_order
    sg = SavitzkyGolayDifferentiator(window=window, polyorder=order, dim=dim, period_s=PERIOD)
    for stamp in stamps:
        estimate = sg.update(stamp, data.draw(_vector(dim, -1e3, 1e3), label='sample'))
        assert estimate.stamp_s == stamp
        for value in (estimate.position, estimate.velocity, estimate.acceleration):
            assert value.shape == (dim,) and np.all(np.isfinite(value)), (stamp, estimate)


@_settings(80)
@given(_finite(0.0, 0.3), st.booleans(), _finite(0.0, 1.0), increasing_stamps(max_size=30),
       st.data())
def test_delay_predictor_outputs_are_finite(delay, use_acceleration, horizon, stamps,
                                            data) -> None:
    """Commands at increasing stamps, measurements in between: finite robot/obstacle predictions.

    The robot prediction also stays within the measured state plus the largest command
    change in the history (it interpolates, never extrapolates, the commands).
    """
    config = DelayPredictorConfig(delay_s=delay, use_acceleration=use_acceleration,
                                  max_horizon_s=horizon)
    predictor = DelayPredictor(config, N, max_rate_hz=200.0)
    commands = []
    for stamp in stamps:
        q_cmd = data.draw(_vector(N, -10.0, 10.0), label='q_cmd')
        v_cmd = data.draw(_vector(N, -10.0, 10.0), label='v_cmd')
        predictor.record_command(stamp, q_cmd, v_cmd)
        commands.append(q_cmd)
        offset = data.draw(_finite(-1.0, 1.0), label='measurement offset')
        q_meas = data.draw(_vector(N, -10.0, 10.0), label='q_meas')
        v_meas = data.draw(_vector(N, -10.0, 10.0), label='v_meas')
        q_pred, v_pred = predictor.predict_robot(stamp + offset, q_meas, v_meas)
        assert np.all(np.isfinite(q_pred)) and np.all(np.isfinite(v_pred))
        spread = np.ptp(np.array(commands), axis=0)
        assert np.all(np.abs(q_pred - q_meas) <= spread + 1e-9), (q_pred, q_meas, spread)
        p, v, a = (data.draw(_vector(3, -1e3, 1e3), label=x) for x in 'pva')
        target = stamp + data.draw(_finite(-1.0, 1e3), label='horizon')
        for value in predictor.predict_obstacle(stamp, p, v, a, target):
            assert value.shape == (3,) and np.all(np.isfinite(value))


def rotations() -> st.SearchStrategy[np.ndarray]:
    """Rotation matrices exp(ω×) of rotation vectors with |ω_i| <= π."""
    return _vector(3, -math.pi, math.pi).map(pin.exp3)


@st.composite
def line_configs(draw: st.DrawFn) -> LineTaskConfig:
    """A line at least 1 cm long within 2 m of the base, with random speed and gains."""
    start = draw(_vector(3, -2.0, 2.0))
    end = draw(_vector(3, -2.0, 2.0))
    if np.linalg.norm(end - start) < 0.01:
        end = start + np.array([0.01, 0.0, 0.0])
    return LineTaskConfig(line_start=start, line_end=end, speed=draw(_finite(0.01, 2.0)),
                          kp=draw(_finite(0.1, 100.0)), kd=draw(_finite(0.1, 50.0)),
                          kp_rotation=draw(_finite(0.1, 100.0)),
                          kd_rotation=draw(_finite(0.1, 50.0)),
                          wait_error_m=draw(_finite(0.001, 0.5)))


@_settings(80)
@given(line_configs(), rotations(), increasing_stamps(max_size=30), st.data())
def test_line_task_gives_finite_u_des_and_reference_on_the_line(
        config, orientation, stamps, data) -> None:
    """Any flange state at increasing stamps: finite u_des; the reference stays on the segment."""
    task = LineTask(config, orientation)
    for stamp in stamps:
        position = data.draw(_vector(3, -3.0, 3.0), label='position')
        rotation = data.draw(rotations(), label='rotation')
        velocity = data.draw(_vector(3, -5.0, 5.0), label='velocity')
        omega = data.draw(_vector(3, -10.0, 10.0), label='omega')
        u_des = task.update(stamp, position, rotation, velocity, omega)
        assert u_des.shape == (6,) and np.all(np.isfinite(u_des)), (stamp, u_des)
        reference, direction = task.reference()
        assert np.all(np.isfinite(reference)) and math.isfinite(task.progress_m)
        assert task.line_distance(reference) <= 1e-6, (reference, task.progress_m)
        assert abs(float(np.linalg.norm(direction)) - 1.0) <= 1e-9
