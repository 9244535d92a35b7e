"""The paper's PUMA 560 examples: Figs. 6-7 (eq. (12)), Fig. 8 (Sec. VI-A), Fig. 9 (eq. (15))."""

import json
from pathlib import Path

import numpy as np
import pytest

from cbf_safety.core.errors import ConfigError
from cbf_safety.paper import run_example
from cbf_safety.paper.puma_setup import PumaScenario, WristScene


@pytest.fixture(scope='module')
def out(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp('paper_puma')


@pytest.fixture(scope='module')
def wrist(out: Path) -> dict:
    return run_example('puma-wrist', out)[0]


@pytest.fixture(scope='module')
def dynamics(out: Path) -> dict:
    return run_example('puma-dynamics', out)[0]


@pytest.fixture(scope='module')
def energy(out: Path) -> dict:
    return run_example('energy', out)[0]


def _written(out: Path, report: dict) -> None:
    on_disk = json.loads((out / f'{report["example"]}.json').read_text())
    assert on_disk['runs'] == json.loads(json.dumps(report['runs']))
    for name in report['figures']:
        assert (out / name).stat().st_size > 10_000, name


def test_unfiltered_wrist_path_runs_through_the_obstacle() -> None:
    """The scenario is a real test: J1 alone at 1 rad/s would bring h(q) below zero."""
    scene = WristScene()
    q = np.zeros((400, 6))
    q[:, 0] = np.linspace(0.0, 3.5, 400)
    h = [scene.kinematic_rows(qk, np.zeros(6))[0].h[0] for qk in q]
    assert min(h) < -0.01


def test_puma_wrist_stays_safe_and_reports_distance_by_the_paper_formula(
        out: Path, wrist: dict) -> None:
    _written(out, wrist)
    run, = wrist['runs']
    assert run['gamma'] == 5.0
    assert run['min_barrier'] > 0.0 and not run['violated']
    assert run['min_barrier'] < 0.01  # the filter had to act: it came close
    r = wrist['scenario']['obstacle_radius_m'] + wrist['scenario']['wrist_radius_m']
    assert run['d_min_m'] == pytest.approx(np.sqrt(run['h_min'] + r * r) - r, rel=1e-12)
    assert run['d_min_m'] == pytest.approx(run['d_min_geometric_m'], abs=1e-12)
    assert run['q1_final_rad'] > 3.0  # it went on past the obstacle
    assert run['h_final'] > 0.1


def test_puma_wrist_keeps_joints_4_to_6_at_their_desired_velocity(wrist: dict) -> None:
    """The wrist-centre Jacobian has zero columns 4-6, so the QP never touches them."""
    assert wrist['runs'][0]['max_wrist_joint_deviation_rad_s'] <= 1e-9
    assert max(wrist['runs'][0]['max_u_rad_s'][1:3]) > 0.05  # joints 2-3 did move


def test_paper_distance_for_its_h_min_is_millimetres(wrist: dict) -> None:
    check = wrist['paper_check']
    assert check['d_from_paper_h_min_m'] == pytest.approx(3.22e-3, abs=1e-5)


def test_kinematic_filter_on_dynamics_is_safe_only_for_small_gamma(
        out: Path, dynamics: dict) -> None:
    _written(out, dynamics)
    runs = sorted(dynamics['runs'], key=lambda r: r['gamma'])
    assert len(runs) == 3
    assert any(r['violated'] for r in runs) and not all(r['violated'] for r in runs)
    for r in runs:
        assert r['violated'] == (r['min_barrier'] < 0.0)
    minima = [r['min_barrier'] for r in runs]
    assert minima == sorted(minima, reverse=True)  # lower gamma, safer (Section VI-A)
    assert dynamics['dynamics']['gravity_compensation'] is True


def test_energy_barrier_keeps_h_positive_where_the_kinematic_one_failed(
        out: Path, dynamics: dict, energy: dict) -> None:
    _written(out, energy)
    run, = energy['runs']
    violating = {r['gamma'] for r in dynamics['runs'] if r['violated']}
    assert run['gamma'] in violating
    assert energy['kinematic_same_gamma']['violated']
    assert run['min_barrier'] > 0.0 and not run['violated']
    assert run['min_h_D'] > 0.0
    assert run['fallback_cycles'] == 0
    assert energy['qp_solve_us']['mean'] > 0.0
    assert energy['qp_solve_us']['p99'] >= energy['qp_solve_us']['median']


@pytest.mark.parametrize('change', [{'wrist_radius_m': -0.1}, {'period_s': 0.0},
                                    {'q0': (0.0, 0.0)}, {'k_vel': (1.0, 1.0, 1.0, 1.0, 1.0, 0.0)}])
def test_bad_scenario_values_raise(change: dict) -> None:
    with pytest.raises(ConfigError, match=next(iter(change))):
        PumaScenario(**change)
