"""``cbf_safety bench``: how fast the filter is, against other solvers and the targets.

Everything is measured on data recorded from closed-loop runs of the experiment (Section VII)
on a bundled bag, never on random matrices:

1. ``qp``: the eq. (18) QP (6 joint accelerations, m CBF rows of eq. (17) = control points ×
   obstacle points, the joint velocity/acceleration box) recorded at every cycle of the run,
   for m ∈ {1, 8, 32, 64, 256, 512}, solved by the filter's own solver and by others side by
   side (warm-started in the recorded order, interleaved per instance so the machine's load
   hits all alike). Every answer is compared with an exact reference: DAQP (a dual
   active-set solver, exact up to its primal tolerance) run cold at ``primal_tol`` 1e-12,
   whose answers are in turn checked against the KKT conditions with an independent
   least-squares multiplier fit.
2. ``filter_step``: :meth:`ArmSafetyFilter.step` (kinematics of all control points, rows,
   solve, integration) on the recorded states, for 6 points × 1 obstacle and 8 × 32 (and
   every m of part 1, for the scaling plot).
3. ``replay``: :func:`run_closed_loop` on the bag, as a multiple of real time.
4. ``live``: the nodes over DDS (every node its own process, the bag played in real time)
   with the filter's timer at 125 Hz, 500 Hz and 1 kHz, 30 s each: the latency from a
   motion-capture sample to the first command that used it, the command period's jitter,
   and the missed deadlines (:mod:`cbf_safety.bench.live` defines each). ``--quick``: 125 Hz
   for 4 s. Where ROS cannot run, its rows say ``failed`` and why; the other parts stand.

The obstacle points beyond the recorded box are copies of it at fixed offsets (a 0.15 m
Fibonacci sphere around the box, moving with it), standing in for the tracked points of a
person. Times are wall-clock medians and 99th percentiles in µs: the machines here are
shared and noisy, so no single time means much, and ratios between solvers measured
interleaved are the robust figure.
"""

from __future__ import annotations

import math
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any, Callable, Iterator

import numpy as np

from cbf_safety.core.arm_safety_filter import ArmSafetyFilter, ObstacleSet
from cbf_safety.core.robot_model import ControlPoint, RobotModel, bundled_urdf_path
from cbf_safety.core.safety_filter import (QP_SOLVERS, FilterStatus, SafetyFilterQP,
                                           SafetyFilterSettings)
from cbf_safety.experiment import closed_loop
from cbf_safety.experiment.paths import bundled_bag
from cbf_safety.experiment.statistics import spread

#: CBF row counts of part 1, as (control points, obstacle points).
QP_SHAPES = {1: (1, 1), 8: (8, 1), 32: (8, 4), 64: (8, 8), 256: (8, 32), 512: (8, 64)}
#: (control points, obstacle points) of the filter-step targets.
STEP_SHAPES = ((6, 1), (8, 32))
#: The bundled arm's elements as it runs (:data:`closed_loop.DEFAULT_CAPSULES`): its five
#: control points and the four link capsules between them (9 elements) × 32 obstacle points.
CAPSULE_STEP_SHAPE = (5, 32)

#: The bench's control points: the experiment's five, then three more on the links
#: (name, frame, offset in the frame [m], radius [m]). The first k are used for k points.
BENCH_POINTS = (
    ('flange', 'flange', (0.0, 0.0, 0.0), 0.08),
    ('wrist', 'wrist', (0.0, 0.0, 0.0), 0.10),
    ('forearm_mid', 'forearm_mid', (0.0, 0.0, 0.0), 0.10),
    ('elbow', 'elbow', (0.0, 0.0, 0.0), 0.12),
    ('upper_arm_mid', 'upper_arm_mid', (0.0, 0.0, 0.0), 0.12),
    ('forearm_near', 'link_4', (0.175, 0.0, 0.0), 0.10),
    ('forearm_far', 'link_4', (0.525, 0.0, 0.0), 0.10),
    ('upper_arm_high', 'link_2', (0.0, 0.0, 0.48), 0.12),
)

