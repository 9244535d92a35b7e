"""``cbf_safety bench``: the JSON contract, exactness on recorded QPs, the fast paths' maths.

One ``bench --quick`` run (module fixture) feeds the checks on its output; no test asserts a
time (the machines are shared and noisy).
"""

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from cbf_safety import bench
from cbf_safety.cli import main
from cbf_safety.core.barriers import DistanceVelocityBarrier
from cbf_safety.core.safety_filter import QP_SOLVERS, FilterStatus, SafetyFilterQP

ROW_KEYS = {'part', 'solver', 'm', 'points', 'obstacles', 'median_us', 'p99_us', 'max_us',
            'max_error', 'status'}


@pytest.fixture(scope='module')
def report(tmp_path_factory) -> dict:
    """Run ``cbf_safety bench --quick --json FILE`` once, in a scratch folder."""
    folder = tmp_path_factory.mktemp('bench')
    cwd = os.getcwd()
    os.chdir(folder)  # the scaling plot goes to ./runs/
    try:
        assert main(['bench', '--quick', '--json', str(folder / 'bench.json')]) == 0
    finally:
        os.chdir(cwd)
    return json.loads((folder / 'bench.json').read_text())


@pytest.fixture(scope='module')
def recorded() -> list[bench.QPInstance]:
    """QPs of the 8-point filter at the first approach of the bag (1.5 s of cycles)."""
    cycles, qps = bench.record_run(8.0, 8, 1)
    return qps[bench.window(cycles, 200)]


def test_json_rows_have_the_interface_keys(report, capsys) -> None:
    """INTERFACES.md: {"machine", "rows"}, each row with its keys; replay has x_realtime."""
    assert isinstance(report['machine'], str) and 'cores' in report['machine']
    assert report['rows']
    for row in report['rows']:
        assert ROW_KEYS <= row.keys(), row
        assert row['part'] in ('qp', 'filter_step', 'replay')
        assert all(math.isfinite(row[k]) and row[k] > 0 for k in ('median_us', 'p99_us'))
        assert row['median_us'] <= row['p99_us'] <= row['max_us']
    replay = [r for r in report['rows'] if r['part'] == 'replay']
    assert len(replay) == 1 and replay[0]['x_realtime'] > 0
    assert Path(report['plot']).is_file() and Path(report['plot']).suffix == '.png'


def test_every_size_every_solver_and_both_step_shapes(report) -> None:
    """Part 1 at every m with every solver; part 2 at 6 × 1 and 8 × 32 for each filter solver."""
    qp = {(r['m'], r['solver']) for r in report['rows'] if r['part'] == 'qp'}
    for m in bench.QP_SHAPES:
        names = {'proxqp-rebuilt', 'proxqp-defaults', 'daqp-model', *QP_SOLVERS}
        names |= {'slsqp'} if m <= bench.SLSQP_MAX_ROWS else set()
        names |= {'kkt'} if m == 1 else set()
        assert {(m, name) for name in names} <= qp
    steps = {(r['points'], r['obstacles'], r['solver']) for r in report['rows']
             if r['part'] == 'filter_step'}
    for points, obstacles in bench.STEP_SHAPES:
        assert {(points, obstacles, name) for name in QP_SOLVERS} <= steps


def test_every_solver_reports_its_error_against_the_reference(report) -> None:
    """Every QP row has a number for max |x − x_ref| and a status that says what it means."""
    for row in report['rows']:
        if row['part'] != 'qp':
            continue
        assert row['max_error'] is not None and math.isfinite(row['max_error']), row
        exact = row['max_error'] <= bench.EXACT_TOL and row['violated'] == 0 == row['failed']
        assert (row['status'] == 'exact') == exact, row
        assert row['reference_kkt'] <= 1e-9  # the reference itself is certified


def test_the_filters_own_solvers_are_exact_on_the_recorded_instances(report) -> None:
    """The filter's solver (proxqp and daqp): within 1e-6 of the reference, no row violated."""
    own = [r for r in report['rows'] if r['part'] == 'qp' and r['filter']]
    assert {r['solver'] for r in own} == set(QP_SOLVERS)
    for row in own:
        assert row['status'] == 'exact', row
        assert row['max_error'] <= 1e-6 and row['violated'] == 0


