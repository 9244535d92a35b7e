"""The Section VII experiment in simulated time: tracker → predictor → filter → delayed robot."""

import json
import math
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest

from cbf_safety.core.errors import ConfigError
from cbf_safety.experiment.bag_io import read_obstacle_recording
from cbf_safety.experiment.closed_loop import (STALE_CODE, STATUS_CODES, ClosedLoopLog,
                                               ExperimentConfig, collisions_at_rest,
                                               run_closed_loop, summarize)

BAGS = Path(__file__).resolve().parents[2] / 'bags'
CONFIG = ExperimentConfig()
PERIOD = CONFIG.filter.period_s
T0 = 1_700_000_000.0  # the bags' clock
FAR = (-1.5, 0.0, 1.0)
PARKED = (0.8, 0.0, 0.52)  # on the line, where static_block holds the box

#: summary.json keys of docs/INTERFACES.md.
SUMMARY_KEYS = {'gamma', 'duration_s', 'cycles', 'min_distance_m', 'min_barrier',
                'collision_samples', 'infeasible_cycles', 'fallback_cycles', 'path_progress',
                'tracking_rmse_m', 'qp_solve_us', 'filter_step_us'}
TIMING_FIELDS = {'solve_us', 'step_us'}
OPTIMAL = STATUS_CODES['optimal']

#: Slices of the bundled bags where the box comes to the line: (bag, start s, end s).
SLICES = {'approach_retreat': (0.0, 7.0), 'static_block': (3.0, 9.0)}


def _synthetic(position, duration_s: float, gap=None):
    """A 100 Hz recording of a box standing at ``position``, received 4 ms late.

    ``gap`` = (start, end) in s from the first sample drops the samples in between.
    """
    offsets = np.arange(0.0, duration_s + 1e-9, 0.01)
    if gap is not None:
        offsets = offsets[(offsets < gap[0]) | (offsets > gap[1])]
    stamps = T0 + offsets
    return stamps, stamps + 0.004, np.tile(np.asarray(position, dtype=float), (len(stamps), 1))


def _slice(name: str):
    start, end = SLICES[name]
    rec = read_obstacle_recording(BAGS / name)
    t = rec.stamps_s - rec.stamps_s[0]
    keep = (t >= start) & (t <= end)
    return rec.stamps_s[keep], rec.log_stamps_s[keep], rec.positions[keep]


@pytest.fixture(scope='module')
def far_log() -> ClosedLoopLog:
    """5 s with the box 1.5 m behind the robot."""
    return run_closed_loop(CONFIG, *_synthetic(FAR, 5.0))


@pytest.fixture(scope='module')
def parked_log() -> ClosedLoopLog:
    """6 s with the box parked on the line at y = 0."""
    return run_closed_loop(CONFIG, *_synthetic(PARKED, 6.0))


@pytest.fixture(scope='module')
def bag_logs() -> dict:
    """A run over each bag slice: {name: (recording, log)}."""
    return {name: (_slice(name), run_closed_loop(CONFIG, *_slice(name))) for name in SLICES}


@pytest.mark.parametrize('name', sorted(SLICES))
def test_summary_on_a_bag_slice_has_the_contract_keys_and_is_safe(bag_logs, name) -> None:
    """summary.json of docs/INTERFACES.md: every key, consistent values, valid JSON, no contact."""
    (stamps, _, _), log = bag_logs[name]
    summary = summarize(log, CONFIG.filter.gamma)
    assert set(summary) == SUMMARY_KEYS
    for key in ('qp_solve_us', 'filter_step_us'):
        stats = summary[key]
        assert set(stats) == {'median', 'p99', 'max'}
        assert 0.0 < stats['median'] <= stats['p99'] <= stats['max']
    json.dumps(summary, allow_nan=False)  # strict JSON: no NaN or Infinity
    assert summary['gamma'] == CONFIG.filter.gamma
    assert summary['cycles'] == log.cycles == int((stamps[-1] - stamps[0]) / PERIOD) + 1
    assert summary['duration_s'] == pytest.approx(stamps[-1] - stamps[0], abs=PERIOD)
    assert summary['min_distance_m'] == pytest.approx(float(log.distance_actual.min()))
    assert summary['min_barrier'] == pytest.approx(float(np.nanmin(log.barrier)))
    assert 0 <= summary['infeasible_cycles'] <= summary['fallback_cycles'] <= log.cycles
    assert 0.0 <= summary['path_progress'] <= 1.0
    assert summary['tracking_rmse_m'] >= 0.0
    # The box comes within reach of the arm in both slices, and nothing touches.
    assert summary['min_distance_m'] < 0.1
    assert summary['collision_samples'] == 0 and summary['min_distance_m'] > 0.0


