"""Tests of the paper's integrator examples: Sec. III-A (Fig. 3) and Sec. IV-A (Figs. 4-5)."""

import json

import numpy as np
import pytest

from cbf_safety.core.barriers import CircleBarrier
from cbf_safety.core.errors import ConfigError
from cbf_safety.paper import run_example
from cbf_safety.paper.double_integrator import (DoubleIntegratorConfig, safe_set_velocity_bounds,
                                                simulate as simulate_double, step_exact)
from cbf_safety.paper.single_integrator import SingleIntegratorConfig, simulate as simulate_single

TOL = 1e-9


@pytest.fixture(scope='module')
def double(tmp_path_factory):
    """The double-integrator example run through the registry: (report, out folder)."""
    out = tmp_path_factory.mktemp('double')
    report, _ = run_example('double-integrator', out)
    return report, out


@pytest.fixture(scope='module')
def single(tmp_path_factory):
    """The single-integrator example run through the registry: (report, out folder)."""
    out = tmp_path_factory.mktemp('single')
    report, _ = run_example('single-integrator', out)
    return report, out


# --- double integrator (Sec. III-A, eqs. (3)-(5), Fig. 3) ------------------------------------

def test_double_integrator_writes_json_and_figures(double) -> None:
    """OUT/double-integrator.json holds what run() returned; the PNGs exist and are not empty."""
    report, out = double
    assert json.loads((out / 'double-integrator.json').read_text()) == report
    assert report['example'] == 'double-integrator'
    assert [r['gamma'] for r in report['runs']] == list(DoubleIntegratorConfig().gammas)
    for name in report['figures']:
        assert (out / name).stat().st_size > 10_000


def test_double_integrator_stays_in_safe_set(double) -> None:
    """All four h_i of eq. (5) stay ≥ 0 at every sample, for every γ, without fallbacks."""
    for r in double[0]['runs']:
        assert r['min_barrier'] >= -TOL, r
        assert not r['violated']
        assert r['closest_approach_to_p_min_m'] >= -TOL
        assert r['min_v'] >= -1.0 - TOL
        assert r['fallback_steps'] == 0


def test_double_integrator_respects_input_box(double) -> None:
    """|u| ≤ u_M = 5 m/s² in every run."""
    for r in double[0]['runs']:
        assert r['max_abs_u'] <= 5.0 + TOL


def test_double_integrator_larger_gamma_comes_closer(double) -> None:
    """A larger γ lets the state come closer to p_m (Fig. 3): closest approach and ∫min h fall."""
    runs = double[0]['runs']
    approach = [r['closest_approach_to_p_min_m'] for r in runs]
    integral = [r['integral_min_barrier'] for r in runs]
    assert all(a > b for a, b in zip(approach, approach[1:])), approach
    assert all(a > b for a, b in zip(integral, integral[1:])), integral
    assert approach[0] > 0.1  # γ = 0.5 stays far from the boundary ...
    assert approach[-1] < 1e-3  # ... γ = 10 almost reaches it


def test_double_integrator_filter_is_minimally_invasive() -> None:
    """u = u_des while no CBF row binds, and whenever u ≠ u_des some row or bound is tight."""
    config = DoubleIntegratorConfig()
    gamma = 10.0
    run = simulate_double(config, gamma)
    barrier = config.barrier()
    np.testing.assert_allclose(run.u[run.t[:-1] < 0.5], config.u_desired, atol=1e-8)
    changed = np.flatnonzero(np.abs(run.u - config.u_desired) > 1e-6)
    assert changed.size > 0
    for k in changed[::20]:
        a, b = barrier.rows(run.p[k], run.v[k]).constraint(gamma)
        slack = (a @ run.u[k:k + 1] - b).min()
        at_bound = abs(abs(run.u[k]) - config.u_max) < 1e-6
        assert slack < 1e-6 or at_bound, (k, slack)
    # without the filter u = −1 for 4 s ends at p = −8 m, far outside [p_m, p_M]
    assert 0.5 * config.u_desired * config.duration ** 2 < config.p_min
    assert run.p.min() >= config.p_min - TOL


def test_step_exact_is_the_closed_form() -> None:
    """Many exact steps with a held input equal one closed-form step of the same total time."""
    p, v = 0.3, -0.2
    for _ in range(1000):
        p, v = step_exact(p, v, 1.7, 1e-3)
    assert p == pytest.approx(0.3 - 0.2 * 1.0 + 0.5 * 1.7, abs=1e-12)
    assert v == pytest.approx(-0.2 + 1.7, abs=1e-12)


