"""The line task of Section VII-B: a back-and-forth reference that waits, and its PD law."""

import numpy as np
import pinocchio as pin
import pytest

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.nominal_task import LineTask, LineTaskConfig

CONFIG = LineTaskConfig()  # (0.8, −0.4, 0.5) → (0.8, 0.4, 0.5) at 0.25 m/s
START, END = CONFIG.line_start, CONFIG.line_end
LENGTH = CONFIG.length_m
DT = 0.008
ZERO = np.zeros(3)
DOWN = np.diag([1.0, -1.0, -1.0])


def _follow(task: LineTask, t: float, position=None) -> np.ndarray:
    """One update with the flange at ``position`` (default: on the reference), at rest."""
    p = task.reference()[0] if position is None else np.asarray(position, dtype=float)
    return task.update(t, p, task.orientation, ZERO, ZERO)


def test_reference_goes_back_and_forth_between_the_ends_at_speed() -> None:
    """Tracked perfectly, the reference is the triangle wave start → end → start at ``speed``."""
    task = LineTask(CONFIG, DOWN)
    period = 2.0 * LENGTH / CONFIG.speed  # 6.4 s
    times = np.arange(0.0, 1.5 * period, DT)
    refs, dirs = [], []
    for t in times:
        _follow(task, t)
        ref, direction = task.reference()
        refs.append(ref.copy())
        dirs.append(direction.copy())
    refs, dirs = np.array(refs), np.array(dirs)
    np.testing.assert_allclose(task.progress_m, CONFIG.speed * times[-1], rtol=1e-9)
    # On the segment, with the analytic triangle wave as the position along it.
    phase = np.mod(CONFIG.speed * times, 2.0 * LENGTH)
    along = np.where(phase <= LENGTH, phase, 2.0 * LENGTH - phase)
    unit = (END - START) / LENGTH
    np.testing.assert_allclose(refs, START + along[:, None] * unit, atol=1e-9)
    # It reaches both ends, turns there, and moves at speed in between.
    assert np.min(np.linalg.norm(refs - END, axis=1)) < CONFIG.speed * DT
    assert np.min(np.linalg.norm(refs[len(refs) // 2:] - START, axis=1)) < CONFIG.speed * DT
    assert {tuple(np.round(d, 12)) for d in dirs} == {tuple(unit), tuple(-unit)}
    steps = np.linalg.norm(np.diff(refs, axis=0), axis=1)
    turning = np.abs(np.diff(dirs @ unit)) > 0
    np.testing.assert_allclose(steps[~turning], CONFIG.speed * DT, rtol=1e-6)
    # The explicit-progress form agrees: the far end at L, back at the start at 2L.
    np.testing.assert_allclose(task.reference(LENGTH)[0], END, atol=1e-12)
    np.testing.assert_allclose(task.reference(2.0 * LENGTH)[0], START, atol=1e-12)
    np.testing.assert_allclose(task.reference(2.5 * LENGTH)[1], unit)


def test_pd_law_points_toward_the_reference() -> None:
    """u_des: kp (p_ref − p) − kd ṗ (+ kd ṗ_ref), and the orientation part turns back."""
    task = LineTask(CONFIG, DOWN)
    ref = task.reference()[0]
    # Flange at rest, 0.1 m off (≥ wait_error, so the reference itself is not moving).
    offset = np.array([0.06, 0.0, -0.08])
    u = task.update(0.0, ref + offset, DOWN, ZERO, ZERO)
    np.testing.assert_allclose(u[:3], -CONFIG.kp * offset, atol=1e-12)
    np.testing.assert_allclose(u[3:], 0.0, atol=1e-12)
    # Moving away: the damping term pulls back as well.
    velocity = np.array([0.0, 0.0, -0.2])
    u = task.update(0.0, ref + offset, DOWN, velocity, ZERO)
    np.testing.assert_allclose(u[:3], -CONFIG.kp * offset - CONFIG.kd * velocity, atol=1e-12)
    # On the reference at rest: accelerate along the line, toward where it is going.
    task = LineTask(CONFIG, DOWN)
    u = _follow(task, 0.0)
    direction = task.reference()[1]
    np.testing.assert_allclose(u[:3], CONFIG.kd * CONFIG.speed * direction, atol=1e-12)
    # Turned 0.1 rad about z: the angular acceleration turns it back about −z.
    turned = pin.exp3(np.array([0.0, 0.0, 0.1])) @ DOWN
    u = task.update(0.0, task.reference()[0], turned, ZERO, ZERO)
    np.testing.assert_allclose(u[3:], [0.0, 0.0, -CONFIG.kp_rotation * 0.1], atol=1e-9)
    spin = np.array([0.3, 0.0, 0.0])
    u = task.update(0.0, task.reference()[0], DOWN, ZERO, spin)
    np.testing.assert_allclose(u[3:], -CONFIG.kd_rotation * spin, atol=1e-12)


def test_reference_waits_while_the_flange_is_held_back_and_resumes() -> None:
    """Held ≥ wait_error away the progress stops exactly; tracked again it ramps to speed."""
    task = LineTask(CONFIG, DOWN)
    t = 0.0
    for _ in range(100):  # 0.8 s of normal tracking
        _follow(task, t)
        t += DT
    progress_free = task.progress_m
    assert progress_free == pytest.approx(CONFIG.speed * (t - DT))
    # An obstacle holds the flange 0.1 m off the line, next to the reference.
    held = task.reference()[0] + np.array([0.1, 0.0, 0.0])
    for _ in range(250):  # 2 s
        _follow(task, t, held)
        t += DT
    assert task.progress_m == progress_free
    # Held on the line, behind the reference: it runs ahead at most wait_error and stops.
    behind = task.reference()[0]
    for _ in range(250):
        _follow(task, t, behind)
        t += DT
    lead = task.progress_m - progress_free
    assert 0.5 * CONFIG.wait_error_m <= lead <= CONFIG.wait_error_m
    before = task.progress_m
    for _ in range(50):
        _follow(task, t, behind)
        t += DT
    assert task.progress_m - before < 1e-6
    # Free again: it moves on from where it stood, its speed ramping up over ramp_time_s
    # (rate k·DT/ramp at step k), then at full speed.
    start = task.progress_m
    for _ in range(100):
        _follow(task, t)
        t += DT
    ramp = CONFIG.speed * DT * DT / CONFIG.ramp_time_s * sum(range(1, 101))
    assert task.progress_m - start == pytest.approx(ramp, rel=1e-6)
    for _ in range(100):
        _follow(task, t)
        t += DT
    assert task.rate == 1.0


def test_reference_steps_back_to_a_flange_pushed_back_along_the_line() -> None:
    """Farther than wait_error off: the reference moves to the flange's place on the line,
    but never past the ends of the current leg (on both legs).
    """
    unit = (END - START) / LENGTH
    task = LineTask(CONFIG, DOWN)
    task.progress_m = 0.3  # outbound, at y = -0.1
    _follow(task, 0.0)
    _follow(task, 0.0, START + 0.2 * unit + [0.0, 0.0, 0.01])  # 0.1 m behind, 1 cm above
    assert task.progress_m == pytest.approx(0.2)
    _follow(task, 0.0, START - 0.2 * unit)  # pushed beyond line_start
    assert task.progress_m == 0.0
    # Return leg: travelling toward line_start, "behind" is toward line_end.
    task.progress_m = LENGTH + 0.2  # at y = +0.2, moving -y
    _follow(task, 0.0, END - 0.05 * unit)  # 0.15 m behind
    assert task.progress_m == pytest.approx(LENGTH + 0.05)
    np.testing.assert_allclose(task.reference()[0], END - 0.05 * unit, atol=1e-12)
    _follow(task, 0.0, END + 0.3 * unit)
    assert task.progress_m == pytest.approx(LENGTH)
    # Pushed ahead of the reference: it moves ahead to the flange (waiting there would be a
    # deadlock: the flange is never "within wait_error" of a reference left behind) ...
    task.progress_m = 0.3
    _follow(task, 0.0, START + 0.5 * unit)
    assert task.progress_m == pytest.approx(0.5)
    # ... but not past the end of the leg.
    _follow(task, 0.0, END + 0.3 * unit)
    assert task.progress_m == pytest.approx(LENGTH, abs=1e-6)
    assert task.progress_m < LENGTH


def test_reference_never_runs_backwards_in_time() -> None:
    """An older stamp (clock jump) does not move the reference back, nor forward."""
    task = LineTask(CONFIG, DOWN)
    _follow(task, 1.0)
    _follow(task, 2.0)
    progress = task.progress_m
    _follow(task, 1.5)
    assert task.progress_m == progress
    task.reset()
    assert task.progress_m == 0.0
    np.testing.assert_allclose(task.reference()[0], START)


@pytest.mark.parametrize('point, expected', [
    ((0.8, 0.1, 0.5), 0.0),          # on the segment
    ((0.8, 0.4, 0.5), 0.0),          # at an end
    ((0.9, 0.0, 0.5), 0.1),          # beside it
    ((0.8, -0.2, 0.2), 0.3),         # below it
    ((0.8, 0.7, 0.5), 0.3),          # beyond the end along the line
    ((0.8, -0.8, 0.8), 0.5),         # beyond the start, off the line: to the end point
])
def test_line_distance_is_the_distance_to_the_segment(point, expected) -> None:
    """line_distance: 0 on the segment, perpendicular beside it, to the end point beyond it."""
    assert LineTask(CONFIG, DOWN).line_distance(point) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize('kwargs, name', [
    ({'line_start': [0.8, -0.4]}, 'line_start'),
    ({'line_end': [0.8, np.nan, 0.5]}, 'line_end'),
    ({'line_end': [0.8, -0.4, 0.5]}, 'line_start and line_end'),
    ({'speed': 0.0}, 'speed'),
    ({'kp': -1.0}, 'kp'),
    ({'kd': np.inf}, 'kd'),
    ({'kp_rotation': 0.0}, 'kp_rotation'),
    ({'wait_error_m': np.nan}, 'wait_error_m'),
])
def test_bad_config_raises(kwargs, name) -> None:
    """Every bad value raises ConfigError naming it."""
    with pytest.raises(ConfigError, match=name):
        LineTaskConfig(**kwargs)


def test_a_protective_stop_brakes_the_flange_where_it_is() -> None:
    """speed_scale 0 (SSM's protective stop): the reference comes to the flange's place on
    the line, so u_des only brakes (−kd ṗ along the line), never pulls the flange onward to
    a reference ahead of it; with the scale back the task resumes from there."""
    task = LineTask(CONFIG, DOWN)
    for k in range(100):                       # 0.8 s at full speed
        _follow(task, k * DT)
    lagging = task.reference()[0] - 0.02 * task.reference()[1]   # 2 cm behind, moving
    velocity = CONFIG.speed * task.reference()[1]
    u = task.update(100 * DT, lagging, DOWN, velocity, ZERO, speed_scale=0.0)
    np.testing.assert_allclose(task.reference()[0], lagging, atol=1e-12)
    np.testing.assert_allclose(u[:3], -CONFIG.kd * velocity, atol=1e-12)
    assert task.rate == 0.0
    held = task.progress_m
    u = task.update(101 * DT, lagging, DOWN, ZERO, ZERO, speed_scale=0.0)
    assert task.progress_m == held
    np.testing.assert_allclose(u[:3], 0.0, atol=1e-12)          # at rest: held there
    for k in range(102, 400):                                     # the scale back: resumes
        _follow(task, k * DT)
    assert task.progress_m > held + 0.3