def test_loose_tolerances_are_reported_as_inexact(report) -> None:
    """ProxQP at its defaults and SLSQP miss the optimum somewhere: a fast wrong answer shows."""
    rows = [r for r in report['rows'] if r['part'] == 'qp']
    assert any(r['status'] != 'exact' for r in rows if r['solver'] == 'proxqp-defaults')
    assert any(r['status'] != 'exact' for r in rows if r['solver'] == 'slsqp')


@pytest.mark.parametrize('solver', QP_SOLVERS)
def test_filter_solver_matches_the_reference_on_recorded_qps(recorded, solver) -> None:
    """Warm-started over 200 recorded cycles of an approach: |u − u_ref| ≤ 1e-6 when feasible."""
    qp = SafetyFilterQP(6, 8, bench.SafetyFilterSettings(qp_solver=solver))
    feasible = 0
    for instance in recorded:
        result = qp.solve(instance.h, instance.g, instance.a, instance.b, instance.lower,
                          instance.upper)
        reference = bench.reference_solution(instance)
        if reference is None:
            assert result.status is not FilterStatus.OPTIMAL
            continue
        feasible += 1
        assert result.status is FilterStatus.OPTIMAL
        assert np.abs(result.u - reference).max() <= 1e-6
    assert feasible > 100


def test_kkt_residual_certifies_the_optimum_and_flags_a_wrong_answer(recorded) -> None:
    """The reference's own check: ~0 at DAQP's answer, clearly not at a perturbed one."""
    for instance in recorded[::20]:
        reference = bench.reference_solution(instance)
        if reference is None:
            continue
        assert bench.kkt_residual(instance, reference) <= 1e-9
        assert bench.kkt_residual(instance, reference + 1e-3) > 1e-6
        assert bench.kkt_residual(instance, (instance.lower + instance.upper) / 2) > 1e-6


def test_pair_rows_equal_the_tiled_rows() -> None:
    """The filter's fast path of eq. (17) gives the rows of the per-pair formula (r = j·k + i)."""
    rng = np.random.default_rng(7)
    k, count, n = 5, 4, 6
    p, v, jdq = (rng.normal(size=(k, 3)) for _ in range(3))
    jac = rng.normal(size=(k, 3, n))
    obstacles = [rng.normal(size=(count, 3)) for _ in range(3)]
    obstacles[0][1] = p[2]  # coincident centres take the +z direction
    radii = rng.uniform(0.05, 0.3, k)
    barrier = DistanceVelocityBarrier(3.0, np.tile(radii, count))
    ref = barrier.rows(np.tile(p, (count, 1)), np.tile(v, (count, 1)),
                       np.tile(jac, (count, 1, 1)), np.tile(jdq, (count, 1)),
                       *(np.repeat(o, k, axis=0) for o in obstacles))
    for fast in (barrier.pair_rows(p, v, jac, jdq, *obstacles),
                 DistanceVelocityBarrier(3.0, radii).pair_rows(p, v, jac, jdq, *obstacles)):
        for name in ('h', 'lg', 'lf', 'distance', 'escape_lg', 'escape_lf'):
            np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), atol=1e-12)


def test_stop_callable_is_called_only_for_the_stop() -> None:
    """A callable ``stop`` costs nothing on the optimal path and is used on the last fallback."""
    calls = []

    def stop() -> np.ndarray:
        calls.append(1)
        return np.array([0.5])

    qp = SafetyFilterQP(1, 1)
    ok = qp.solve(np.eye(1), np.zeros(1), np.ones((1, 1)), np.zeros(1), -np.ones(1),
                  np.ones(1), stop=stop)
    assert ok.status is FilterStatus.OPTIMAL and not calls
    nan = qp.solve(np.eye(1), np.full(1, np.nan), np.ones((1, 1)), np.zeros(1), -np.ones(1),
                   np.ones(1), stop=stop)
    assert nan.status is FilterStatus.STOP and calls and nan.u[0] == 0.5
