"""The ProxQP safety filter: exact where it should be, never NaN, and a defined fallback."""

import daqp
import numpy as np
import pytest

from cbf_safety.core import safety_filter
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.safety_filter import (QP_SOLVERS, SCREEN_MIN_ROWS, FilterStatus,
                                           SafetyFilterQP, SafetyFilterSettings)


def _exact(h, g, a, b, lower, upper) -> np.ndarray:
    """The reference: DAQP, an exact dual active-set solver."""
    m = a.shape[0]
    x, _, exitflag, _ = daqp.solve(h, g, a, np.concatenate([upper, np.full(m, 1e30)]),
                                   np.concatenate([lower, b]), primal_tol=1e-12)
    assert exitflag == 1
    return np.asarray(x)


def test_returns_u_des_unchanged_when_nothing_binds() -> None:
    """Eq. (3): with slack rows and a roomy box, u* = u_des (to solver precision)."""
    qp = SafetyFilterQP(n=3, max_rows=2)
    u_des = np.array([0.5, -1.0, 2.0])
    a = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    b = a @ u_des - 1.0
    result = qp.solve(np.eye(3), -u_des, a, b, -np.full(3, 10.0), np.full(3, 10.0))
    assert result.status is FilterStatus.OPTIMAL
    np.testing.assert_allclose(result.u, u_des, atol=1e-8)
    assert result.active_rows.size == 0 and result.max_violation == 0.0