BAG = 'walk_around'
#: Seconds of the bag used: quick (contains the first approach, 4-8 s) and full (all of it).
QUICK_SECONDS, FULL_SECONDS = 8.0, math.inf
#: Instances per m (quick, full): consecutive cycles centred on the closest approach.
INSTANCES = {1: (1000, 6250), 8: (1000, 6250), 32: (400, 3000), 64: (300, 2000),
             256: (100, 800), 512: (60, 400)}
#: SciPy's SLSQP and the rebuilt ProxQP are slow: fewer instances (quick, full).
SLOW_INSTANCES = {'slsqp': (40, 200), 'proxqp-rebuilt': (150, 600)}
SLSQP_MAX_ROWS = 64

EXACT_TOL = 1e-6
FEASIBILITY_TOL = 1e-7
TARGETS = {  # part, m or shape -> (median µs, p99 µs or None)
    ('qp', 1): (20.0, None), ('qp', 8): (20.0, None),
    ('filter_step', (6, 1)): (50.0, 150.0), ('filter_step', (8, 32)): (120.0, 400.0),
}
REPLAY_TARGET = 50.0


@dataclass(frozen=True)
class Cycle:
    """The inputs of one recorded filter step (see :meth:`ArmSafetyFilter.step`)."""

    plan_q: np.ndarray
    plan_v: np.ndarray
    obstacle: np.ndarray   # (3, 3): position, velocity, acceleration of the box
    u_des: np.ndarray
    chain_q: np.ndarray    # the filter's command chain before the step
    chain_v: np.ndarray
    barrier: float = math.inf  # smallest h of the step (where the action is)


@dataclass(frozen=True)
class QPInstance:
    """One recorded QP: argmin ½xᵀHx + gᵀx s.t. A x ≥ b, lower ≤ x ≤ upper."""

    h: np.ndarray
    g: np.ndarray
    a: np.ndarray
    b: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


# --------------------------------------------------------------------------- recording


def bench_robot(points: int) -> RobotModel:
    """Return the CR-15iA-like arm with the first ``points`` of :data:`BENCH_POINTS`."""
    cps = [ControlPoint(name, frame, np.array(offset), radius)
           for name, frame, offset, radius in BENCH_POINTS[:points]]
    return RobotModel(bundled_urdf_path('fanuc_cr15ia_like'), cps, 'tool0')


def obstacle_offsets(count: int, radius_m: float = 0.15) -> np.ndarray:
    """Return (count, 3) offsets: zero, then a Fibonacci sphere of ``radius_m`` (m)."""
    k = np.arange(count - 1, dtype=float)
    z = 1.0 - 2.0 * (k + 0.5) / max(count - 1, 1)
    r = np.sqrt(1.0 - z * z)
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    sphere = radius_m * np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    return np.vstack([np.zeros((1, 3)), sphere])


def obstacle_cloud(cycle: Cycle, count: int) -> ObstacleSet:
    """Return the recorded box and ``count − 1`` copies at fixed offsets, moving with it."""
    p, v, a = cycle.obstacle
    return ObstacleSet(p + obstacle_offsets(count), np.tile(v, (count, 1)),
                       np.tile(a, (count, 1)))


def bench_config(points: int, capsules: bool = False) -> closed_loop.ExperimentConfig:
    """Return the experiment with the first ``points`` of :data:`BENCH_POINTS`.

    ``capsules``: with the bundled link capsules (their end points must be among the
    points); else spheres only.
    """
    cps = tuple(ControlPoint(name, frame, np.array(offset), radius)
                for name, frame, offset, radius in BENCH_POINTS[:points])
    config = replace(closed_loop.ExperimentConfig(), control_points=cps)
    return config if capsules else replace(config, capsules=())


class _Recorder:
    """Stands in for an :class:`ArmSafetyFilter`'s QP and records what it is asked."""

    def __init__(self, qp: SafetyFilterQP, instances: list[QPInstance]) -> None:
        self.qp = qp
        self.instances = instances

    def solve(self, hessian, gradient, a, b, lower, upper, stop=None, relaxed_rows=None):
        """Record a copy of the QP, then solve it with the real filter."""
        self.instances.append(QPInstance(*(np.array(x, dtype=float) for x in
                                           (hessian, gradient, a, b, lower, upper))))
        return self.qp.solve(hessian, gradient, a, b, lower, upper, stop, relaxed_rows)

    def reset(self) -> None:
        """Forward to the filter's QP."""
        self.qp.reset()


