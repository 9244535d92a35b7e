"""Barriers: the sign of h inside, outside and on the boundary; rows against finite differences."""

import numpy as np
import pytest

from cbf_safety.core.barriers import (BarrierRows, CircleBarrier, DistanceVelocityBarrier,
                                      DoubleIntegratorBarrier, EnergyBarrier, SphereBarrier)
from cbf_safety.core.errors import ConfigError

DT = 1e-6


def _double_integrator() -> DoubleIntegratorBarrier:
    return DoubleIntegratorBarrier(p_min=-1.0, p_max=1.0, v_min=-1.0, v_max=1.0,
                                   u_min=-5.0, u_max=5.0)


def test_double_integrator_sign() -> None:
    """Eq. (5): all h ≥ 0 inside the set of Fig. 2, one h = 0 on it, one h < 0 outside."""
    barrier = _double_integrator()
    assert np.all(barrier.rows(0.0, 0.0).h > 0)
    # p_D = p_M + v_M²/(2 u_m) = 0.9: at (0.9, 1) braking at u_m stops exactly at p_M.
    on = barrier.rows(0.9, 1.0).h
    assert on[0] == pytest.approx(0.0, abs=1e-12) and on[2] == pytest.approx(0.0)
    assert barrier.rows(0.95, 0.9).h[0] < 0  # inside the box, but it cannot stop in time
    assert barrier.rows(-0.95, -0.9).h[1] < 0
    assert barrier.rows(0.0, 1.2).h[2] < 0 and barrier.rows(0.0, -1.2).h[3] < 0


@pytest.mark.parametrize('state', [(0.3, 0.6), (-0.2, -0.7), (0.5, 0.0), (-0.9, 0.2)])
def test_double_integrator_rows_match_finite_difference(state: tuple[float, float]) -> None:
    """ḣ = lf + lg·u agrees with the finite difference of h along ṗ = v, v̇ = u."""
    barrier = _double_integrator()
    p, v = state
    for u in (-3.0, 0.0, 2.5):
        rows = barrier.rows(p, v)
        forward = barrier.rows(p + v * DT + 0.5 * u * DT ** 2, v + u * DT).h
        backward = barrier.rows(p - v * DT + 0.5 * u * DT ** 2, v - u * DT).h
        np.testing.assert_allclose(rows.hdot([u]), (forward - backward) / (2 * DT), atol=1e-6)


def test_double_integrator_refuses_bad_bounds() -> None:
    """Inconsistent bounds raise ConfigError at construction."""
    with pytest.raises(ConfigError):
        DoubleIntegratorBarrier(1.0, -1.0, -1.0, 1.0, -5.0, 5.0)
    with pytest.raises(ConfigError):
        DoubleIntegratorBarrier(-1.0, 1.0, -1.0, 1.0, 5.0, 5.0)


def test_circle_sign_and_rows() -> None:
    """Eq. (6)-(7): sign of h, and ḣ for a moving obstacle, against finite differences."""
    barrier = CircleBarrier(radius_m=0.5)
    centre = np.array([1.0, 2.0])
    assert barrier.rows([1.0, 2.2], centre).h[0] < 0
    assert barrier.rows([1.5, 2.0], centre).h[0] == pytest.approx(0.0, abs=1e-12)
    assert barrier.rows([3.0, 2.0], centre).h[0] > 0
    x, u, v_obs = np.array([2.0, 2.5]), np.array([0.3, -0.7]), np.array([-0.2, 0.4])
    rows = barrier.rows(x, centre, v_obs)
    forward = barrier.rows(x + u * DT, centre + v_obs * DT).h
    backward = barrier.rows(x - u * DT, centre - v_obs * DT).h
    np.testing.assert_allclose(rows.hdot(u), (forward - backward) / (2 * DT), atol=1e-7)


