"""The CBF safety-filter QP on one persistent, warm-started ProxQP (or DAQP) problem.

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

``qp_solver='daqp'`` swaps ProxQP for one persistent ``daqp.Model`` (warm-started from the
previous active set): a dual active-set method whose answer is the exact optimum of its final
active set and which proves infeasibility instead of running to an iteration cap. On QPs
recorded from the experiment (``cbf_safety bench``) it agreed with the reference to 1e-14
and took about half ProxQP's time at m ≤ 64 rows, a fifth at 512.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import proxsuite
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dposv as _cholesky_solve

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.validation import fields_positive

_INF = 1e20  # ProxQP's "no bound"

#: The reason of an OPTIMAL result whose solver stopped at its iteration cap, feasible.
ITERATION_CAP_NOTE = 'iteration cap reached; the feasible answer is used'

#: The QP solvers the filter can use (``SafetyFilterSettings.qp_solver``).
QP_SOLVERS = ('proxqp', 'daqp')


def _within(residual: np.ndarray, scale: np.ndarray, tol: float) -> bool:
    """Whether ‖residual‖ ≤ tol·(1 + ‖scale‖) (False when either is not finite)."""
    return bool(np.vdot(residual, residual) <= tol * tol * (1.0 + np.vdot(scale, scale)))


#: Up to this many entries the smallest is found by Python's ``min`` on a list: for the
#: filter's few rows (n + m ≲ 30) that is several times faster than a numpy reduction.
_FEW = 32


def _lowest(x: np.ndarray) -> float:
    """Return the smallest entry of a non-empty 1-D array (NaN entries: see callers)."""
    if x.shape[0] <= _FEW:
        return min(x.tolist())
    return float(x.min())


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
        qp_solver: ``'proxqp'`` (ProxSuite's dense ProxQP, the default) or ``'daqp'``
            (DAQP, a dual active-set solver: exact, proves infeasibility, and measured about
            twice as fast on this QP shape; ``eps_abs`` is then its primal tolerance).
    """

    eps_abs: float = 1e-9
    max_iter: int = 200
    feasibility_tol: float = 1e-7
    slack_weight: float = 1e6
    slack_linear_weight: float = 1e3
    qp_solver: str = 'proxqp'

    def __post_init__(self) -> None:
        if self.qp_solver not in QP_SOLVERS:
            raise ConfigError(f'qp_solver must be one of {", ".join(QP_SOLVERS)}, '
                              f'got {self.qp_solver!r}')
        fields_positive(self, ('eps_abs', 'feasibility_tol', 'slack_weight',
                               'slack_linear_weight'))
        if int(self.max_iter) < 1:
            raise ConfigError(f'max_iter must be >= 1, got {self.max_iter!r}')


@dataclass(slots=True)  # not frozen: built every cycle, and a frozen __init__ costs 1 µs
class FilterResult:
    """What one call of the filter returns.

    Attributes:
        u: (n,) the command: finite and within the box, always.
        status: the step of the fallback ladder that produced it.
        solve_time_s: wall time of the QP solve(s) of this call, s.
        active_rows: indices of the CBF rows that hold with equality (binding).
        slack: (m,) slack of the relaxed QP (zeros otherwise).
        max_violation: largest violation of a CBF row by u (0 when all hold).
        iterations: solver iterations of this call (all its solves).
        reason: why the filter fell back, empty when OPTIMAL.
        solves: QP solves of this call: 0 when the unconstrained minimiser was the answer,
            more than 1 for a screened QP's rounds and the relaxed QP.
    """

    u: np.ndarray
    status: FilterStatus
    solve_time_s: float
    active_rows: np.ndarray
    slack: np.ndarray
    max_violation: float
    iterations: int
    reason: str = ''
    solves: int = 0