@contextmanager
def _recording(cycles: list[Cycle], qps: list[QPInstance], obstacles: int) -> Iterator[None]:
    """Make :func:`run_closed_loop` see ``obstacles`` points and record every step and QP.

    The loop's filter is given the box and its copies (:func:`obstacle_cloud`), so the
    recorded states are those of a filter that avoided all of them.
    """
    original = closed_loop.ArmSafetyFilter

    class RecordingFilter(original):  # type: ignore[misc, valid-type]
        def __init__(self, robot, config, q0, max_obstacles=1, barriers=()):
            super().__init__(robot, config, q0, max_obstacles=obstacles, barriers=barriers)
            self.qp = _Recorder(self.qp, qps)  # type: ignore[assignment]

        def step(self, plan_q, plan_v, box, u_des, dt_s=None):  # noqa: D102
            cycle = Cycle(np.array(plan_q, dtype=float), np.array(plan_v, dtype=float),
                          np.array([box.positions[0], box.velocities[0],
                                    box.accelerations[0]]),
                          np.array(u_des, dtype=float), self.q.copy(), self.v.copy())
            command = super().step(plan_q, plan_v, obstacle_cloud(cycle, obstacles), u_des,
                                   dt_s)
            cycles.append(replace(cycle, barrier=float(np.min(command.barrier))))
            return command

    closed_loop.ArmSafetyFilter = RecordingFilter
    try:
        yield
    finally:
        closed_loop.ArmSafetyFilter = original


def _recording_slice(seconds: float):
    from cbf_safety.experiment.bag_io import read_obstacle_recording
    rec = read_obstacle_recording(bundled_bag(BAG))
    keep = rec.stamps_s <= rec.stamps_s[0] + seconds
    return rec, rec.stamps_s[keep], rec.log_stamps_s[keep], rec.positions[keep]


def record_run(seconds: float, points: int, obstacles: int, capsules: bool = False
               ) -> tuple[list[Cycle], list[QPInstance]]:
    """Run the closed loop with that many control and obstacle points; return steps and QPs.

    Uses the first ``seconds`` of the bag; ``capsules``: with the link capsules too. Cycle i
    and QP i belong together (one QP per filter step; the stale-data stops in between solve
    none and are not recorded).
    """
    _, stamps, log_stamps, positions = _recording_slice(seconds)
    cycles: list[Cycle] = []
    qps: list[QPInstance] = []
    with _recording(cycles, qps, obstacles):
        closed_loop.run_closed_loop(bench_config(points, capsules), stamps, log_stamps,
                                    positions)
    return cycles, qps