def _random_arm(rng: np.random.Generator, n: int = 6):
    """A smooth 3-D point map p(q) with its Jacobian and J̇q̇ (an arbitrary 'arm')."""
    w = rng.normal(size=(3, n))
    c = rng.normal(size=3)

    def position(q: np.ndarray) -> np.ndarray:
        return np.sin(w @ q) + c

    def jacobian(q: np.ndarray) -> np.ndarray:
        return np.cos(w @ q)[:, None] * w

    def jdot_qdot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return -np.sin(w @ q) * (w @ v) ** 2

    return position, jacobian, jdot_qdot


def test_sphere_rows_match_finite_difference() -> None:
    """Eqs. (9)-(11): J_h = 2(p − p_obs)ᵀJ plus the moving-obstacle term, against FD of h."""
    rng = np.random.default_rng(1)
    position, jacobian, _ = _random_arm(rng)
    barrier = SphereBarrier(radius_m=0.2)
    q, u = rng.normal(size=6), rng.normal(size=6)
    p_obs, v_obs = rng.normal(size=3), rng.normal(size=3)
    rows = barrier.rows(position(q), jacobian(q), p_obs, v_obs)

    def h(t: float) -> float:
        return barrier.rows(position(q + u * t), jacobian(q), p_obs + v_obs * t).h[0]

    assert rows.hdot(u)[0] == pytest.approx((h(DT) - h(-DT)) / (2 * DT), abs=1e-6)
    assert rows.distance[0] == pytest.approx(np.linalg.norm(position(q) - p_obs) - 0.2)


def test_distance_velocity_sign() -> None:
    """Eq. (17): h = d when separating; d − ḋ²/(2a) when approaching; negative inside."""
    barrier = DistanceVelocityBarrier(a_max=2.0, radius_m=0.3)
    jac = np.zeros((1, 3, 6))
    zero = np.zeros((1, 3))
    p_obs = np.zeros((1, 3))

    def h(position, velocity) -> float:
        return barrier.rows(np.array([position]), np.array([velocity]), jac, zero, p_obs,
                            zero).h[0]

    assert h([1.0, 0, 0], [0.5, 0, 0]) == pytest.approx(0.7)  # separating
    assert h([1.0, 0, 0], [-1.0, 0, 0]) == pytest.approx(0.7 - 1.0 / 4.0)  # approaching
    assert h([0.3, 0, 0], [0.0, 0, 0]) == pytest.approx(0.0, abs=1e-12)  # on the boundary
    assert h([1.0, 0, 0], [-2.0, 0, 0]) < 0  # 0.7 m away but cannot brake in time
    assert h([0.2, 0, 0], [0.1, 0, 0]) < 0  # spheres overlap


@pytest.mark.parametrize('seed', range(6))
def test_distance_velocity_rows_match_finite_difference(seed: int) -> None:
    """ḣ = lf + lg·q̈ of eq. (17) with eq. (16) agrees with FD of h along the motion.

    Both the robot (q, q̇, q̈) and the obstacle (p, v, a) move; both branches of eq. (17) are hit.
    """
    rng = np.random.default_rng(seed)
    position, jacobian, jdot_qdot = _random_arm(rng)
    barrier = DistanceVelocityBarrier(a_max=3.0, radius_m=0.1)
    q, v, qdd = rng.normal(size=6), rng.normal(size=6), rng.normal(size=6)
    p_obs = position(q) + rng.normal(size=3)
    v_obs, a_obs = rng.normal(size=3), rng.normal(size=3)

    def rows_at(t: float) -> BarrierRows:
        qt, vt = q + v * t + 0.5 * qdd * t * t, v + qdd * t
        jac = jacobian(qt)
        return barrier.rows(position(qt)[None], (jac @ vt)[None], jac[None],
                            jdot_qdot(qt, vt)[None],
                            (p_obs + v_obs * t + 0.5 * a_obs * t * t)[None],
                            (v_obs + a_obs * t)[None], a_obs[None])

    step = 1e-5
    finite_difference = (rows_at(step).h[0] - rows_at(-step).h[0]) / (2 * step)
    assert rows_at(0.0).hdot(qdd)[0] == pytest.approx(finite_difference, rel=1e-5, abs=1e-6)


