"""The CBF safety-filter QP on one persistent, warm-started ProxQP problem.

Solves the QPs of eqs. (3), (8), (12) and (18), written in the common form

    u* = argmin ½ uᵀH u + gᵀu   s.t.   A u ≥ b  (stacked CBF rows),   lower ≤ u ≤ upper,

where each barrier contributes rows ``A u ≥ b`` (see :mod:`cbf_safety.core.barriers`) and the
box carries the input, joint-velocity and joint-acceleration limits. When the QP has no
solution the filter falls back in a fixed ladder and says which step it took:

1. ``RELAXED``: the same QP with every barrier row, scaled to unit norm, softened by a
   slack s ≥ 0 (``A u + s ≥ b``) penalised far above the task, the box kept hard. It is
   always feasible and drives the barriers toward safety as fast as the limits allow (e.g.
   moves the robot away from an obstacle that keeps coming), rather than only braking.
2. ``STOP``: if even that fails, the caller's strongest stop (e.g. −q̇/dt), clipped to the box.

The answer is checked, not trusted. Measured on this problem shape (n = 6, 8 rows, random
feasible instances against DAQP's exact active-set solution): ProxQP at its default
tolerances (eps_abs = 1e-5, no duality-gap test) stopped at strictly feasible but suboptimal
points, up to 1e-1 away from the optimum; at eps_abs = 1e-9 without the duality-gap test still
1.5e-4 away; with the duality-gap test at 1e-9 it agreed to 4e-9. A warm start from an
unrelated previous problem sometimes ran to the iteration cap, so a failed warm-started solve
is retried cold before the QP is declared infeasible. Every returned solution is verified
against every row and bound.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass

import numpy as np
import proxsuite
from numpy.typing import ArrayLike

from cbf_safety.core.errors import ConfigError

_INF = 1e20  # ProxQP's "no bound"


class FilterStatus(enum.Enum):
    """Which step of the fallback ladder produced the command."""

    OPTIMAL = 'optimal'
    RELAXED = 'relaxed'
    STOP = 'stop'


@dataclass(frozen=True)
class SafetyFilterSettings:
    """Solver settings of the filter.

    Attributes:
        eps_abs: ProxQP absolute tolerance on the primal and dual residuals and on the
            duality gap (its default 1e-5, without a gap test, is too loose: module doc).
        max_iter: ProxQP iteration cap per solve.
        feasibility_tol: largest row or bound violation accepted in a returned solution.
        slack_weight: weight of ½‖s‖² in the relaxed QP, relative to the largest diagonal
            entry of H (so "far above the task" whatever the task's scale).
        slack_linear_weight: weight of Σs (exact-penalty part) in the relaxed QP, relative
            to the same scale: rows that can be met exactly are met exactly.
    """

    eps_abs: float = 1e-9
    max_iter: int = 200
    feasibility_tol: float = 1e-7
    slack_weight: float = 1e6
    slack_linear_weight: float = 1e3

    def __post_init__(self) -> None:
        for name in ('eps_abs', 'feasibility_tol', 'slack_weight', 'slack_linear_weight'):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ConfigError(f'{name} must be a finite number > 0, got {value!r}')
        if int(self.max_iter) < 1:
            raise ConfigError(f'max_iter must be >= 1, got {self.max_iter!r}')


@dataclass(frozen=True)
class FilterResult:
    """What one call of the filter returns.

    Attributes:
        u: (n,) the command: finite and within the box, always.
        status: the step of the fallback ladder that produced it.
        solve_time_s: wall time of the QP solve(s) of this call, s.
        active_rows: indices of the CBF rows that hold with equality (binding).
        slack: (m,) slack of the relaxed QP (zeros otherwise).
        max_violation: largest violation of a CBF row by u (0 when all hold).
        iterations: ProxQP iterations of the accepted solve.
        reason: why the filter fell back, empty when OPTIMAL.
    """

    u: np.ndarray
    status: FilterStatus
    solve_time_s: float
    active_rows: np.ndarray
    slack: np.ndarray
    max_violation: float
    iterations: int
    reason: str = ''


class _ProxQP:
    """One persistent dense ProxQP problem with box constraints, warm-started between calls."""

    def __init__(self, n: int, m: int, settings: SafetyFilterSettings) -> None:
        self.n, self.m = n, m
        self.qp = proxsuite.proxqp.dense.QP(n, 0, m, True)
        self.qp.settings.eps_abs = settings.eps_abs
        self.qp.settings.eps_rel = 0.0
        self.qp.settings.check_duality_gap = True
        self.qp.settings.eps_duality_gap_abs = settings.eps_abs
        self.qp.settings.eps_duality_gap_rel = 0.0
        self.qp.settings.max_iter = int(settings.max_iter)
        self.qp.settings.verbose = False
        self.upper_c = np.full(m, _INF)
        self.initialized = False

    def solve(self, h: np.ndarray, g: np.ndarray, c: np.ndarray, lower_c: np.ndarray,
              lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, bool, int]:
        """Solve and return (x, solver said solved, iterations).

        Warm-started from the previous result after the first call; a warm-started solve
        that does not converge is retried once from a cold start.
        """
        if not self.initialized:
            return self._cold(h, g, c, lower_c, lower, upper)
        self.qp.update(H=h, g=g, C=c, l=lower_c, u=self.upper_c, l_box=lower, u_box=upper)
        self.qp.settings.initial_guess = (
            proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT)
        x, solved, iterations = self._run()
        if solved:
            return x, solved, iterations
        x, solved, cold_iterations = self._cold(h, g, c, lower_c, lower, upper)
        return x, solved, iterations + cold_iterations

    def _cold(self, h: np.ndarray, g: np.ndarray, c: np.ndarray, lower_c: np.ndarray,
              lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, bool, int]:
        # init() also recomputes the preconditioner, which update() keeps from the last init.
        self.qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        self.qp.init(H=h, g=g, C=c, l=lower_c, u=self.upper_c, l_box=lower, u_box=upper)
        self.initialized = True
        return self._run()

    def _run(self) -> tuple[np.ndarray, bool, int]:
        self.qp.solve()
        info = self.qp.results.info
        solved = info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        return self.qp.results.x.copy(), solved, int(info.iter_ext)

    def reset(self) -> None:
        """Forget the warm start (the next call starts cold)."""
        self.initialized = False


class SafetyFilterQP:
    """The safety filter: argmin ½uᵀHu + gᵀu s.t. A u ≥ b, lower ≤ u ≤ upper, with fallbacks.

    The ProxQP problems are built once for ``n`` inputs and up to ``max_rows`` CBF rows (fewer
    rows are padded with inactive ones, more grow the problem once) and warm-started from the
    previous solution on every call.
    """

    def __init__(self, n: int, max_rows: int, settings: SafetyFilterSettings | None = None
                 ) -> None:
        if int(n) < 1 or int(max_rows) < 0:
            raise ConfigError(f'need n >= 1 inputs and max_rows >= 0, got {n}, {max_rows}')
        self.n = int(n)
        self.settings = settings or SafetyFilterSettings()
        self._allocate(max(int(max_rows), 1))

    def _allocate(self, m: int) -> None:
        n = self.n
        self.max_rows = m
        self._main = _ProxQP(n, m, self.settings)
        self._relaxed = _ProxQP(n + m, m, self.settings)
        self._c = np.zeros((m, n))
        self._l = np.full(m, -_INF)
        self._h_relaxed = np.zeros((n + m, n + m))
        self._g_relaxed = np.zeros(n + m)
        self._c_relaxed = np.zeros((m, n + m))
        self._c_relaxed[:, n:] = np.eye(m)
        self._lower_relaxed = np.zeros(n + m)
        self._upper_relaxed = np.full(n + m, _INF)

    def reset(self) -> None:
        """Drop the warm starts (e.g. after the robot was stopped for a while)."""
        self._main.reset()
        self._relaxed.reset()

    def solve(self, hessian: ArrayLike, gradient: ArrayLike, a: ArrayLike, b: ArrayLike,
              lower: ArrayLike, upper: ArrayLike, stop: ArrayLike | None = None,
              relaxed_rows: tuple[ArrayLike, ArrayLike] | None = None) -> FilterResult:
        """Filter one command.

        Args:
            hessian: (n, n) symmetric positive semidefinite task Hessian H.
            gradient: (n,) task gradient g (e.g. −u_des for ‖u − u_des‖², up to scale).
            a: (m, n) CBF rows A.
            b: (m,) right-hand sides b of A u ≥ b.
            lower: (n,) lower bounds on u.
            upper: (n,) upper bounds on u (≥ lower).
            stop: (n,) the strongest stop command for the last fallback; default zero.
            relaxed_rows: (A', b') of the same shape as (A, b) to soften in the relaxed QP
                instead of (A, b) (e.g. rows that push an already violated barrier back,
                where its own row has lost its grip); default (A, b).

        Returns:
            The command and how it was obtained; ``u`` is finite and within the box.
        """
        start = time.perf_counter()
        n = self.n
        lower = np.asarray(lower, dtype=float).reshape(n)
        upper = np.asarray(upper, dtype=float).reshape(n)
        if np.any(lower > upper):
            raise ConfigError('the box of the safety filter is empty (lower > upper)')
        a = np.asarray(a, dtype=float).reshape(-1, n)
        b = np.asarray(b, dtype=float).reshape(-1)
        m = a.shape[0]
        if m > self.max_rows:
            self._allocate(m)
        stop_u = np.zeros(n) if stop is None else np.asarray(stop, dtype=float).reshape(n)
        h = np.asarray(hessian, dtype=float).reshape(n, n)
        g = np.asarray(gradient, dtype=float).reshape(n)
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(g)) and np.all(np.isfinite(a))
                and np.all(np.isfinite(b)) and np.all(np.isfinite(lower))
                and np.all(np.isfinite(upper))):
            return self._stop(stop_u, lower, upper, a, b, start, 'non-finite QP data')

        self._c[:m] = a
        self._c[m:] = 0.0
        self._l[:m] = b
        self._l[m:] = -_INF
        # A row that no input in the box can meet makes the QP infeasible: caught here in
        # O(mn) instead of by ProxQP running to its iteration cap.
        reach = np.maximum(a * lower, a * upper).sum(axis=1)
        hopeless = np.flatnonzero(reach < b - self.settings.feasibility_tol)
        if hopeless.size:
            reason = f'QP infeasible: row {int(hopeless[0])} cannot be met within the limits'
        else:
            x, solved, iterations = self._main.solve(h, g, self._c, self._l, lower, upper)
            violation = self._violation(x, a, b, lower, upper)
            if solved and violation <= self.settings.feasibility_tol:
                return self._result(x, FilterStatus.OPTIMAL, a, b, np.zeros(m), iterations,
                                    start)
            reason = ('QP infeasible' if not solved
                      else f'QP answer violates rows by {violation:.2e}')
            self._main.reset()

        if relaxed_rows is not None:
            a_soft = np.asarray(relaxed_rows[0], dtype=float).reshape(m, n)
            b_soft = np.asarray(relaxed_rows[1], dtype=float).reshape(m)
            if np.all(np.isfinite(a_soft)) and np.all(np.isfinite(b_soft)):
                self._c[:m] = a_soft
                self._l[:m] = b_soft
        u, slack, iterations, ok = self._solve_relaxed(h, g, a, b, lower, upper)
        if ok:
            return self._result(u, FilterStatus.RELAXED, a, b, slack, iterations, start, reason)
        return self._stop(stop_u, lower, upper, a, b, start, reason + '; relaxed QP failed')

    def _solve_relaxed(self, h: np.ndarray, g: np.ndarray, a: np.ndarray, b: np.ndarray,
                       lower: np.ndarray, upper: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, int, bool]:
        n, m = self.n, a.shape[0]
        # Slack first, task a distant second: the task is scaled *down* (rather than the slack
        # up) so the objective stays of order ‖s‖² and ProxQP's duality-gap test stays usable.
        task_scale = 1.0 / (max(float(np.max(np.abs(np.diag(h)))), 1e-12)
                            * self.settings.slack_weight)
        hr, gr = self._h_relaxed, self._g_relaxed
        hr[:n, :n] = h * task_scale
        hr[n:, n:] = 0.0
        hr[range(n, n + self.max_rows), range(n, n + self.max_rows)] = 1.0
        gr[:n] = g * task_scale
        gr[n:] = self.settings.slack_linear_weight / self.settings.slack_weight
        # Each softened row is scaled to unit norm, so every slack is in units of u: a row
        # with a small gain (a barrier near its boundary) is not the cheap one to break.
        norms = np.linalg.norm(self._c, axis=1)
        row_scale = np.where(norms > 1e-12, 1.0 / np.maximum(norms, 1e-12), 1.0)
        self._c_relaxed[:, :n] = self._c * row_scale[:, None]
        lower_c = np.where(self._l > -_INF, self._l * row_scale, -_INF)
        self._lower_relaxed[:n] = lower
        self._upper_relaxed[:n] = upper
        x, solved, iterations = self._relaxed.solve(hr, gr, self._c_relaxed, lower_c,
                                                    self._lower_relaxed, self._upper_relaxed)
        u, slack = x[:n], np.maximum(x[n:n + m], 0.0) / row_scale[:m]
        in_box = np.all(u >= lower - self.settings.feasibility_tol) and np.all(
            u <= upper + self.settings.feasibility_tol)
        ok = bool(solved and in_box and np.all(np.isfinite(x)))
        if not ok:
            self._relaxed.reset()
        return np.clip(u, lower, upper), slack, iterations, ok

    def _stop(self, stop_u: np.ndarray, lower: np.ndarray, upper: np.ndarray, a: np.ndarray,
              b: np.ndarray, start: float, reason: str) -> FilterResult:
        lo = np.where(np.isfinite(lower), lower, 0.0)
        hi = np.where(np.isfinite(upper), upper, 0.0)
        u = np.clip(np.where(np.isfinite(stop_u), stop_u, 0.0), lo, hi)
        finite = np.all(np.isfinite(a), axis=1) & np.isfinite(b)
        return self._result(u, FilterStatus.STOP, a[finite], b[finite], np.zeros(a.shape[0]), 0,
                            start, reason)

    def _violation(self, u: np.ndarray, a: np.ndarray, b: np.ndarray, lower: np.ndarray,
                   upper: np.ndarray) -> float:
        if not np.all(np.isfinite(u)):
            return np.inf
        worst = max(float(np.max(lower - u, initial=0.0)), float(np.max(u - upper, initial=0.0)))
        if a.shape[0]:
            worst = max(worst, float(np.max(b - a @ u, initial=0.0)))
        return worst

    def _result(self, u: np.ndarray, status: FilterStatus, a: np.ndarray, b: np.ndarray,
                slack: np.ndarray, iterations: int, start: float, reason: str = ''
                ) -> FilterResult:
        residual = a @ u - b if a.shape[0] else np.zeros(0)
        tol = 1e-6 * (1.0 + np.abs(b))
        active = np.flatnonzero(residual <= tol)
        violation = float(np.max(-residual, initial=0.0))
        return FilterResult(u=u, status=status, solve_time_s=time.perf_counter() - start,
                            active_rows=active, slack=slack, max_violation=violation,
                            iterations=iterations, reason=reason)
