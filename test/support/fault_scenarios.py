"""Synthetic mocap recordings for the fault classes (test_faults_offline.py, and live).

Each returns ``(stamps_s, log_stamps_s, positions)`` as :func:`run_closed_loop` takes them:
a 100 Hz box corner with 1 mm noise, received 4 ms after its stamp, in the experiment's world
(the flange moves along x = 0.8 m, z = 0.5 m, from y = -0.4 m toward y = +0.4 m at 0.25 m/s,
ramping up over its first second).
"""

from __future__ import annotations

import numpy as np

T0 = 1_700_000_000.0  # the bags' clock
RATE_HZ = 100.0
LATENCY_S = 0.004
NOISE_M = 0.001
FAR = np.array([0.8, 1.6, 0.5])
"""Far along the line, beyond its end."""


def _recording(t: np.ndarray, positions: np.ndarray, seed: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    noisy = positions + rng.normal(0.0, NOISE_M, positions.shape)
    stamps = T0 + t
    return stamps, stamps + LATENCY_S, noisy


def _path(t: np.ndarray, waypoints: list[tuple[float, np.ndarray]]) -> np.ndarray:
    """Positions at ``t`` along straight segments between (time, position) waypoints."""
    times = np.array([w[0] for w in waypoints])
    points = np.array([w[1] for w in waypoints], dtype=float)
    return np.column_stack([np.interp(t, times, points[:, i]) for i in range(3)])


def fast_approach(speed_mps: float, duration_s: float = 6.0, seed: int = 1):
    """The box waits far along the line, then comes toward the flange at ``speed_mps``.

    It starts at 2.0 s from y = 1.6 m and stops on the line at y = 0.45 m, just beyond the
    line's end, where the flange arrives about 1 s later: the filter must know where it is
    and hold the flange back.
    """
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    stop = np.array([0.8, 0.45, 0.5])
    arrive = 2.0 + float(np.linalg.norm(FAR - stop)) / speed_mps
    return _recording(t, _path(t, [(0.0, FAR), (2.0, FAR), (arrive, stop),
                                   (duration_s, stop)]), seed)


def lunge(speed_mps: float, duration_s: float = 5.0, seed: int = 5):
    """A hand lunges at the moving flange from the side at ``speed_mps`` and stops short.

    From 2.0 s the box comes along −x from x = 1.8 m toward where the flange will be
    (y = 0.19 m, z = 0.5 m at 2.5 s unhindered) and stops 0.12 m from the line: 1 cm beyond
    the spheres' contact, 4 cm inside the filter's margin. A filter that knows the hand's
    velocity moves the arm back in time; one that sees it standing still, or late, does not.
    """
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    start = np.array([1.8, 0.19, 0.5])
    stop = np.array([0.92, 0.19, 0.5])
    arrive = 2.0 + float(np.linalg.norm(start - stop)) / speed_mps
    return _recording(t, _path(t, [(0.0, start), (2.0, start), (arrive, stop),
                                   (duration_s, stop)]), seed)


def pursuit(speed_mps: float, duration_s: float = 5.0, seed: int = 6):
    """The box runs at the flange at ``speed_mps`` and on through it, beyond any escape.

    From 2.0 s along −x from x = 1.8 m, through the line at y = 0.19 m and on to x = −0.2 m
    (a person falling onto the arm): faster than the arm can get out of the way.
    """
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    start = np.array([1.8, 0.19, 0.5])
    end = np.array([-0.2, 0.19, 0.5])
    arrive = 2.0 + float(np.linalg.norm(start - end)) / speed_mps
    return _recording(t, _path(t, [(0.0, start), (2.0, start), (arrive, end),
                                   (duration_s, end)]), seed)


def reappearance(duration_s: float = 6.0, seed: int = 2):
    """The box is occluded at 1.5 s far away and reappears at 2.5 s on the line, moving.

    From its reappearance it comes along the line toward the flange at 2 m/s (a walking
    person) and stops at y = 0.3 m.
    """
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    seen = (t < 1.5) | (t >= 2.5)
    start = np.array([0.8, 0.9, 0.5])
    stop = np.array([0.8, 0.3, 0.5])
    path = _path(t, [(0.0, FAR), (2.5, FAR), (2.5 + 1e-9, start), (2.8, stop),
                     (duration_s, stop)])
    stamps, logs, positions = _recording(t, path, seed)
    return stamps[seen], logs[seen], positions[seen]


def two_sources(duration_s: float = 6.0, seed: int = 3, spoof_first: bool = True):
    """Two streams on one topic: the real box walks onto the line, a spoof stays far away.

    Both publish at 100 Hz, half a period apart. The first one starts at 0 s, the other at
    1.0 s (``spoof_first``: the spoof, a bag left playing or a second mocap system, is
    first, so a tracker that locks on its first source follows the spoof). From 2.0 s the
    real box walks at 1 m/s along the line toward the flange, to y = 0.2 m, and stands.

    Returns:
        (stamps, log stamps, positions) of the merged stream, and the real box's (stamps,
        positions) without noise, for measuring clearance.
    """
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    stop = np.array([0.8, 0.2, 0.5])
    real = _path(t, [(0.0, FAR), (2.0, FAR), (3.4, stop), (duration_s, stop)])
    spoof = np.tile(np.array([-1.2, -1.0, 0.8]), (t.size, 1))
    late = t >= 1.0
    if spoof_first:
        streams = [_recording(t, spoof, seed), _recording(t[late] + 0.005, real[late], seed + 1)]
        truth = (T0 + t[late] + 0.005, real[late])
    else:
        streams = [_recording(t, real, seed), _recording(t[late] + 0.005, spoof[late], seed + 1)]
        truth = (T0 + t, real)
    stamps, logs, positions = (np.concatenate([s[k] for s in streams]) for k in range(3))
    order = np.argsort(logs, kind='stable')
    return (stamps[order], logs[order], positions[order]), truth


def clearance(log, truth_stamps: np.ndarray, truth_positions: np.ndarray,
              radii: np.ndarray) -> np.ndarray:
    """Smallest sphere distance (m) per cycle of the robot as it was against a true track."""
    from cbf_safety.experiment.closed_loop import ExperimentConfig
    robot = ExperimentConfig().robot()
    box = np.column_stack([np.interp(log.t, truth_stamps, truth_positions[:, i])
                           for i in range(3)])
    out = np.empty(log.cycles)
    for i in range(log.cycles):
        points, _ = robot.positions(log.q_actual[i])
        out[i] = np.min(np.linalg.norm(points - box[i], axis=1) - radii)
    return out


def parked_far(duration_s: float = 6.0, seed: int = 4):
    """The box stands far from the robot the whole time (for robot-side faults)."""
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    return _recording(t, np.tile(np.array([-1.5, 0.0, 1.0]), (t.size, 1)), seed)