def test_energy_rows_match_finite_difference_of_the_closed_loop() -> None:
    """Eqs. (14)-(15): ḣ_D of the rows equals d/dt h_D of M q̈ + n = −K(q̇ − q̇_d) (+G)."""
    rng = np.random.default_rng(3)
    n = 3
    position, jacobian, _ = _random_arm(rng, n)
    sphere = SphereBarrier(radius_m=0.1)
    p_obs, v_obs = rng.normal(size=3) + 3.0, rng.normal(size=3)
    k_vel = np.diag([4.0, 3.0, 2.0])
    base = rng.normal(size=(n, n))

    def inertia(q: np.ndarray) -> np.ndarray:  # D(q) = (B + diag sin q)ᵀ(B + diag sin q) + I
        b = base + np.diag(np.sin(q))
        return b.T @ b + np.eye(n)

    def gravity(q: np.ndarray) -> np.ndarray:
        return 9.81 * np.cos(q)  # gradient of a potential V = 9.81 Σ sin q

    def inertia_dot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return (inertia(q + v * DT) - inertia(q - v * DT)) / (2 * DT)

    for compensated in (False, True):
        barrier = EnergyBarrier(gamma_e=50.0, k_vel=k_vel, gravity_compensated=compensated)
        q, v, v_des = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
        tau = -k_vel @ (v - v_des) + (gravity(q) if compensated else 0.0)
        # Lagrangian dynamics: D q̈ + ½Ḋq̇ (the part of Cq̇ that does work) + G = τ; the other part
        # of Cq̇ is orthogonal to q̇ and does not change the energy, so it is left out here.
        qdd = np.linalg.solve(inertia(q), tau - 0.5 * inertia_dot(q, v) @ v - gravity(q))

        def h_d(t: float) -> float:
            qt, vt = q + v * t + 0.5 * qdd * t * t, v + qdd * t
            kin = sphere.rows(position(qt), jacobian(qt), p_obs + v_obs * t, v_obs)
            return -0.5 * vt @ inertia(qt) @ vt + 50.0 * kin.h[0]

        kin = sphere.rows(position(q), jacobian(q), p_obs, v_obs)
        rows = barrier.rows(kin, v, inertia(q), gravity(q))
        assert rows.h[0] == pytest.approx(h_d(0.0))
        step = 1e-5
        assert rows.hdot(v_des)[0] == pytest.approx((h_d(step) - h_d(-step)) / (2 * step),
                                                    rel=1e-5)


def test_energy_barrier_refuses_bad_gain() -> None:
    """A non-positive-definite K_vel or γ_e ≤ 0 is refused at construction."""
    with pytest.raises(ConfigError):
        EnergyBarrier(gamma_e=10.0, k_vel=np.array([1.0, -1.0]))
    with pytest.raises(ConfigError):
        EnergyBarrier(gamma_e=0.0, k_vel=np.ones(2))


def test_stack_and_constraint() -> None:
    """Stacked rows keep their order; constraint() gives A u ≥ b for ḣ ≥ −γh."""
    a = BarrierRows(np.array([1.0]), np.array([[1.0, 0.0]]), np.array([0.5]))
    b = BarrierRows(np.array([2.0, 3.0]), np.array([[0.0, 1.0], [1.0, 1.0]]), np.zeros(2))
    rows = BarrierRows.stack([a, b], n=2)
    assert rows.count == 3
    lhs, rhs = rows.constraint(2.0)
    np.testing.assert_allclose(lhs, [[1, 0], [0, 1], [1, 1]])
    np.testing.assert_allclose(rhs, [-2.5, -4.0, -6.0])
    assert BarrierRows.stack([], n=4).lg.shape == (0, 4)