def test_binding_row_is_met_to_1e7_and_reported_active() -> None:
    """A binding CBF row holds to 1e-7 and its index is in active_rows."""
    qp = SafetyFilterQP(n=2, max_rows=3)
    u_des = np.array([1.0, 1.0])
    a = np.array([[-1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    b = np.array([-0.2, -5.0, -5.0])  # u0 <= 0.2 binds, the others do not
    result = qp.solve(np.eye(2), -u_des, a, b, -np.full(2, 10.0), np.full(2, 10.0))
    assert result.status is FilterStatus.OPTIMAL
    assert np.all(a @ result.u - b >= -1e-7)
    np.testing.assert_allclose(result.u, [0.2, 1.0], atol=1e-7)
    assert list(result.active_rows) == [0]


@pytest.mark.parametrize('m', [1, 8, 32])
def test_matches_exact_solver_on_random_feasible_problems(m: int) -> None:
    """On 200 random feasible problems per size, warm-started, |x − x_ref| ≤ 1e-6."""
    rng = np.random.default_rng(m)
    n = 6
    qp = SafetyFilterQP(n=n, max_rows=m)
    worst = 0.0
    for _ in range(200):
        jac = rng.normal(size=(6, n))
        h = jac.T @ jac + 0.1 * np.eye(n)
        g = -h @ (3.0 * rng.normal(size=n))
        x0 = rng.normal(size=n)  # a feasible point, so the problem is feasible
        a = rng.normal(size=(m, n))
        b = a @ x0 - rng.uniform(0.0, 2.0, m)
        lower, upper = np.minimum(x0, -5.0) - 0.1, np.maximum(x0, 5.0) + 0.1
        result = qp.solve(h, g, a, b, lower, upper)
        assert result.status is FilterStatus.OPTIMAL
        assert np.all(a @ result.u - b >= -1e-7)
        worst = max(worst, float(np.max(np.abs(result.u - _exact(h, g, a, b, lower, upper)))))
    assert worst <= 1e-6


def test_infeasible_rows_fall_back_to_the_relaxed_qp() -> None:
    """Contradicting rows: RELAXED, box kept, the violation shared as the slack says."""
    qp = SafetyFilterQP(n=2, max_rows=2)
    a = np.array([[1.0, 0.0], [-1.0, 0.0]])
    b = np.array([1.0, 1.0])  # u0 ≥ 1 and u0 ≤ −1
    result = qp.solve(np.eye(2), np.array([0.0, -0.5]), a, b, -np.full(2, 3.0), np.full(2, 3.0))
    assert result.status is FilterStatus.RELAXED and result.reason
    # u0 is set by the slack (far above the task), u1 by the task alone, only to ~1e-3:
    # the relaxed QP scales the task down by 1e6 and its tolerance is absolute.
    assert result.u[0] == pytest.approx(0.0, abs=1e-6)
    assert result.u[1] == pytest.approx(0.5, abs=1e-3)
    np.testing.assert_allclose(result.slack, [1.0, 1.0], atol=1e-6)


def test_relaxed_qp_pushes_to_the_limit_not_just_brakes() -> None:
    """A row the box cannot meet: the relaxed QP goes as far as the box allows toward it."""
    qp = SafetyFilterQP(n=3, max_rows=1)
    a = np.array([[1.0, 1.0, 0.0]])
    b = np.array([50.0])  # needs u0 + u1 ≥ 50, the box allows 20
    result = qp.solve(np.eye(3), np.array([1.0, 1.0, 1.0]), a, b, -np.full(3, 10.0),
                      np.full(3, 10.0), stop=np.zeros(3))
    assert result.status is FilterStatus.RELAXED
    np.testing.assert_allclose(result.u[:2], [10.0, 10.0], atol=1e-6)
    assert np.all(np.abs(result.u) <= 10.0 + 1e-9)


def test_relaxed_slack_is_measured_in_units_of_u() -> None:
    """Rows scaled to unit norm: a weak row (small gain) is not the cheap one to break.

    u ≥ 2.0554 (gain 4e-4, a barrier near its boundary) against u ≤ 2.0039 (gain 1): the
    relaxed answer splits the difference in u instead of giving up the weak row.
    """
    qp = SafetyFilterQP(n=1, max_rows=2)
    gain = 4e-4
    a = np.array([[gain], [-1.0]])
    b = np.array([gain * 2.0554, -2.0039])
    result = qp.solve(np.eye(1), np.array([1.0]), a, b, -np.full(1, 5.0), np.full(1, 5.0))
    assert result.status is FilterStatus.RELAXED
    assert 2.0039 - 1e-6 <= result.u[0] <= 2.0554 + 1e-6


def test_relaxed_rows_replace_the_softened_rows() -> None:
    """relaxed_rows are what the relaxed QP softens (e.g. "accelerate away" rows)."""
    qp = SafetyFilterQP(n=1, max_rows=1)
    a, b = np.array([[0.0]]), np.array([1.0])  # a row no input can meet
    result = qp.solve(np.eye(1), np.zeros(1), a, b, -np.ones(1), np.ones(1),
                      relaxed_rows=(np.array([[1.0]]), np.array([5.0])))
    assert result.status is FilterStatus.RELAXED
    assert result.u[0] == pytest.approx(1.0, abs=1e-6)  # as far as the box allows


def test_non_finite_data_gives_the_stop_never_nan() -> None:
    """A NaN in the QP data: the clipped stop command, reported as STOP, no NaN."""
    qp = SafetyFilterQP(n=2, max_rows=1)
    stop = np.array([-50.0, 0.3])
    result = qp.solve(np.eye(2), np.array([np.nan, 0.0]), np.array([[1.0, 0.0]]),
                      np.array([0.0]), -np.ones(2), np.ones(2), stop=stop)
    assert result.status is FilterStatus.STOP and 'non-finite' in result.reason
    np.testing.assert_allclose(result.u, [-1.0, 0.3])


def test_recovers_after_a_fallback_and_grows_for_more_rows() -> None:
    """After an infeasible call the next feasible one is OPTIMAL again; more rows than
    max_rows grow the problem instead of failing."""
    qp = SafetyFilterQP(n=2, max_rows=1)
    box = (-np.ones(2), np.ones(2))
    assert qp.solve(np.eye(2), np.zeros(2), np.array([[1.0, 0.0]]), np.array([5.0]),
                    *box).status is FilterStatus.RELAXED
    a = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    result = qp.solve(np.eye(2), np.array([1.0, 1.0]), a, np.array([0.0, 0.0, 0.5]), *box)
    assert result.status is FilterStatus.OPTIMAL and qp.max_rows == 3
    np.testing.assert_allclose(result.u, [0.25, 0.25], atol=1e-7)


def test_empty_box_is_refused() -> None:
    """lower > upper is a caller error, refused by name."""
    qp = SafetyFilterQP(n=1, max_rows=1)
    with pytest.raises(ConfigError, match='box'):
        qp.solve(np.eye(1), np.zeros(1), np.zeros((0, 1)), np.zeros(0), np.ones(1), -np.ones(1))


def test_nothing_binding_is_answered_without_a_solver_and_exactly() -> None:
    """The unconstrained minimiser −H⁻¹g meets every row and bound: it is the answer, no solve."""
    rng = np.random.default_rng(3)
    jac = rng.normal(size=(6, 6))
    h = jac.T @ jac + 0.1 * np.eye(6)
    u_free = rng.uniform(-1.0, 1.0, 6)
    a = rng.normal(size=(5, 6))
    b = a @ u_free - 0.5
    qp = SafetyFilterQP(n=6, max_rows=5)
    result = qp.solve(h, -h @ u_free, a, b, -np.full(6, 2.0), np.full(6, 2.0))
    assert result.status is FilterStatus.OPTIMAL and result.solves == 0
    np.testing.assert_allclose(result.u, u_free, atol=1e-12)
    # The same QP with one row through u_free's far side needs the solver.
    b[0] = a[0] @ u_free + 0.5
    result = qp.solve(h, -h @ u_free, a, b, -np.full(6, 2.0), np.full(6, 2.0))
    assert result.status is FilterStatus.OPTIMAL and result.solves >= 1
    assert a[0] @ result.u - b[0] >= -1e-7


def _many_rows(rng: np.random.Generator, m: int, n: int = 6):
    """A feasible QP with m rows of which a few bind, like a person's tracked points."""
    jac = rng.normal(size=(6, n))
    h = jac.T @ jac + 0.1 * np.eye(n)
    x0 = rng.uniform(-5.0, 5.0, n)  # feasible: meets every row, inside the box
    a = rng.normal(size=(m, n))
    b = a @ x0 - rng.uniform(1.0, 30.0, m)  # most rows far from x0
    b[:3] = a[:3] @ x0 - rng.uniform(0.0, 0.2, 3)
    u_des = x0 - 3.0 * a[:3].sum(axis=0) / np.linalg.norm(a[:3].sum(axis=0))  # beyond them
    return h, -h @ u_des, a, b, -np.full(n, 10.0), np.full(n, 10.0)


@pytest.mark.parametrize('solver', QP_SOLVERS)
def test_screened_qp_with_many_rows_is_the_whole_qps_optimum(solver: str) -> None:
    """256 rows, few binding (screened with ProxQP): the exact optimum of all rows, to 1e-6."""
    rng = np.random.default_rng(11)
    qp = SafetyFilterQP(n=6, max_rows=256, settings=SafetyFilterSettings(qp_solver=solver))
    worst, solved = 0.0, 0
    for _ in range(40):
        data = _many_rows(rng, 256)
        result = qp.solve(*data)
        assert result.status is FilterStatus.OPTIMAL
        h, g, a, b, lower, upper = data
        assert np.all(a @ result.u - b >= -1e-7)
        worst = max(worst, float(np.max(np.abs(result.u - _exact(*data)))))
        solved += result.solves > 0
    assert worst <= 1e-6
    assert solved >= 20  # rows did bind: the solver, screened or not, was needed


def test_screening_adds_the_rows_its_first_answer_violates() -> None:
    """Row 0 is the only one u_free violates; meeting it breaks row 1: a second round."""
    m = SCREEN_MIN_ROWS + 3
    a = np.zeros((m, 2))
    b = np.full(m, -100.0)
    a[0], b[0] = [1.0, 0.0], 1.0     # u0 ≥ 1 (u_free = 0 violates it)
    a[1], b[1] = [-1.0, 1.0], -0.5   # u1 ≥ u0 − 0.5: met at u_free, broken by (1, 0)
    a[2:, 0] = 1.0                   # far rows
    qp = SafetyFilterQP(n=2, max_rows=m)
    data = (np.eye(2), np.zeros(2), a, b, -np.full(2, 5.0), np.full(2, 5.0))
    result = qp.solve(*data)
    assert result.status is FilterStatus.OPTIMAL and result.solves == 2
    np.testing.assert_allclose(result.u, _exact(*data), atol=1e-6)
    np.testing.assert_allclose(result.u, [1.0, 0.5], atol=1e-6)


@pytest.mark.parametrize('solver', QP_SOLVERS)
def test_screened_relaxed_qp_equals_the_whole_relaxed_qp(solver: str, monkeypatch) -> None:
    """Infeasible with 64 rows: the screened relaxed answer is the whole relaxed QP's."""
    rng = np.random.default_rng(5)
    settings = SafetyFilterSettings(qp_solver=solver)
    data = list(_many_rows(rng, 64))
    a, b = data[2], data[3]
    a[11], b[11] = -a[10], 1.0 - b[10]  # a·u ≥ β and a·u ≤ β − 1: infeasible
    screened = SafetyFilterQP(n=6, max_rows=64, settings=settings).solve(*data)
    monkeypatch.setattr(safety_filter, 'SCREEN_MIN_ROWS', 10 ** 9)
    whole = SafetyFilterQP(n=6, max_rows=64, settings=settings).solve(*data)
    assert screened.status is whole.status is FilterStatus.RELAXED
    # The relaxed QP's task is scaled down by 1e6: u only to ~1e-3 where the task sets it.
    np.testing.assert_allclose(screened.u, whole.u, atol=1e-3)
    np.testing.assert_allclose(screened.slack, whole.slack, atol=1e-6)
    assert screened.slack[10] + screened.slack[11] > 0.5  # the contradiction is softened