def window(cycles: list[Cycle], count: int) -> slice:
    """Return the slice of ``count`` consecutive cycles centred on the closest approach."""
    if count >= len(cycles):
        return slice(0, len(cycles))
    centre = int(np.argmin([c.barrier for c in cycles]))
    start = min(max(centre - count // 2, 0), len(cycles) - count)
    return slice(start, start + count)


def _filter(points: int, obstacles: int, cycles: list[Cycle], solver: str = 'proxqp',
            capsules: bool = False) -> ArmSafetyFilter:
    config = bench_config(points, capsules)
    cfg = replace(config.filter, settings=replace(config.filter.settings, qp_solver=solver))
    return ArmSafetyFilter(bench_robot(points), cfg, cycles[0].chain_q, max_obstacles=obstacles,
                           barriers=config.barriers())


# --------------------------------------------------------------------------- reference


def reference_solution(qp: QPInstance) -> np.ndarray | None:
    """Return the exact solution (DAQP, cold, primal_tol 1e-12), None when infeasible."""
    import daqp
    m, n = qp.a.shape
    x, _, exitflag, _ = daqp.solve(qp.h, qp.g, qp.a, np.concatenate([qp.upper, np.full(m, 1e30)]),
                                   np.concatenate([qp.lower, qp.b]), primal_tol=1e-12)
    return np.array(x, dtype=float) if exitflag == 1 else None


def violation(qp: QPInstance, x: np.ndarray) -> float:
    """Return the largest violation of a row or bound by x (0 when all hold)."""
    if not np.all(np.isfinite(x)):
        return math.inf
    rows = qp.b - qp.a @ x
    return float(max(0.0, rows.max(initial=0.0), (qp.lower - x).max(), (x - qp.upper).max()))


def kkt_residual(qp: QPInstance, x: np.ndarray, active_tol: float = 1e-8) -> float:
    """Return how far x is from satisfying the KKT conditions (0 for the exact optimum).

    The constraints active at x (within ``active_tol``) get multipliers from a
    least-squares fit of H x + g = Σ λᵢ ∇cᵢ (independent of any solver); the residual is the
    largest of the primal violation, the fit's stationarity residual and the most
    negative multiplier, relative to the scale of H x + g.
    """
    n = x.shape[0]
    grad = qp.h @ x + qp.g
    normals = [qp.a[qp.a @ x - qp.b <= active_tol]]
    eye = np.eye(n)
    normals.append(eye[x - qp.lower <= active_tol])
    normals.append(-eye[qp.upper - x <= active_tol])
    active = np.vstack(normals)
    scale = max(1.0, float(np.abs(grad).max()))
    if active.shape[0] == 0:
        stationarity, negative = float(np.abs(grad).max()), 0.0
    else:
        lam, *_ = np.linalg.lstsq(active.T, grad, rcond=None)
        stationarity = float(np.abs(active.T @ lam - grad).max())
        negative = float(max(0.0, -lam.min()))
    return max(violation(qp, x), (stationarity + negative) / scale)


# --------------------------------------------------------------------------- solvers


class _FilterSolver:
    """The filter's own :class:`SafetyFilterQP` (all its checks included), warm-started."""

    def __init__(self, n: int, m: int, solver: str) -> None:
        self.qp = SafetyFilterQP(n, m, SafetyFilterSettings(qp_solver=solver))
        self.solved: list[bool] = []  # per call: whether a solver ran (not the shortcut)

    def __call__(self, qp: QPInstance) -> np.ndarray:
        result = self.qp.solve(qp.h, qp.g, qp.a, qp.b, qp.lower, qp.upper)
        self.solved.append(result.solves > 0)
        return result.u if result.status is FilterStatus.OPTIMAL else np.full_like(qp.g, np.nan)


def _proxqp_settings(qp: Any, filter_tolerances: bool) -> None:
    qp.settings.verbose = False
    if filter_tolerances:
        s = SafetyFilterSettings()
        qp.settings.eps_abs, qp.settings.eps_rel = s.eps_abs, 0.0
        qp.settings.check_duality_gap = True
        qp.settings.eps_duality_gap_abs, qp.settings.eps_duality_gap_rel = s.eps_abs, 0.0
        qp.settings.max_iter = s.max_iter


class _ProxQPRebuilt:
    """A new ProxQP problem per call (filter tolerances, no warm start)."""

    def __call__(self, qp: QPInstance) -> np.ndarray:
        import proxsuite
        n, m = qp.h.shape[0], qp.a.shape[0]
        solver = proxsuite.proxqp.dense.QP(n, 0, m, True)
        _proxqp_settings(solver, True)
        solver.init(H=qp.h, g=qp.g, C=qp.a, l=qp.b, u=np.full(m, 1e20), l_box=qp.lower,
                    u_box=qp.upper)
        solver.solve()
        return _proxqp_x(solver)


def _proxqp_x(solver: Any) -> np.ndarray:
    import proxsuite
    if solver.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
        return np.full(solver.results.x.shape, np.nan)
    return solver.results.x.copy()


class _ProxQPDefaults:
    """One persistent ProxQP problem at its default tolerances, warm-started (200 iterations)."""

    def __init__(self, n: int, m: int) -> None:
        import proxsuite
        self.solver = proxsuite.proxqp.dense.QP(n, 0, m, True)
        _proxqp_settings(self.solver, False)
        self.solver.settings.max_iter = SafetyFilterSettings().max_iter  # as the filter
        self.upper_c = np.full(m, 1e20)
        self.started = False

    def __call__(self, qp: QPInstance) -> np.ndarray:
        import proxsuite
        if not self.started:
            self.solver.init(H=qp.h, g=qp.g, C=qp.a, l=qp.b, u=self.upper_c,
                             l_box=qp.lower, u_box=qp.upper)
            self.solver.solve()
            # Only now: a warm start without a previous result crashes ProxQP 0.8.
            self.solver.settings.initial_guess = (
                proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT)
            self.started = True
        else:
            self.solver.update(H=qp.h, g=qp.g, C=qp.a, l=qp.b, u=self.upper_c, l_box=qp.lower,
                               u_box=qp.upper)
            self.solver.solve()
        return _proxqp_x(self.solver)


class _DAQPModel:
    """DAQP's persistent workspace (``daqp.Model``), warm-started from the last active set."""

    def __init__(self, n: int, m: int) -> None:
        import daqp
        self.model = daqp.Model()
        self.upper = np.full(n + m, 1e30)
        self.lower = np.full(n + m, -1e30)
        self.n, self.started = n, False

    def __call__(self, qp: QPInstance) -> np.ndarray:
        n = self.n
        self.upper[:n] = qp.upper
        self.lower[:n] = qp.lower
        self.lower[n:] = qp.b
        if not self.started:
            self.model.setup(qp.h, qp.g, qp.a, self.upper, self.lower)
            self.started = True
        else:
            self.model.update(H=qp.h, f=qp.g, A=qp.a, bupper=self.upper, blower=self.lower)
        x, _, exitflag, _ = self.model.solve()
        return np.array(x) if exitflag == 1 else np.full(n, np.nan)


class _OSQP:
    """OSQP, one persistent problem, warm-started (its default), dense pattern."""

    def __init__(self, n: int, m: int, tight: bool) -> None:
        from scipy import sparse
        self.n, self.m = n, m
        self.triu = np.triu_indices(n)
        # CSC of the dense upper triangle lists column by column: row indices i ≤ j.
        rows, cols = self.triu
        order = np.lexsort((rows, cols))
        self.p_index = (rows[order], cols[order])
        self.p_pattern = sparse.csc_matrix((np.ones(order.size), self.p_index), shape=(n, n))
        self.a_pattern = sparse.csc_matrix(np.ones((m + n, n)))
        self.settings: dict[str, Any] = {'verbose': False}
        if tight:
            # No polishing: OSQP's C code prints a line per solve when it has nothing to polish.
            self.settings.update(eps_abs=1e-9, eps_rel=0.0, max_iter=4000)
        self.problem: Any = None

    def __call__(self, qp: QPInstance) -> np.ndarray:
        import osqp
        n, m = self.n, self.m
        px = qp.h[self.p_index]
        ax = np.vstack([qp.a, np.eye(n)]).ravel(order='F')
        lower = np.concatenate([qp.b, qp.lower])
        upper = np.concatenate([np.full(m, np.inf), qp.upper])
        if self.problem is None:
            self.problem = osqp.OSQP()
            p = self.p_pattern.copy()
            p.data = px
            a = self.a_pattern.copy()
            a.data = ax
            self.problem.setup(p, qp.g, a, lower, upper, **self.settings)
        else:
            self.problem.update(Px=px, Ax=ax, q=qp.g, l=lower, u=upper)
        result = self.problem.solve(raise_error=False)
        if result.info.status_val not in (1, 2):  # solved, solved inaccurate
            return np.full(n, np.nan)
        return np.array(result.x)


class _SLSQP:
    """``scipy.optimize.minimize(method='SLSQP')`` from the previous answer (naive)."""

    def __init__(self) -> None:
        self.x0: np.ndarray | None = None

    def __call__(self, qp: QPInstance) -> np.ndarray:
        from scipy.optimize import Bounds, minimize
        x0 = self.x0
        if x0 is None:
            x0 = np.clip(np.zeros_like(qp.g), qp.lower, qp.upper)
        h, g, a, b = qp.h, qp.g, qp.a, qp.b
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            res = minimize(lambda x: 0.5 * x @ h @ x + g @ x, x0, jac=lambda x: h @ x + g,
                           method='SLSQP', bounds=Bounds(qp.lower, qp.upper),
                           constraints=[{'type': 'ineq', 'fun': lambda x: a @ x - b,
                                         'jac': lambda x: a}])
        self.x0 = np.clip(res.x, qp.lower, qp.upper)
        return res.x if res.success else np.full_like(g, np.nan)


def closed_form_single_row(qp: QPInstance) -> np.ndarray:
    """Return the KKT solution for one CBF row, ignoring the box (exact if the box is slack).

    u₀ = −H⁻¹g; if a·u₀ < b, u = u₀ + H⁻¹aᵀ (b − a·u₀)/(a H⁻¹ aᵀ).
    """
    a = qp.a[0]
    u0 = np.linalg.solve(qp.h, -qp.g)
    gap = qp.b[0] - a @ u0
    if gap <= 0.0:
        return u0
    w = np.linalg.solve(qp.h, a)
    return u0 + w * (gap / (a @ w))


def _solvers(m: int, n: int) -> dict[str, Callable[[QPInstance], np.ndarray]]:
    solvers: dict[str, Callable[[QPInstance], np.ndarray]] = {
        name: _FilterSolver(n, m, name) for name in QP_SOLVERS}
    solvers['proxqp-rebuilt'] = _ProxQPRebuilt()
    solvers['proxqp-defaults'] = _ProxQPDefaults(n, m)
    solvers['daqp-model'] = _DAQPModel(n, m)
    try:
        import osqp  # noqa: F401  (optional: pip install cbf_safety[bench])
        solvers['osqp'] = _OSQP(n, m, tight=False)
        solvers['osqp-tight'] = _OSQP(n, m, tight=True)
    except ModuleNotFoundError:
        pass
    if m <= SLSQP_MAX_ROWS:
        solvers['slsqp'] = _SLSQP()
    if m == 1:
        solvers['kkt'] = closed_form_single_row
    return solvers


# --------------------------------------------------------------------------- measuring


def _rotated(items: dict[str, Any], i: int) -> list[tuple[str, Any]]:
    """Return the items starting at the i-th, cyclically.

    On each instance a different solver goes first: the first to touch an instance's data
    pays its cache misses (measured: of two identical shortcut paths, the first took 6 µs
    longer at the median).
    """
    pairs = list(items.items())
    k = i % len(pairs)
    return pairs[k:] + pairs[:k]


def _us(times_s: list[float]) -> dict[str, float | None]:
    """Median, p99 and max of times in s, as ``median_us``, ``p99_us``, ``max_us``."""
    return spread(times_s, unit='us', scale=1e6)


def bench_qp(m: int, instances: list[QPInstance], quick: bool) -> list[dict[str, Any]]:
    """Part 1 for one m: every solver on every instance, interleaved, against the reference."""
    n = instances[0].h.shape[0]
    # Timed on the feasible instances only (the infeasible ones are the fallback's business,
    # part 2), so that no solver is timed running to its iteration cap.
    solved = [(qp, reference_solution(qp)) for qp in instances]
    infeasible = sum(ref is None for _, ref in solved)
    pairs = [(qp, ref) for qp, ref in solved if ref is not None]
    instances = [qp for qp, _ in pairs]
    references = [ref for _, ref in pairs]
    if not instances:
        return []
    certify = range(0, len(instances), max(1, len(instances) // 50))
    kkt = max((kkt_residual(instances[i], references[i]) for i in certify), default=0.0)
    solvers = _solvers(m, n)
    limits = {name: SLOW_INSTANCES[name][0 if quick else 1] for name in SLOW_INSTANCES}
    times: dict[str, list[float]] = {name: [] for name in solvers}
    errors = {name: 0.0 for name in solvers}
    worst = {name: 0.0 for name in solvers}
    violated = {name: 0 for name in solvers}
    failed = {name: 0 for name in solvers}
    box_binding = 0
    clock = time.perf_counter
    for i, qp in enumerate(instances):
        ref = references[i]
        for name, solve in _rotated(solvers, i):
            if i >= limits.get(name, len(instances)):
                continue
            start = clock()
            x = solve(qp)
            times[name].append(clock() - start)
            if ref is None:
                continue
            if not np.all(np.isfinite(x)):
                failed[name] += 1
                continue
            errors[name] = max(errors[name], float(np.abs(x - ref).max()))
            v = violation(qp, x)
            worst[name] = max(worst[name], v)
            violated[name] += v > FEASIBILITY_TOL
        if ref is not None and m == 1:
            box_binding += bool(np.any(ref - qp.lower < 1e-9) or np.any(qp.upper - ref < 1e-9))
    points, obstacles = QP_SHAPES[m]
    rows = []
    for name in solvers:
        used = len(times[name])
        exact = errors[name] <= EXACT_TOL and violated[name] == 0 and failed[name] == 0
        row = {'part': 'qp', 'solver': name, 'm': m, 'points': points, 'obstacles': obstacles,
               **_us(times[name]), 'max_error': errors[name] if failed[name] < used else None,
               'status': 'exact' if exact else ('failed' if failed[name] else 'inexact'),
               'instances': used, 'infeasible_skipped': infeasible,
               'failed': failed[name], 'violated': violated[name],
               'max_violation': worst[name], 'filter': name in QP_SOLVERS,
               'reference_kkt': kkt}
        if name == 'kkt':
            row['box_binding'] = box_binding
        solve = solvers[name]
        if isinstance(solve, _FilterSolver):
            # Where rows or bounds bind, the unconstrained minimiser is not the answer and a
            # solver runs: those instances' times apart, so the shortcut hides nothing.
            needed = np.array(solve.solved, dtype=bool)
            row['unconstrained_share'] = float(1.0 - needed.mean())
            if needed.any():
                solver_stats = _us([t for t, s in zip(times[name], needed) if s])
                row.update({f'solver_{key}': value for key, value in solver_stats.items()})
        rows.append(row)
    return rows


def bench_step(cycles: list[Cycle], points: int, obstacles: int, capsules: bool = False
               ) -> list[dict[str, Any]]:
    """Part 2 for one shape: the whole filter step per configured solver, interleaved.

    ``capsules``: with the bundled link capsules; the rows' ``capsules`` says how many, and
    ``m`` counts their rows too ((points + capsules) × obstacles).
    """
    filters = {name: _filter(points, obstacles, cycles, name, capsules) for name in QP_SOLVERS}
    links = len(closed_loop.DEFAULT_CAPSULES) if capsules else 0
    clouds = [obstacle_cloud(c, obstacles) for c in cycles]
    times: dict[str, list[float]] = {name: [] for name in filters}
    statuses: dict[str, dict[str, int]] = {name: {} for name in filters}
    clock = time.perf_counter
    for i, (cycle, cloud) in enumerate(zip(cycles, clouds)):
        for name, safety in _rotated(filters, i):
            safety.q[:] = cycle.chain_q
            safety.v[:] = cycle.chain_v
            start = clock()
            command = safety.step(cycle.plan_q, cycle.plan_v, cloud, cycle.u_des)
            times[name].append(clock() - start)
            key = command.result.status.value
            statuses[name][key] = statuses[name].get(key, 0) + 1
    return [{'part': 'filter_step', 'solver': name, 'm': (points + links) * obstacles,
             'points': points, 'capsules': links, 'obstacles': obstacles, **_us(times[name]),
             'max_error': None,
             'status': 'ok', 'instances': len(cycles), 'fallbacks': statuses[name]}
            for name in filters]


def bench_replay(seconds: float) -> dict[str, Any]:
    """Part 3: the closed loop on the bag; time per 250-cycle block and × real time."""
    config = closed_loop.ExperimentConfig()
    _, stamps, log_stamps, positions = _recording_slice(seconds)
    marks: list[tuple[int, float]] = []

    def progress(done: int, total: int) -> None:
        marks.append((done, time.perf_counter()))

    start = time.perf_counter()
    log = closed_loop.run_closed_loop(config, stamps, log_stamps, positions, progress=progress)
    elapsed = time.perf_counter() - start
    blocks = [(t1 - t0) / (c1 - c0) for (c0, t0), (c1, t1) in zip(marks, marks[1:])]
    duration = float(stamps[-1] - stamps[0])
    k = len(config.control_points)
    return {'part': 'replay', 'solver': config.filter.settings.qp_solver, 'm': k,
            'points': k, 'obstacles': 1, **_us(blocks or [elapsed / log.cycles]),
            'max_error': None, 'status': 'ok', 'x_realtime': duration / elapsed,
            'cycles': log.cycles, 'duration_s': duration, 'bag': BAG}