def test_far_obstacle_the_robot_tracks_the_line(far_log) -> None:
    """Nothing in the way: path_progress > 0.9, tracking RMSE < 1 cm, every QP optimal."""
    summary = summarize(far_log, CONFIG.filter.gamma)
    assert summary['path_progress'] > 0.9
    assert summary['tracking_rmse_m'] < 0.01
    assert summary['collision_samples'] == 0 and summary['infeasible_cycles'] == 0
    # Only the first cycles are stops: before the first sample has arrived (stale), then
    # while the new track has too few samples for a velocity (uncertain, 0.1 s at most).
    start = far_log.t - far_log.t[0] < 0.1
    assert np.all(np.isin(far_log.status[start], (STALE_CODE, STATUS_CODES['uncertain'],
                                                  OPTIMAL)))
    assert np.all(far_log.status[~start] == OPTIMAL)
    # The flange went to line_end and turned back.
    y = far_log.flange_actual[:, 1]
    assert y.max() > CONFIG.task.line_end[1] - 0.02
    assert y[-1] < y.max() - 0.1


@pytest.mark.parametrize('delay_s', [
    0.1,
    0.04,
    0.104,  # exactly 13 periods: at epoch stamps float rounding once made it act as 14
])
def test_actual_position_is_the_command_sent_tau_earlier(delay_s: float) -> None:
    """q_actual(t) = q_cmd(t − τ) (zero-order hold on the 125 Hz command grid), q0 before."""
    config = replace(CONFIG, delay_s=delay_s)
    log = run_closed_loop(config, *_synthetic((1.2, -0.2, 0.7), 2.0))
    lag = math.ceil(delay_s / PERIOD - 1e-6)  # cycles until a command takes effect
    assert np.ptp(log.q_cmd, axis=0).max() > 0.1  # the robot really moves
    for i in range(log.cycles):
        expected = log.q_actual[0] if i < lag else log.q_cmd[i - lag]
        np.testing.assert_array_equal(log.q_actual[i], expected, err_msg=f'cycle {i}')
    np.testing.assert_array_equal(log.q_actual[:lag], np.tile(log.q_actual[0], (lag, 1)))
    np.testing.assert_allclose(log.flange_actual[lag:], log.flange_cmd[:-lag], atol=1e-12)


def test_parked_obstacle_stops_the_flange_and_the_reference_waits(parked_log) -> None:
    """A box on the line: the flange stops short of it, and the reference waits behind it."""
    summary = summarize(parked_log, CONFIG.filter.gamma)
    assert summary['collision_samples'] == 0
    assert np.all(parked_log.distance_actual > 0.0)
    flange = [name for name in parked_log.control_point_names].index('flange')
    assert parked_log.distance_actual[:, flange].min() > 0.0
    box_y = PARKED[1]
    y = parked_log.flange_actual[:, 1]
    flange_radius = CONFIG.control_points[flange].radius
    assert y.max() < box_y - flange_radius - CONFIG.filter.obstacle_radius
    assert y[-1] > box_y - 0.25  # it came close, it did not stall far away
    # The reference does not run away: it stays behind the box, within wait_error of the
    # flange (it waits, or steps back to the flange and tries again), for the last 2 s.
    last = parked_log.t >= parked_log.t[-1] - 2.0
    ref_y = parked_log.reference[last, 1]
    assert ref_y.max() < box_y - flange_radius - CONFIG.filter.obstacle_radius
    assert np.ptp(ref_y) <= CONFIG.task.wait_error_m
    lead = np.linalg.norm(parked_log.reference[last] - parked_log.flange_actual[last], axis=1)
    assert lead.max() <= CONFIG.task.wait_error_m + 0.005
    assert summary['path_progress'] < 0.5