def test_shaded_safe_set_is_the_barriers_safe_set() -> None:
    """The Fig. 2 region drawn in Fig. 3 is where min h_i = 0 on its edges, > 0 in, < 0 out."""
    config = DoubleIntegratorConfig()
    barrier = config.barrier()
    for p in np.linspace(config.p_min + 1e-3, config.p_max - 1e-3, 41):
        low, high = (float(x) for x in safe_set_velocity_bounds(config, np.array(p)))
        for v, inward in ((low, 1e-4), (high, -1e-4)):
            assert min(barrier.rows(p, v).h) == pytest.approx(0.0, abs=1e-9)
            assert min(barrier.rows(p, v + inward).h) > 0.0
            assert min(barrier.rows(p, v - inward).h) < 0.0


@pytest.mark.parametrize('kwargs', [
    {'gammas': (1.0, 1000.0)},  # γ dt = 1: the sampled CBF condition no longer holds
    {'gammas': (-1.0,)},
    {'gammas': ()},
    {'dt': 0.0},
    {'p0': 0.95, 'v0': 0.9},  # h1 < 0: cannot stop before p_M
    {'u_desired': -6.0},
    {'u_min': 1.0},
])
def test_double_integrator_rejects_bad_config(kwargs) -> None:
    """Bad values raise ConfigError at construction."""
    with pytest.raises(ConfigError):
        DoubleIntegratorConfig(**kwargs)


# --- single integrator (Sec. IV-A, eqs. (6)-(8), Figs. 4-5) ----------------------------------

def test_single_integrator_writes_json_and_figures(single) -> None:
    """OUT/single-integrator.json holds what run() returned; Fig. 4 and Fig. 5 PNGs exist."""
    report, out = single
    assert json.loads((out / 'single-integrator.json').read_text()) == report
    assert [r['gamma'] for r in report['runs']] == list(SingleIntegratorConfig().gammas)
    assert len(report['figures']) == 2
    for name in report['figures']:
        assert (out / name).stat().st_size > 10_000


def test_single_integrator_never_touches_the_disk(single) -> None:
    """h of eq. (6) stays strictly positive for every γ (Fig. 5), without fallbacks."""
    for r in single[0]['runs']:
        assert r['min_barrier'] > 0.0, r
        assert r['min_distance_m'] > 0.0
        assert not r['violated']
        assert r['fallback_steps'] == 0


def test_single_integrator_larger_gamma_passes_closer(single) -> None:
    """Smaller γ keeps more distance; the largest almost reaches the disk (Fig. 4)."""
    distances = [r['min_distance_m'] for r in single[0]['runs']]
    assert all(a > b for a, b in zip(distances, distances[1:])), distances
    assert distances[0] > 0.3
    assert distances[-1] < 1e-3


def test_single_integrator_reaches_target(single) -> None:
    """Every run ends within 1 cm of x_tgt."""
    for r in single[0]['runs']:
        assert r['reached_target'], r
        assert r['final_error_m'] <= 0.01


def test_single_integrator_goes_around_one_side() -> None:
    """The straight line crosses the disk, the filtered path goes around below it, safely."""
    config = SingleIntegratorConfig()
    start, target, centre = (np.asarray(v) for v in (config.start, config.target,
                                                     config.obstacle))
    s = np.clip(np.dot(centre - start, target - start) / np.sum((target - start) ** 2), 0, 1)
    assert np.linalg.norm(start + s * (target - start) - centre) < config.radius
    run = simulate_single(config, 10.0)
    assert np.all(run.x[:, 1] <= TOL)  # the centre is above the line: pass below
    assert run.x[:, 1].min() < centre[1] - config.radius
    h = CircleBarrier(config.radius).rows(run.x, np.tile(centre, (len(run.t), 1))).h
    np.testing.assert_allclose(h, run.h, atol=1e-12)
    assert h.min() > 0.0
    np.testing.assert_allclose(run.u[0], run.u_desired[0], atol=1e-8)  # far: untouched


@pytest.mark.parametrize('kwargs', [
    {'start': (1.5, 0.0)},  # inside the disk
    {'figure5_gamma': 3.0},
    {'gammas': (2000.0,)},
    {'radius': 0.0},
    {'target': (1.0, np.nan)},
])
def test_single_integrator_rejects_bad_config(kwargs) -> None:
    """Bad values raise ConfigError at construction."""
    with pytest.raises(ConfigError):
        SingleIntegratorConfig(**kwargs)