_WARM = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
_COLD = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED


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
        # At its default 1e-4 ProxQP called feasible point-box problems infeasible (measured
        # with H ≈ 0, n ≥ 3); infeasible ones are caught before ProxQP is called.
        self.qp.settings.eps_primal_inf = 1e-10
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
        qp = self.qp
        qp.update(H=h, g=g, C=c, l=lower_c, u=self.upper_c, l_box=lower, u_box=upper)
        qp.solve()
        info = qp.results.info
        if info.status == _SOLVED:
            return qp.results.x.copy(), True, int(info.iter_ext)
        iterations = int(info.iter_ext)
        x, solved, cold_iterations = self._cold(h, g, c, lower_c, lower, upper)
        return x, solved, iterations + cold_iterations

    def _cold(self, h: np.ndarray, g: np.ndarray, c: np.ndarray, lower_c: np.ndarray,
              lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, bool, int]:
        # init() also recomputes the preconditioner, which update() keeps from the last init.
        # The warm start is switched on only after a solve: ProxQP 0.8 crashes when asked to
        # warm-start a problem that has no previous result.
        qp = self.qp
        qp.settings.initial_guess = _COLD
        qp.init(H=h, g=g, C=c, l=lower_c, u=self.upper_c, l_box=lower, u_box=upper)
        qp.solve()
        qp.settings.initial_guess = _WARM
        self.initialized = True
        info = qp.results.info
        return qp.results.x.copy(), info.status == _SOLVED, int(info.iter_ext)

    def reset(self) -> None:
        """Forget the warm start (the next call starts cold)."""
        self.initialized = False


class _DAQP:
    """One persistent DAQP workspace (``daqp.Model``), warm-started from the last active set.

    DAQP is a dual active-set solver: its answer is the exact optimum of the active set it
    stops at, primal feasible to ``primal_tol`` (here ``eps_abs``), and it proves
    infeasibility instead of running to an iteration cap.
    """

    def __init__(self, n: int, m: int, settings: SafetyFilterSettings) -> None:
        import daqp
        self.n, self.m = n, m
        self.model = daqp.Model()
        self.settings = {'primal_tol': settings.eps_abs,
                         'iter_limit': max(int(settings.max_iter), 10 * (n + m))}
        # Simple bounds first (DAQP's convention), then the rows A u ≥ b (no upper bound).
        self.upper_all = np.full(n + m, _DAQP_INF)
        self.lower_all = np.full(n + m, -_DAQP_INF)
        self.initialized = False

    def solve(self, h: np.ndarray, g: np.ndarray, c: np.ndarray, lower_c: np.ndarray,
              lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, bool, int]:
        """Solve and return (x, solved, iterations); retried cold unless proven infeasible."""
        n = self.n
        self.lower_all[:n] = lower
        self.upper_all[:n] = upper
        self.lower_all[n:] = lower_c
        if self.initialized:
            self.model.update(H=h, f=g, A=c, bupper=self.upper_all, blower=self.lower_all)
            x, _, exitflag, info = self.model.solve()
            if exitflag == 1 or exitflag == _DAQP_INFEASIBLE:
                return x, exitflag == 1, int(info['iterations'])
        self.initialized = False
        exitflag, _ = self.model.setup(h, g, c, self.upper_all, self.lower_all)
        if exitflag < 0:  # e.g. a row 0·u ≥ b > 0, found infeasible during setup
            return np.full(n, np.nan), False, 0
        self.model.settings = self.settings
        self.initialized = True
        x, _, exitflag, info = self.model.solve()
        return x, exitflag == 1, int(info['iterations'])

    def reset(self) -> None:
        """Forget the warm start (the next call starts cold)."""
        self.initialized = False


_BACKENDS = {'proxqp': _ProxQP, 'daqp': _DAQP}
_NONE_ACTIVE = np.zeros(0, dtype=np.intp)
_NONE_ACTIVE.setflags(write=False)
_DAQP_INF = 1e30  # DAQP's "no bound"
_DAQP_INFEASIBLE = -1


#: Fewer CBF rows than this are always solved whole (screening would not pay).
SCREEN_MIN_ROWS = 9
#: Rounds of adding violated rows to a screened QP before the whole QP is solved.
SCREEN_ROUNDS = 3
#: The smallest padded problem of a screened solve.
_MIN_CAPACITY = 8


