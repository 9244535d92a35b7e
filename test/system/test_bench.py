"""``cbf_safety bench``: the JSON contract, exactness on recorded QPs, the fast paths' maths.

One ``bench --quick`` run (module fixture) feeds the checks on its output, the live part
(nodes over DDS) included; no test asserts a time (the machines are shared and noisy). The
live part's arithmetic is checked on a hand-made sequence.
"""

import json
import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cbf_safety.bench import live as bench_live
from cbf_safety.bench import offline as bench
from cbf_safety.bench import report as bench_report
from cbf_safety.bench.live import live_statistics
from cbf_safety.bench.timing_probe import LiveSamples
from cbf_safety.cli import main
from cbf_safety.core.barriers import DistanceVelocityBarrier
from cbf_safety.core.safety_filter import QP_SOLVERS, FilterStatus, SafetyFilterQP
from cbf_safety.ros.experiment_run import PIPELINE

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
    """docs/INTERFACES.md: {"machine", "rows"}, each row with its keys; replay has x_realtime."""
    assert isinstance(report['machine'], str) and 'cores' in report['machine']
    assert report['rows']
    for row in report['rows']:
        assert ROW_KEYS <= row.keys(), row
        assert row['part'] in ('qp', 'filter_step', 'replay', 'live')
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


def test_the_shortcut_share_and_the_solved_instances_are_reported_apart(report) -> None:
    """Filter rows say how often no solver was needed, and time the other instances apart.

    Near the closest approach rows do bind at every size, so each row has solved instances.
    """
    own = [r for r in report['rows'] if r['part'] == 'qp' and r['filter']]
    for row in own:
        assert 0.0 < row['unconstrained_share'] < 1.0, row
        assert row['solver_median_us'] <= row['solver_p99_us'] <= row['solver_max_us']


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


# --------------------------------------------------------------------------- part 4, live


def test_quick_live_row_measures_the_pipeline_over_dds(report) -> None:
    """The live row: the interface keys, commands that used mocap samples, a target verdict.

    A positive latency shows the timing topic's ``time_ref`` is the mocap sample's stamp
    (the predicted obstacle's stamp lies τ = 0.1 s after it: that would be negative).
    """
    live = [r for r in report['rows'] if r['part'] == 'live']
    assert [(r['rate_hz'], r['layout']) for r in live] == [
        (rate, layout) for rate, _ in bench_live.QUICK for layout in bench_live.LAYOUTS]
    assert {r['executor'] for r in live} == {'events'}
    for row in live:  # each layout's CPU: its processes, per command
        assert row['status'] == 'ok', row
        expected = set(PIPELINE) if row['layout'] == 'separate' else {'pipeline'}
        assert set(row['cpu_us_per_command']) == expected, row['cpu_us_per_command']
        assert row['pipeline_cpu_cores'] == pytest.approx(sum(row['cpu_cores'].values()),
                                                          abs=0.01)
    row = live[0]
    assert row['solver'] == 'proxqp' and row['m'] == 5 and (row['points'], row['obstacles']) \
        == (5, 1)
    assert isinstance(row['missed_deadlines'], int) and row['missed_deadlines'] >= 0
    assert math.isfinite(row['latency_p99_ms']) and row['latency_p99_ms'] > 0
    assert row['commands'] > 0 and row['samples'] > 0  # the node published its timing
    assert 0 < row['latency_median_ms'] <= row['received_latency_median_ms']
    assert row['latency_median_ms'] <= row['latency_p99_ms'] <= row['latency_max_ms']
    assert row['max_error'] is None
    assert isinstance(row['met'], bool) and 'latency p99' in row['target']


def test_no_node_outlives_the_live_part(report) -> None:
    """Every node of the live run was stopped: none still runs with its parameter file."""
    folder = Path(report['plot']).parent
    param_files = sorted(folder.glob('live_*hz_*/parameters.yaml'))
    assert len(param_files) == len(bench_live.QUICK) * len(bench_live.LAYOUTS)
    assert param_files
    for param_file in param_files:
        found = subprocess.run(['pgrep', '-f', str(param_file)], capture_output=True,
                               text=True)
        assert found.stdout.strip() == '', found.stdout


MS = 1_000_000  # ns
T0 = 1_000_000_000_000