def test_stale_obstacle_stops_the_robot_and_recovers() -> None:
    """A 1 s occlusion: the filter brakes to a stop on stale data, then resumes the task."""
    log = run_closed_loop(CONFIG, *_synthetic(FAR, 4.0, gap=(1.0, 2.0)))
    seconds = log.t - log.t[0]
    stale = log.status == STALE_CODE
    # Stale from obstacle_timeout after the last prediction before the gap (as the node
    # judges it: the age of the prediction at t + τ) until the first sample after it.
    assert not np.any(stale[(seconds > 0.1) & (seconds < 1.0 + CONFIG.obstacle_timeout_s - 0.01)])
    assert np.all(stale[(seconds > 1.0 + CONFIG.obstacle_timeout_s + 0.01)
                        & (seconds < 2.0)])
    assert not np.any(stale[(seconds > 2.05)])
    stopped = (seconds > 1.6) & (seconds < 2.0)
    np.testing.assert_array_equal(log.v_cmd[stopped], 0.0)
    assert np.ptp(log.q_cmd[stopped], axis=0).max() == 0.0
    assert np.all(np.isnan(log.solve_us[stale]))
    moving_again = seconds > 2.5
    assert np.abs(log.v_cmd[moving_again]).max() > 0.1


def _assert_same_logs(first: ClosedLoopLog, second: ClosedLoopLog, atol: float) -> None:
    for item in fields(ClosedLoopLog):
        if item.name in TIMING_FIELDS:
            continue
        a, b = getattr(first, item.name), getattr(second, item.name)
        if isinstance(a, np.ndarray) and a.dtype.kind == 'f' and atol:
            np.testing.assert_allclose(a, b, rtol=0.0, atol=atol, err_msg=item.name)
        elif isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=item.name)
        else:
            assert a == b, item.name


def test_runs_are_deterministic(bag_logs) -> None:
    """Same recording, same config: the same logs (apart from measured compute times).

    With DAQP bit for bit. With ProxQP (the default) every decision, status and count is the
    same and every number within 1e-12: ProxQP's vectorised Eigen kernels sum in an order
    set by where its own working arrays happen to lie in memory (measured: a few ULP, 3e-17
    rad in q_cmd, in a few % of the cycles of a run with the link capsules' rows).
    """
    _, first = bag_logs['approach_retreat']
    second = run_closed_loop(CONFIG, *_slice('approach_retreat'))
    _assert_same_logs(first, second, atol=1e-12)
    exact = replace(CONFIG, filter=replace(CONFIG.filter, settings=replace(
        CONFIG.filter.settings, qp_solver='daqp')))
    runs = [run_closed_loop(exact, *_slice('approach_retreat')) for _ in range(2)]
    _assert_same_logs(*runs, atol=0.0)


def test_bad_input_raises() -> None:
    """One sample is no recording; a negative delay is no config."""
    stamps, logs, positions = _synthetic(FAR, 0.0)
    with pytest.raises(ConfigError, match='two'):
        run_closed_loop(CONFIG, stamps, logs, positions)
    with pytest.raises(ConfigError, match='delay_s'):
        replace(CONFIG, delay_s=-0.1)


def test_the_ssm_baseline_stops_for_the_person_and_the_cbf_gets_more_done() -> None:
    """walk_around, ISO/TS 15066 SSM against the CBF filter, the same loop otherwise.

    SSM scales the line task's speed down to a protective stop while the separation is under
    S_p: the robot never touches the box while it moves (every contact is the box walking
    into the stopped arm), it stops for most of the run and gets less done; the CBF filter
    moves out of the way, with no contact at all, and covers more of the line.
    """
    recording = read_obstacle_recording(BAGS / 'walk_around')
    runs = {}
    for method in ('cbf', 'ssm'):
        config = ExperimentConfig(method=method)
        log = run_closed_loop(config, recording.stamps_s, recording.log_stamps_s,
                              recording.positions, 'box')
        runs[method] = (summarize(log, config.filter.gamma), log)
    cbf, (ssm, ssm_log) = runs['cbf'][0], runs['ssm']
    assert cbf['collision_samples'] == 0
    assert ssm['collision_samples'] == collisions_at_rest(ssm_log)
    assert 0.3 < float(np.mean(ssm_log.speed_scale == 0.0)) < 0.9  # stopped, not always
    assert float(np.max(ssm_log.speed_scale)) == 1.0  # full speed where the box is far
    assert cbf['path_progress'] > 1.5 * ssm['path_progress']
    with pytest.raises(ConfigError, match="method must be one of cbf, ssm, got 'iso'"):
        ExperimentConfig(method='iso')