class _Workspace:
    """The solver problems for up to ``rows`` CBF rows: the QP and its relaxed form.

    Fewer rows are padded with inactive ones (0·u ≥ −inf); each problem keeps its own warm
    start.
    """

    def __init__(self, backend: type, n: int, rows: int, settings: SafetyFilterSettings
                 ) -> None:
        self.rows = rows
        self.main = backend(n, rows, settings)
        self.relaxed = backend(n + rows, rows, settings)
        self.c = np.zeros((rows, n))
        self.lower_c = np.full(rows, -_INF)
        self.used = rows
        self.h_relaxed = np.zeros((n + rows, n + rows))
        self.g_relaxed = np.zeros(n + rows)
        self.c_relaxed = np.zeros((rows, n + rows))
        self.c_relaxed[:, n:] = np.eye(rows)
        self.lower_relaxed = np.zeros(n + rows)
        self.upper_relaxed = np.full(n + rows, _INF)

    def load(self, a: np.ndarray, b: np.ndarray) -> None:
        """Put the rows A u ≥ b into the padded problem data."""
        m = a.shape[0]
        self.c[:m] = a
        self.lower_c[:m] = b
        if m != self.used:  # rows beyond m: inactive
            self.c[m:] = 0.0
            self.lower_c[m:] = -_INF
            self.used = m

    def reset(self) -> None:
        """Forget both warm starts."""
        self.main.reset()
        self.relaxed.reset()