def _hand_made() -> LiveSamples:
    """125 Hz (8 ms): ticks 4, 7 and 8 without a command, the one at tick 3 4.8 ms late.

    Samples A (used first by the opening command, so left out), B, C, D; B, A and D used
    twice; one stale cycle; the command of tick 2 not received (its timing message is).
    """
    late_us = {0: 50, 1: 60, 2: 40, 3: 4800, 5: 50, 6: 70, 9: 55, 10: 45}
    stamp = {k: T0 + k * 8 * MS + us * 1000 for k, us in late_us.items()}
    a, b, c, d = T0 - 3 * MS, T0 + 10 * MS, T0 + 30 * MS, T0 + 70 * MS
    refs = {0: a, 1: a, 2: b, 3: b, 5: c, 6: 0, 9: d, 10: d}
    timing = [(stamp[k], refs[k], stamp[k] + 3 * MS // 2) for k in late_us]
    commands = [(stamp[k], stamp[k] + MS) for k in late_us if k != 2]
    return LiveSamples(timing=timing[::-1], commands=commands)  # any order


def test_live_statistics_on_a_hand_made_sequence() -> None:
    """Missed ticks, first-use latency (receipt and stamp), repeats, a lost command."""
    stats = live_statistics(125.0, _hand_made())
    assert stats['commands'] == 8 and stats['missed_deadlines'] == 3
    assert stats['stale_cycles'] == 1 and stats['messages_lost'] == 1
    assert stats['samples'] == 3  # B, C, D; A's first use may precede the window
    # B: first used at tick 2 (16.04 ms), its command lost: the timing message's arrival
    # (+1.5 ms); C at tick 5 (40.05 ms, +1 ms); D at tick 9 (72.055 ms, +1 ms).
    assert stats['latency_median_ms'] == pytest.approx(16.04 - 10)
    assert stats['latency_max_ms'] == pytest.approx(40.05 - 30)
    assert stats['received_latency_median_ms'] == pytest.approx(16.04 + 1.5 - 10)
    assert stats['received_latency_max_ms'] == pytest.approx(40.05 + 1 - 30)
    # intervals 8.01, 7.98, 12.76, 11.25, 8.02, 23.985, 7.99 ms
    assert stats['median_us'] == pytest.approx(8020)
    assert stats['max_us'] == pytest.approx(23985)
    assert stats['achieved_rate_hz'] == pytest.approx(7 / 79.995e-3)


def test_live_statistics_counts_skipped_ticks_not_late_cycles() -> None:
    """At 1 kHz: cycles up to 0.9 periods late cost nothing; a 3-period stall costs 2 ticks."""
    rng = np.random.default_rng(3)
    ticks = [k for k in range(2000) if k not in (700, 701)]
    late = rng.uniform(0.0, 0.9, len(ticks)) ** 4  # mostly on time, a few nearly a period
    late[0] = late[-1] = 0.01
    stamps = [T0 + int((k + x) * MS) for k, x in zip(ticks, late)]
    samples = LiveSamples(timing=[(s, 0, s) for s in stamps], commands=[])
    stats = live_statistics(1000.0, samples)
    assert stats['missed_deadlines'] == 2
    assert stats['messages_lost'] == len(stamps)  # none received on /joint_command
    assert stats['samples'] == 0 and stats['latency_p99_ms'] is None
    assert stats['jitter_p99_us'] < 1000.0


def test_live_statistics_without_commands() -> None:
    """No command: no figures, no exception."""
    stats = live_statistics(500.0, LiveSamples())
    assert stats['commands'] == 0 and stats['missed_deadlines'] is None
    assert stats['latency_p99_ms'] is None


def test_a_failed_live_run_is_a_failed_row_not_a_crash(monkeypatch) -> None:
    """A run that raises becomes a ``failed`` row with the reason, NOT met in the table."""
    def broken(rate_hz, seconds, out=None, layout='separate', executor=None):
        raise RuntimeError('safety_filter exited (code 2): bad parameter')
    monkeypatch.setattr(bench_live, 'bench_live', broken)
    rows = bench_live.run_live_part(True)
    assert [(r['status'], r['layout']) for r in rows] == [('failed', 'separate'),
                                                          ('failed', 'pipeline')]
    assert 'safety_filter exited' in rows[0]['error']
    bench_report._add_ratios_and_targets(rows)
    assert rows[0]['met'] is False
    table = bench_report.format_table(rows)
    assert 'NOT met' in table and 'bad parameter' in table
    json.dumps(rows)  # still valid JSON


def test_a_full_live_part_puts_layouts_and_executors_side_by_side(monkeypatch) -> None:
    """Every rate in both layouts on the EventsExecutor; five processes on the
    SingleThreadedExecutor too where it can keep up (125 and 500 Hz), each row saying which."""
    def measured(rate_hz, seconds, out=None, layout='separate', executor=None):
        return {'part': 'live', 'rate_hz': rate_hz, 'seconds': seconds, 'layout': layout,
                'executor': executor or 'events'}
    monkeypatch.setattr(bench_live, 'bench_live', measured)
    rows = bench_live.run_live_part(False)
    assert [(r['rate_hz'], r['layout'], r['executor']) for r in rows] == [
        (125.0, 'separate', 'events'), (125.0, 'pipeline', 'events'),
        (125.0, 'separate', 'single'), (500.0, 'separate', 'events'),
        (500.0, 'pipeline', 'events'), (500.0, 'separate', 'single'),
        (1000.0, 'separate', 'events'), (1000.0, 'pipeline', 'events')]
    assert {r['seconds'] for r in rows} == {bench_live.FULL_SECONDS}
    quick = bench_live.run_live_part(True)
    assert {r['executor'] for r in quick} == {'events'}


def test_prediction_is_traced_to_the_estimate_it_was_made_from() -> None:
    """The safety filter finds the tracker estimate behind a prediction, in both modes."""
    from cbf_safety.core.delay_predictor import DelayPredictor, DelayPredictorConfig
    from cbf_safety.core.obstacle_states import ObstacleStates
    from cbf_safety.ros.conversions import obstacle_state_msg
    from cbf_safety.ros.nodes.safety_filter import made_from, motion_key
    rng = np.random.default_rng(5)
    estimates = [ObstacleStates(100.0 + 0.01 * i, ['box'], *rng.normal(size=(3, 1, 3)))
                 for i in range(3)]
    keys = [motion_key(obstacle_state_msg(e)) for e in estimates]
    for use_acceleration in (True, False):
        predictor = DelayPredictor(DelayPredictorConfig(delay_s=0.1,
                                                        use_acceleration=use_acceleration), 1)
        source = estimates[1]
        p, v, a = predictor.predict_obstacle(source.stamp_s, source.positions,
                                             source.velocities, source.accelerations, 100.2)
        predicted = motion_key(obstacle_state_msg(ObstacleStates(100.2, ['box'], p, v, a)))
        assert [made_from(predicted, key) for key in keys] == [False, True, False]