class SafetyFilterQP:
    """The safety filter: argmin ½uᵀHu + gᵀu s.t. A u ≥ b, lower ≤ u ≤ upper, with fallbacks.

    The solver problems are built once, for ``n`` inputs and up to ``max_rows`` CBF rows (more
    rows grow them once), and warm-started from the previous solution on every call. Three
    exact shortcuts keep the common cycles cheap:

    - when the unconstrained minimiser −H⁻¹g meets every row and bound it is the answer, and
      no solver runs (most cycles: nothing binds);
    - with ProxQP and many rows the QP is *screened*: solved on the rows the unconstrained
      minimiser violates, then checked against all rows, the violated ones added and solved
      again (at most :data:`SCREEN_ROUNDS` times, then whole). Dropping rows only enlarges
      the feasible set, so an answer that meets every row is the whole QP's optimum, and an
      infeasible screened QP proves the whole one infeasible. ProxQP's iterations touch every
      row (measured at 256 rows: 320 µs median whole, 150 µs screened); DAQP's active set
      touches only the rows it adds, so it gets the whole QP;
    - the relaxed QP of the fallback is screened the same way for both solvers: a row left out
      needs no slack when the answer meets it (its slack would be 0), so the answer is exact.
    """

    def __init__(self, n: int, max_rows: int, settings: SafetyFilterSettings | None = None
                 ) -> None:
        if int(n) < 1 or int(max_rows) < 0:
            raise ConfigError(f'need n >= 1 inputs and max_rows >= 0, got {n}, {max_rows}')
        self.n = int(n)
        self.settings = settings or SafetyFilterSettings()
        self._backend = _BACKENDS[self.settings.qp_solver]
        self._solves = 0
        self._proxqp = self._backend is _ProxQP
        self._workspaces: dict[int, _Workspace] = {}
        self._allocate(max(int(max_rows), 1))

    @property
    def solver(self) -> str:
        """Name of the solver that runs (a key of :data:`QP_SOLVERS`)."""
        return next(name for name, backend in _BACKENDS.items() if backend is self._backend)

    def _allocate(self, m: int) -> None:
        self.max_rows = m
        self._margin = np.zeros(m + 2 * self.n)
        self._margin_squares = 0.0  # Σ margin² of the last _check
        self._rows_lowest = math.inf  # the smallest row margin of the last _check
        self._zeros = np.zeros(m)
        self._zeros.setflags(write=False)  # the slack of every OPTIMAL result, shared
        self._workspace(m)

    def _workspace(self, rows: int) -> _Workspace:
        """Return the padded problems for ``rows`` rows: the whole size, or a power of two."""
        capacity = self.max_rows
        if rows < capacity:
            capacity = min(max(_MIN_CAPACITY, 1 << max(rows - 1, 0).bit_length()), capacity)
        workspace = self._workspaces.get(capacity)
        if workspace is None:
            workspace = self._workspaces[capacity] = _Workspace(self._backend, self.n,
                                                                capacity, self.settings)
        return workspace

    def reset(self) -> None:
        """Drop the warm starts (e.g. after the robot was stopped for a while)."""
        for workspace in self._workspaces.values():
            workspace.reset()

    def solve(self, hessian: ArrayLike, gradient: ArrayLike, a: ArrayLike, b: ArrayLike,
              lower: ArrayLike, upper: ArrayLike,
              stop: ArrayLike | Callable[[], ArrayLike] | None = None,
              relaxed_rows: tuple[ArrayLike, ArrayLike] | None = None) -> FilterResult:
        """Filter one command.

        Args:
            hessian: (n, n) symmetric positive semidefinite task Hessian H.
            gradient: (n,) task gradient g (e.g. −u_des for ‖u − u_des‖², up to scale).
            a: (m, n) CBF rows A.
            b: (m,) right-hand sides b of A u ≥ b.
            lower: (n,) lower bounds on u.
            upper: (n,) upper bounds on u (≥ lower).
            stop: (n,) the strongest stop command for the last fallback, or a function
                returning it (called only when the fallback is reached); default zero.
            relaxed_rows: (A', b') of the same shape as (A, b) to soften in the relaxed QP
                instead of (A, b) (e.g. rows that push an already violated barrier back,
                where its own row has lost its grip); default (A, b).

        Returns:
            The command and how it was obtained; ``u`` is finite and within the box.
        """
        start = time.perf_counter()
        self._solves = 0
        n = self.n
        lower = np.asarray(lower, dtype=float).reshape(n)
        upper = np.asarray(upper, dtype=float).reshape(n)
        a = np.asarray(a, dtype=float).reshape(-1, n)
        b = np.asarray(b, dtype=float).reshape(-1)
        m = a.shape[0]
        if m > self.max_rows:
            self._allocate(m)
        h = np.asarray(hessian, dtype=float).reshape(n, n)
        g = np.asarray(gradient, dtype=float).reshape(n)
        vdot = np.vdot

        # Most cycles nothing binds (measured on the experiment: 92 % of the QPs at m ≤ 8):
        # then the unconstrained minimiser −H⁻¹g, when it meets every row and bound, is the
        # QP's exact optimum, found without calling the solver. A sum of squares (BLAS, no FP
        # warnings) is finite only if every entry is: finite margins a·u − b, u − lower,
        # upper − u at a finite stationary u mean finite A, b and box (an infinite entry
        # gives an infinite or NaN margin), and a stationary u means finite H and g.
        free = self._unconstrained(h, g)
        if free is not None and self._check(free, a, b, lower, upper) <= 0.0:
            if math.isfinite(self._margin_squares):  # (and lower ≤ upper, too)
                return self._result(free, FilterStatus.OPTIMAL, self._margin[:m], b,
                                    self._zeros[:m], 0, start, lowest=self._rows_lowest)
        # Entries beyond ~1e150 overflow the sums and count as non-finite.
        if not math.isfinite(vdot(h, h) + vdot(g, g) + vdot(a, a) + vdot(b, b)
                             + vdot(lower, lower) + vdot(upper, upper)):
            return self._stop(stop, lower, upper, a, b, start, 'non-finite QP data')
        candidates = None  # rows to screen with: those the free minimiser violates
        if free is not None and m >= SCREEN_MIN_ROWS:
            candidates = np.flatnonzero(self._margin[:m] < 0.0)
        if (lower > upper).any():
            raise ConfigError('the box of the safety filter is empty (lower > upper)')

        # ProxQP runs to its iteration cap on an infeasible QP: a row that no input in the
        # box can meet is caught first, in O(mn). DAQP proves infeasibility itself, quickly.
        if self._proxqp and self._hopeless(a, b, lower, upper):
            reason = self._hopeless_reason(a, b, lower, upper)
        else:
            x, solved, iterations, violation = self._solve_main(
                h, g, a, b, lower, upper, candidates if self._proxqp else None)
            if violation <= self.settings.feasibility_tol:
                # Solved, or stopped at the iteration cap at a point that meets every row and
                # bound (measured: ProxQP did, 1e-9 short of its dual tolerance): a safe
                # command, used, and said so.
                note = '' if solved else ITERATION_CAP_NOTE
                return self._result(x, FilterStatus.OPTIMAL, self._margin[:m], b,
                                    self._zeros[:m], iterations, start, note)
            if not solved:
                reason = self._hopeless_reason(a, b, lower, upper) or 'QP infeasible'
            else:
                reason = f'QP answer violates rows by {violation:.2e}'

        a_soft, b_soft = a, b
        if relaxed_rows is not None:
            a_rel = np.asarray(relaxed_rows[0], dtype=float).reshape(m, n)
            b_rel = np.asarray(relaxed_rows[1], dtype=float).reshape(m)
            if np.isfinite(a_rel).all() and np.isfinite(b_rel).all():
                a_soft, b_soft = a_rel, b_rel
        soft_candidates = None
        if free is not None and m >= SCREEN_MIN_ROWS:
            soft_candidates = np.flatnonzero(a_soft @ free < b_soft)
        u, slack, iterations, ok = self._solve_relaxed(h, g, a_soft, b_soft, lower, upper,
                                                       soft_candidates)
        if ok:
            return self._result(u, FilterStatus.RELAXED, a @ u - b, b, slack, iterations,
                                start, reason)
        return self._stop(stop, lower, upper, a, b, start, reason + '; relaxed QP failed')

    def _unconstrained(self, h: np.ndarray, g: np.ndarray) -> np.ndarray | None:
        """Return the unconstrained minimiser u = −H⁻¹g, or None when H is not definite.

        If u meets every row and bound it is the QP's optimum (the objective is convex and u
        is stationary).
        """
        _, u, info = _cholesky_solve(h, g)  # LAPACK dposv: H = LLᵀ, then u = H⁻¹g
        if info != 0:  # H not positive definite
            return None
        np.negative(u, out=u)
        # A nearly singular H gives an inaccurate u: accept it only when stationary.
        residual = h @ u
        residual += g
        if not _within(residual, g, self.settings.feasibility_tol):
            return None
        return u

    @staticmethod
    def _screened(candidates: np.ndarray | None,
                  solve_rows: Callable[[np.ndarray | None], tuple[Any, int, bool]],
                  violated_rows: Callable[[Any], np.ndarray]
                  ) -> tuple[Any, np.ndarray | None, int]:
        """Solve on a growing row set: ``candidates``, plus the rows each answer breaks.

        ``solve_rows(rows)`` solves on those rows (None: all) and returns (result,
        iterations, done); ``violated_rows(result)`` lists the rows the result breaks. After
        :data:`SCREEN_ROUNDS` screened solves the whole problem is solved.

        Returns:
            (the last result, the rows it was solved on, iterations of all solves).
        """
        rows, rounds, total = candidates, 0, 0
        while True:
            rounds += 1
            result, iterations, done = solve_rows(rows)
            total += iterations
            if done or rows is None:
                return result, rows, total
            missing = np.setdiff1d(violated_rows(result), rows)
            if not missing.size:  # the broken rows were in the QP: the solver's error
                return result, rows, total
            rows = np.union1d(rows, missing) if rounds < SCREEN_ROUNDS else None

    def _solve_main(self, h: np.ndarray, g: np.ndarray, a: np.ndarray, b: np.ndarray,
                    lower: np.ndarray, upper: np.ndarray, candidates: np.ndarray | None
                    ) -> tuple[np.ndarray, bool, int, float]:
        """Solve the QP, screened on ``candidates`` when given.

        Returns (x, solver said solved, iterations, largest violation of any row or bound),
        with the margins of x in ``self._margin``.
        """
        m, tol = a.shape[0], self.settings.feasibility_tol

        def solve_rows(rows: np.ndarray | None) -> tuple[Any, int, bool]:
            a_sel, b_sel = (a, b) if rows is None else (a[rows], b[rows])
            workspace = self._workspace(a_sel.shape[0])
            workspace.load(a_sel, b_sel)
            x, solved, iterations = workspace.main.solve(h, g, workspace.c, workspace.lower_c,
                                                         lower, upper)
            self._solves += 1
            violation = self._check(x, a, b, lower, upper)
            # Infeasible on fewer rows is infeasible on all of them: done either way.
            return (x, solved, violation, workspace), iterations, violation <= tol or not solved

        (x, solved, violation, workspace), _, total = self._screened(
            candidates, solve_rows, lambda _: np.flatnonzero(self._margin[:m] < -tol))
        if violation > tol:
            workspace.main.reset()
        return x, solved, total, violation

    def _solve_relaxed(self, h: np.ndarray, g: np.ndarray, a_soft: np.ndarray,
                       b_soft: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                       candidates: np.ndarray | None
                       ) -> tuple[np.ndarray, np.ndarray, int, bool]:
        """Solve the relaxed QP on the soft rows A' u + s ≥ b', screened on ``candidates``.

        Returns (u clipped into the box, slack per row in units of the row, iterations, ok).
        """
        m, tol = a_soft.shape[0], self.settings.feasibility_tol

        def solve_rows(rows: np.ndarray | None) -> tuple[Any, int, bool]:
            a_sel, b_sel = (a_soft, b_soft) if rows is None else (a_soft[rows], b_soft[rows])
            u, slack_sel, iterations, ok = self._relaxed_once(h, g, a_sel, b_sel, lower, upper)
            return (u, slack_sel, ok), iterations, not ok

        (u, slack_sel, ok), rows, total = self._screened(
            candidates, solve_rows, lambda result: np.flatnonzero(a_soft @ result[0] - b_soft
                                                                  < -tol))
        if rows is None:
            return u, slack_sel, total, ok
        slack = np.zeros(m)
        slack[rows] = slack_sel
        return u, slack, total, ok

    def _relaxed_once(self, h: np.ndarray, g: np.ndarray, a: np.ndarray, b: np.ndarray,
                      lower: np.ndarray, upper: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, int, bool]:
        n, m = self.n, a.shape[0]
        workspace = self._workspace(m)
        workspace.load(a, b)
        rows = workspace.rows
        # Slack first, task a distant second: the task is scaled *down* (rather than the slack
        # up) so the objective stays of order ‖s‖² and ProxQP's duality-gap test stays usable.
        # The task's scale is its Hessian's, or, for a (nearly) linear task, a thousandth of
        # its gradient's: a zero H must not blow the linear term up by 1e12 (ProxQP then
        # fails the relaxed QP outright).
        reference = max(float(np.abs(np.diag(h)).max()), 1e-3 * float(np.abs(g).max()), 1e-12)
        task_scale = 1.0 / (reference * self.settings.slack_weight)
        hr, gr = workspace.h_relaxed, workspace.g_relaxed
        hr[:n, :n] = h * task_scale
        hr[n:, n:] = 0.0
        hr[range(n, n + rows), range(n, n + rows)] = 1.0
        gr[:n] = g * task_scale
        gr[n:] = self.settings.slack_linear_weight / self.settings.slack_weight
        # Each softened row is scaled to unit norm, so every slack is in units of u: a row
        # with a small gain (a barrier near its boundary) is not the cheap one to break.
        norms = np.linalg.norm(workspace.c, axis=1)
        row_scale = np.where(norms > 1e-12, 1.0 / np.maximum(norms, 1e-12), 1.0)
        workspace.c_relaxed[:, :n] = workspace.c * row_scale[:, None]
        lower_c = np.where(workspace.lower_c > -_INF, workspace.lower_c * row_scale, -_INF)
        workspace.lower_relaxed[:n] = lower
        workspace.upper_relaxed[:n] = upper
        x, solved, iterations = workspace.relaxed.solve(
            hr, gr, workspace.c_relaxed, lower_c, workspace.lower_relaxed,
            workspace.upper_relaxed)
        self._solves += 1
        u, slack = x[:n], np.maximum(x[n:n + m], 0.0) / row_scale[:m]
        # The rows are soft here: any finite answer, clipped into the box, is a valid command,
        # even one the solver did not certify (ProxQP at its iteration cap may sit slightly
        # outside the box); it is never worse than the stop.
        ok = bool(np.isfinite(x).all())
        if not ok:
            workspace.relaxed.reset()
        return np.clip(u, lower, upper), slack, iterations, ok

    def _hopeless(self, a: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray
                  ) -> bool:
        """Whether some row a·u ≥ b cannot be met by any u in the box."""
        reach = np.maximum(a * lower, a * upper).sum(axis=1)
        return bool((reach < b - self.settings.feasibility_tol).any())

    def _hopeless_reason(self, a: np.ndarray, b: np.ndarray, lower: np.ndarray,
                         upper: np.ndarray) -> str:
        reach = np.maximum(a * lower, a * upper).sum(axis=1)
        hopeless = np.flatnonzero(reach < b - self.settings.feasibility_tol)
        if hopeless.size:
            return f'QP infeasible: row {int(hopeless[0])} cannot be met within the limits'
        return ''

    def _stop(self, stop: ArrayLike | Callable[[], ArrayLike] | None, lower: np.ndarray,
              upper: np.ndarray, a: np.ndarray, b: np.ndarray, start: float, reason: str
              ) -> FilterResult:
        if callable(stop):
            stop = stop()
        stop_u = np.zeros(self.n) if stop is None else np.asarray(stop, dtype=float).reshape(
            self.n)
        # Clip to the bounds that are finite (a NaN or infinite bound clips nothing).
        u = np.where(np.isfinite(stop_u), stop_u, 0.0)
        u = np.where(np.isfinite(lower), np.maximum(u, lower), u)
        u = np.where(np.isfinite(upper), np.minimum(u, upper), u)
        finite = np.all(np.isfinite(a), axis=1) & np.isfinite(b)
        a, b = a[finite], b[finite]
        return self._result(u, FilterStatus.STOP, a @ u - b, b, np.zeros(finite.shape[0]), 0,
                            start, reason)

    def _check(self, u: np.ndarray, a: np.ndarray, b: np.ndarray, lower: np.ndarray,
               upper: np.ndarray) -> float:
        """Return the largest violation of a row or bound by u (inf if u is not finite).

        Leaves the margins a·u − b, u − lower, upper − u in ``self._margin[:m + 2n]``.
        """
        m, n = a.shape[0], self.n
        margin = self._margin
        rows = margin[:m]
        np.matmul(a, u, out=rows)
        rows -= b
        np.subtract(u, lower, out=margin[m:m + n])
        np.subtract(upper, u, out=margin[m + n:m + 2 * n])
        margins = margin[:m + 2 * n]
        # The sum of squares (BLAS, no FP warnings) is NaN when some margin is (u not
        # finite), inf when some margin is infinite or beyond ~1e154; kept for the caller's
        # finiteness test.
        squares = self._margin_squares = float(np.vdot(margins, margins))
        if squares != squares:
            self._rows_lowest = math.nan
            return math.inf
        if m + 2 * n <= _FEW:  # one list, two Python mins: faster than numpy's for few
            values = margins.tolist()
            rows_lowest = min(values[:m]) if m else math.inf
            box_lowest = min(values[m:])
        else:
            rows_lowest = float(rows.min()) if m else math.inf
            box_lowest = float(margin[m:m + 2 * n].min())
        self._rows_lowest = rows_lowest  # for _result of this u
        return -min(rows_lowest, box_lowest)

    def _result(self, u: np.ndarray, status: FilterStatus, residual: np.ndarray, b: np.ndarray,
                slack: np.ndarray, iterations: int, start: float, reason: str = '',
                lowest: float | None = None) -> FilterResult:
        """Build the result; ``lowest``: min(residual) when the caller knows it already."""
        if residual.shape[0]:
            if lowest is None:
                lowest = _lowest(residual)
            violation = max(0.0, -lowest)
            # A row is active within 1e-6 (1 + |b|); usually none is: one bound (‖b‖ ≥ |b_i|)
            # tells.
            if lowest > 1e-6 * (1.0 + math.sqrt(np.vdot(b, b))):
                active = _NONE_ACTIVE
            else:
                active = np.flatnonzero(residual <= 1e-6 * (1.0 + np.abs(b)))
        else:
            active, violation = _NONE_ACTIVE, 0.0
        return FilterResult(u=u, status=status, solve_time_s=time.perf_counter() - start,
                            active_rows=active, slack=slack, max_violation=violation,
                            iterations=iterations, reason=reason,
                            solves=self._solves)
