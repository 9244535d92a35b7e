#!/usr/bin/env python3
"""Generate the bundled synthetic obstacle bags (``bags/<name>/``, rosbag2 MCAP folders).

The bags stand in for the VICON recordings of paper Sec. VII (a box corner tracked at
100 Hz and streamed by vicon_bridge as ``geometry_msgs/msg/TransformStamped``). They are
SYNTHETIC: a scripted motion (minimum-jerk moves between waypoints, along straight lines
or around the robot's base axis), plus Gaussian measurement noise, occluded (missing)
frames and receive latency, all drawn from a seeded RNG, so

    .venv/bin/python bags/make_bags.py

rebuilds identical bags. ``--out DIR`` writes them elsewhere, ``--only NAME`` one bag.

Scenario (fixed; other parts of the package use these numbers): a CR-15iA-like arm at the
world origin (z up) whose flange moves back and forth on the line from (0.80, -0.40, 0.50)
to (0.80, 0.40, 0.50) m. Every box trajectory stays outside a vertical cylinder of radius
0.45 m around the base axis, at 0.2 <= z <= 1.6 m, with speed <= 1.0 m/s and acceleration
<= 2.8 m/s^2 (human arm motion); the script checks this before writing.

The ``person_*`` bags are a whole person (SYNTHETIC too) as a marker-based full-body
mocap suit would stream it: ``geometry_msgs/msg/PoseArray`` on ``/poses`` at 100 Hz, six
keypoints in the order of KEYPOINTS (head, torso, left elbow, right elbow, left hand,
right hand), NaN positions for occluded keypoints, empty arrays while nobody is in the
tracked volume. A body model (adult dimensions, a trunk that leans, two-link arms) walks,
turns, bends and moves its hands by minimum-jerk moves; the script checks speeds <= 2.0
m/s, accelerations <= 10 m/s^2, segment lengths, the base keep-out cylinder (0.35 m) and
the torso's distance from the line (>= 0.45 m) before writing.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from cbf_safety.experiment.bag_io import ResultBagWriter, stamp_fields

TOPIC = '/vicon/box/box'
FRAME_ID = 'world'
CHILD_FRAME_ID = 'vicon/box/box'
MSGTYPE = 'geometry_msgs/msg/TransformStamped'

EPOCH_NS = 1_700_000_000 * 1_000_000_000  # first sample's stamp, ns since 1970
RATE_HZ = 100
DT_NS = 1_000_000_000 // RATE_HZ

NOISE_SIGMA_M = 0.001  # per axis, i.i.d. Gaussian
SINGLE_DROP_PROB = 0.01  # per frame
BURST_LENGTHS = (3, 10)  # frames, inclusive
LATENCY_MIN_MS, LATENCY_MAX_MS = 2.0, 9.0  # receive time - stamp

MAX_SPEED = 1.0  # m/s, cap on every move's peak speed
MAX_ACCEL = 2.8  # m/s^2, cap on every move's peak acceleration
BASE_RADIUS = 0.45  # m, keep-out cylinder around the base axis
MIN_RADIUS = 0.50  # m, what the noise-free paths keep (noise stays well inside the gap)
Z_RANGE = (0.2, 1.6)  # m

LINE_START = np.array([0.80, -0.40, 0.50])  # the arm's nominal line, m
LINE_END = np.array([0.80, 0.40, 0.50])


@dataclass(frozen=True)
class Move:
    """One minimum-jerk move to a waypoint, then a hold.

    Attributes:
        target: Waypoint (x, y, z), m.
        peak_speed: Wanted peak speed, m/s (lowered if MAX_ACCEL would be exceeded).
        hold: Time to stay at the waypoint after arriving, s.
        path: 'line' (straight) or 'arc' (radius, azimuth about the base axis and z
            interpolated together: walking around the robot).
    """

    target: tuple[float, float, float]
    peak_speed: float
    hold: float
    path: str = 'line'


@dataclass(frozen=True)
class Scenario:
    """A bag: start point, initial hold, moves; a final hold fills up to duration_s."""

    name: str
    seed: int
    duration_s: float
    start: tuple[float, float, float]
    start_hold: float
    moves: tuple[Move, ...]
    summary: str


SCENARIOS = (
    Scenario(
        name='walk_around', seed=20240701, duration_s=50.0,
        start=(1.10, -1.05, 0.90), start_hold=2.0,
        summary='operator carries the box around the front of the robot, several times '
                'toward the arm / across the line region, then away',
        moves=(
            Move((1.35, -0.45, 0.75), 0.6, 0.5, 'arc'),
            Move((0.92, -0.28, 0.58), 0.7, 1.2),
            Move((1.40, -0.20, 0.80), 0.6, 0.8),
            Move((1.30, 0.50, 0.85), 0.8, 0.4, 'arc'),
            Move((0.86, 0.22, 0.56), 0.9, 1.0),
            Move((0.88, -0.15, 0.60), 0.4, 0.6),
            Move((1.45, 0.05, 0.85), 0.7, 1.5),
            Move((0.45, 1.00, 0.90), 0.8, 0.8, 'arc'),
            Move((0.55, 0.50, 0.65), 0.6, 1.0),
            Move((0.50, 1.05, 0.85), 0.6, 0.6),
            Move((1.35, 0.10, 0.70), 0.9, 0.5, 'arc'),
            Move((0.84, 0.02, 0.52), 1.0, 2.0),
            Move((1.40, -0.35, 0.75), 0.6, 0.5),
            Move((0.60, -1.05, 0.90), 0.8, 1.0, 'arc'),
            Move((0.62, -0.48, 0.62), 0.6, 0.8),
            Move((1.05, -1.15, 0.90), 0.5, 0.0),
        )),
    Scenario(
        name='approach_retreat', seed=20240702, duration_s=30.0,
        start=(1.45, -0.25, 0.62), start_hold=1.2,
        summary='box pushed toward the arm\'s line (ending within 0.1 m of it) and pulled '
                'back, five times, peak speeds 0.3, 0.5, 0.7, 0.85, 1.0 m/s',
        moves=(
            Move((0.86, -0.25, 0.55), 0.3, 0.5),
            Move((1.45, 0.10, 0.65), 0.6, 0.8),
            Move((0.85, 0.10, 0.54), 0.5, 0.5),
            Move((1.45, 0.30, 0.60), 0.6, 0.8),
            Move((0.86, 0.30, 0.52), 0.7, 0.5),
            Move((1.45, -0.10, 0.62), 0.6, 0.8),
            Move((0.85, -0.10, 0.55), 0.85, 0.5),
            Move((1.45, 0.00, 0.66), 0.6, 0.8),
            Move((0.85, 0.00, 0.55), 1.0, 0.5),
            Move((1.45, 0.00, 0.66), 0.6, 0.0),
        )),
    Scenario(
        name='cross_path', seed=20240703, duration_s=25.0,
        start=(1.35, -0.55, 0.55), start_hold=1.5,
        summary='box carried across the line path seven times at flange height +-0.1 m, '
                'walking speeds 0.5-0.9 m/s',
        moves=(
            Move((0.58, -0.10, 0.50), 0.6, 0.3),
            Move((1.30, 0.30, 0.58), 0.7, 0.5),
            Move((0.60, 0.40, 0.45), 0.8, 0.3),
            Move((1.30, -0.05, 0.52), 0.9, 0.6),
            Move((0.60, -0.35, 0.58), 0.75, 0.3),
            Move((1.30, 0.10, 0.46), 0.85, 0.5),
            Move((0.62, 0.15, 0.55), 0.5, 0.3),
            Move((1.40, 0.60, 0.80), 0.6, 0.0),
        )),
    Scenario(
        name='static_block', seed=20240704, duration_s=25.0,
        start=(1.40, 0.65, 0.80), start_hold=3.0,
        summary='box brought onto the line at (0.80, 0.00, 0.52), held still for 10 s, '
                'taken away',
        moves=(
            Move((0.80, 0.00, 0.52), 0.5, 10.0),
            Move((1.40, -0.60, 0.85), 0.5, 0.0),
        )),
)


def _min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-jerk time scaling s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 and derivatives."""
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    ds = 30 * tau**2 * (1 - tau)**2
    dds = 60 * tau * (1 - tau) * (1 - 2 * tau)
    return s, ds, dds


def _path_point(a: np.ndarray, b: np.ndarray, kind: str, s: np.ndarray) -> np.ndarray:
    """Point(s) on the geometric path from a to b at path parameter(s) s in [0, 1]."""
    s = np.asarray(s, dtype=float)[..., None]
    if kind == 'line':
        return a + s * (b - a)
    if kind != 'arc':
        raise ValueError(f'unknown path kind {kind!r}')
    ra, rb = np.hypot(a[0], a[1]), np.hypot(b[0], b[1])
    ta, tb = np.arctan2(a[1], a[0]), np.arctan2(b[1], b[0])
    dt = (tb - ta + np.pi) % (2 * np.pi) - np.pi
    r = ra + s[..., 0] * (rb - ra)
    th = ta + s[..., 0] * dt
    z = a[2] + s[..., 0] * (b[2] - a[2])
    return np.stack([r * np.cos(th), r * np.sin(th), z], axis=-1)


def _move_duration(a: np.ndarray, b: np.ndarray, move: Move) -> float:
    """Shortest duration T giving peak speed <= move.peak_speed and accel <= MAX_ACCEL."""
    tau = np.linspace(0.0, 1.0, 2001)
    s, ds, dds = _min_jerk(tau)
    h = 1e-4
    p = _path_point(a, b, move.path, s)
    dp = (_path_point(a, b, move.path, np.clip(s + h, 0, 1))
          - _path_point(a, b, move.path, np.clip(s - h, 0, 1))) / (2 * h)
    ddp = (_path_point(a, b, move.path, np.clip(s + h, 0, 1)) - 2 * p
           + _path_point(a, b, move.path, np.clip(s - h, 0, 1))) / h**2
    v1 = np.linalg.norm(dp * ds[:, None], axis=1).max()  # peak speed for T = 1 s
    a1 = np.linalg.norm(ddp * ds[:, None]**2 + dp * dds[:, None], axis=1).max()
    peak = min(move.peak_speed, MAX_SPEED)
    return float(max(v1 / peak, np.sqrt(a1 / MAX_ACCEL)))


def true_trajectory(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free positions of the scenario on the 100 Hz grid.

    Returns:
        (t, p): times from the start, s, shape (N,); positions, m, shape (N, 3).
    """
    n = int(round(sc.duration_s * RATE_HZ)) + 1
    t = np.arange(n) / RATE_HZ
    p = np.empty((n, 3))
    p[:] = sc.start
    t0 = sc.start_hold
    a = np.asarray(sc.start, dtype=float)
    for move in sc.moves:
        b = np.asarray(move.target, dtype=float)
        T = _move_duration(a, b, move)
        inside = (t >= t0) & (t < t0 + T)
        s, _, _ = _min_jerk((t[inside] - t0) / T)
        p[inside] = _path_point(a, b, move.path, s)
        p[t >= t0 + T] = b
        t0 += T + move.hold
        a = b
    if t0 > sc.duration_s - 0.5:
        raise SystemExit(f'{sc.name}: moves last {t0:.2f} s, leaving < 0.5 s of the '
                         f'{sc.duration_s} s duration')
    return t, p


def check_trajectory(sc: Scenario, t: np.ndarray, p: np.ndarray) -> dict[str, float]:
    """Check the human-motion and keep-out limits of a noise-free trajectory.

    Returns:
        Figures for the report: peak speed, m/s; peak acceleration, m/s^2; smallest
        distance to the base axis, m; smallest distance to the nominal line, m.

    Raises:
        SystemExit: A limit is violated.
    """
    dt = 1.0 / RATE_HZ
    v = np.gradient(p, dt, axis=0)
    acc = np.gradient(v, dt, axis=0)
    figures = {
        'peak_speed': float(np.linalg.norm(v, axis=1).max()),
        'peak_accel': float(np.linalg.norm(acc, axis=1).max()),
        'min_radius': float(np.hypot(p[:, 0], p[:, 1]).min()),
        'min_line_distance': float(distance_to_line(p).min()),
        'z_min': float(p[:, 2].min()), 'z_max': float(p[:, 2].max()),
    }
    problems = []
    if figures['peak_speed'] > MAX_SPEED + 1e-3:
        problems.append(f'peak speed {figures["peak_speed"]:.3f} m/s')
    if figures['peak_accel'] > MAX_ACCEL + 0.05:
        problems.append(f'peak acceleration {figures["peak_accel"]:.3f} m/s^2')
    if figures['min_radius'] < MIN_RADIUS:
        problems.append(f'{figures["min_radius"]:.3f} m from the base axis')
    if not (Z_RANGE[0] <= figures['z_min'] and figures['z_max'] <= Z_RANGE[1]):
        problems.append(f'z in [{figures["z_min"]:.2f}, {figures["z_max"]:.2f}] m')
    if problems:
        raise SystemExit(f'{sc.name}: ' + '; '.join(problems))
    return figures


def distance_to_line(p: np.ndarray) -> np.ndarray:
    """Distance of points (N, 3) to the nominal line segment, m."""
    d = LINE_END - LINE_START
    s = np.clip((p - LINE_START) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (LINE_START + s[:, None] * d), axis=1)


@dataclass(frozen=True)
class Samples:
    """What the bag holds: the frames that were not occluded."""

    stamps_ns: np.ndarray  # (M,) header stamps
    log_ns: np.ndarray  # (M,) bag receive times
    positions: np.ndarray  # (M, 3) measured positions, m
    quaternions: np.ndarray  # (M, 4) x, y, z, w
    n_frames: int  # frames on the 100 Hz grid, incl. the missing ones


def synthesize(sc: Scenario) -> Samples:
    """Add noise, box orientation, latency and occlusions to the scenario's trajectory."""
    t, p = true_trajectory(sc)
    check_trajectory(sc, t, p)
    rng = np.random.default_rng(sc.seed)
    n = t.shape[0]

    measured = p + rng.normal(0.0, NOISE_SIGMA_M, size=p.shape)

    # Box yaw: the operator holds it facing the robot, with a slow wobble; small tilt.
    yaw = np.arctan2(-p[:, 1], -p[:, 0]) + 0.15 * np.sin(2 * np.pi * 0.11 * t + 1.0)
    pitch = np.deg2rad(3.0) * np.sin(2 * np.pi * 0.07 * t)
    roll = np.deg2rad(2.0) * np.sin(2 * np.pi * 0.05 * t + 0.5)
    angles = np.stack([yaw, pitch, roll], axis=1) + rng.normal(0.0, np.deg2rad(0.1), (n, 3))
    quats = Rotation.from_euler('ZYX', angles).as_quat()  # scalar last

    stamps_ns, log_ns = receive_times(rng, n)
    keep = ~dropped_frames(rng, distance_to_line(p) < 0.3)
    return Samples(stamps_ns[keep], log_ns[keep], measured[keep], quats[keep], n)


def receive_times(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Draw the receive latency of n frames on the 100 Hz stamp grid.

    Returns:
        (stamps_ns, log_ns): header stamps (exact 10 ms grid from EPOCH_NS) and bag log
        times (stamp + 2 ms + Gamma(2, 1 ms), capped at 9 ms, rounded to 1 us), ns.
    """
    latency_ms = np.clip(LATENCY_MIN_MS + rng.gamma(2.0, 1.0, n), LATENCY_MIN_MS,
                         LATENCY_MAX_MS)
    stamps_ns = EPOCH_NS + np.arange(n, dtype=np.int64) * DT_NS
    log_ns = stamps_ns + np.round(latency_ms * 1e3).astype(np.int64) * 1000
    return stamps_ns, log_ns


def dropped_frames(rng: np.random.Generator, near: np.ndarray) -> np.ndarray:
    """Draw the frames lost whole (the mask of missing frames, shape (n,)).

    ~1 % single frames, plus 3-5 bursts of 3-10 frames, a burst three times more likely
    to start where `near` is True (the arm hides markers there) and never in the first or
    last 2 s. The first and last frames are kept.
    """
    n = near.shape[0]
    missing = rng.random(n) < SINGLE_DROP_PROB
    weights = np.where(near, 3.0, 1.0)
    weights[: 2 * RATE_HZ] = 0.0
    weights[-2 * RATE_HZ:] = 0.0
    n_bursts = int(rng.integers(3, 6))
    starts = rng.choice(n, size=n_bursts, replace=False, p=weights / weights.sum())
    for start in starts:
        missing[start:start + int(rng.integers(BURST_LENGTHS[0], BURST_LENGTHS[1] + 1))] = True
    missing[0] = missing[-1] = False
    return missing


# --- Person bags: a whole person tracked by a marker-based full-body mocap suit ---------

PERSON_TOPIC = '/poses'
POSE_ARRAY = 'geometry_msgs/msg/PoseArray'
KEYPOINTS = ('head', 'torso', 'left_elbow', 'right_elbow', 'left_hand', 'right_hand')
HEAD, TORSO, L_ELBOW, R_ELBOW, L_HAND, R_HAND = range(6)

PERSON_NOISE_SIGMA_M = 0.0015  # per axis and keypoint, i.i.d. Gaussian
VOLUME_RADIUS = 3.0  # m: the suit is tracked within this distance of the base axis

# Body model of an adult, m. The trunk is a rigid line from the hip centre that leans
# forward by the lean angle; the head and the shoulders ride on it.
HIP_HEIGHT = 1.00  # standing
CHEST_UP = 0.30  # hip centre -> chest centre (1.30 m high standing)
NECK_UP = 0.45  # hip centre -> between the shoulders (1.45 m)
HEAD_UP, HEAD_FORWARD = 0.66, 0.05  # hip centre -> head centre (1.66 m)
SHOULDER_HALF_WIDTH = 0.19
UPPER_ARM = 0.30  # shoulder -> elbow
FOREARM = 0.40  # elbow -> hand (forearm and hand to the hand's centre)
MAX_REACH = 0.69  # shoulder -> hand at most (the elbow never locks straight)
MIN_REACH = 0.15
BOB, SWAY = 0.02, 0.015  # m: vertical bob (twice per stride) and sideways sway of the gait
ELBOW_POLE = (-0.35, 0.55, -0.75)  # where the elbows point: back, outward, down (yaw frame)
REST_POSE = (0.03, 0.06, -0.63)  # hand from its shoulder, hanging: forward, outward, up
CARRY_POSE = (0.32, -0.10, -0.42)  # hand from its shoulder, holding a part in front

# What the script checks before writing a person bag.
PERSON_MAX_SPEED = 2.0  # m/s, every keypoint (ISO 13855's hand/approach speed K)
PERSON_MAX_ACCEL = 10.0  # m/s^2, every keypoint
WALK_SPEEDS = ((1.0, 1.4), (1.6, 2.0))  # m/s, cruise speeds allowed: normal, brisk
PERSON_BASE_RADIUS = 0.35  # m, nothing of the person nearer the base axis
TORSO_LINE_DISTANCE = 0.45  # m, horizontal distance of the torso from the flange line
SEGMENT_TOLERANCE = 0.02  # m, measured segment lengths vs the model's

# Occlusion of single keypoints (NaN in an array that keeps its six poses).
KEYPOINT_DROP_PROB = (0.002, 0.002, 0.004, 0.004, 0.006, 0.006)  # per frame
KEYPOINT_BURST_RATE = (0.02, 0.02, 0.10, 0.10, 0.30, 0.30)  # bursts per tracked second
KEYPOINT_BURSTS = (3, 15)  # frames, inclusive


@dataclass(frozen=True)
class Walk:
    """The person walks in a straight line from where they are to `to`.

    The speed ramps up from rest over `ramp` s (the minimum-jerk profile as a speed
    fraction), cruises at `speed`, and ramps down to rest at `to`.

    Attributes:
        t: Start, s.
        to: Where the hip centre ends, (x, y), m.
        speed: Cruise speed, m/s (within WALK_SPEEDS).
        ramp: Time to reach (and to shed) the cruise speed, s.
        arm_swing: Fore-aft swing of a hanging ('rest') hand at full stride, +- m.
    """

    t: float
    to: tuple[float, float]
    speed: float
    ramp: float = 1.2
    arm_swing: float = 0.10


@dataclass(frozen=True)
class Key:
    """A body channel (yaw, deg; lean, deg; hip height, m) moves to `value` in [t, t + dur]."""

    t: float
    dur: float
    value: float


@dataclass(frozen=True)
class Reach:
    """A hand moves (minimum jerk) in [t, t + dur] to `to` and stays there.

    `to` is a world point (x, y, z), m, or a pose that moves with the body: 'rest' (hanging
    at the side, swinging while walking) or 'carry' (in front of the belly, holding a part).
    """

    t: float
    dur: float
    to: tuple[float, float, float] | str


@dataclass(frozen=True)
class PersonScenario:
    """A person bag: where the person starts, their walks, body keys and hand moves."""

    name: str
    seed: int
    duration_s: float
    start: tuple[float, float]  # hip centre (x, y), m, standing, hands at 'rest'
    yaw: float  # heading at the start, deg (0: facing +x)
    walks: tuple[Walk, ...]
    turns: tuple[Key, ...]  # yaw, deg
    leans: tuple[Key, ...]  # forward bend of the trunk at the hips, deg
    hips: tuple[Key, ...]  # hip centre height, m (knees bent below HIP_HEIGHT)
    left: tuple[Reach, ...]
    right: tuple[Reach, ...]
    summary: str


# Where the person of person_works_beside stands to work (hip centre), and the points on
# their bench (to the right of the robot's line, seen from the front) their hands work at.
_WORK_SPOT = (1.46, 0.70)
_BENCH_L, _BENCH_R = (1.12, 1.09, 0.86), (1.47, 1.22, 0.86)
# Where the person of person_hands_over stands, and the cart at their left they take parts
# from (the points their hands grip them at).
_HANDOVER_SPOT = (1.53, -0.02)
_CART_L, _CART_R = (1.67, -0.62, 0.80), (1.29, -0.59, 0.80)

PERSON_SCENARIOS = (
    PersonScenario(
        name='person_works_beside', seed=20240711, duration_s=40.0,
        start=(2.75, 2.90), yaw=239.6,
        summary='walks up, works at a bench beside the robot and reaches into its '
                'workspace five times (one hand onto the line, both hands, one hand '
                'toward it), then leaves the way they came',
        walks=(Walk(0.6, _WORK_SPOT, 1.2), Walk(34.4, (2.75, 2.95), 1.2)),
        turns=(Key(3.4, 1.5, 110.0),
               Key(8.4, 1.5, 195.0), Key(11.5, 1.5, 110.0),
               Key(14.6, 1.5, 195.0), Key(17.9, 1.5, 110.0),
               Key(20.2, 1.5, 205.0), Key(23.2, 1.5, 110.0),
               Key(26.2, 1.5, 195.0), Key(30.9, 1.5, 110.0),
               Key(33.6, 1.4, 60.17)),
        leans=(Key(4.6, 0.8, 20.0),
               Key(8.6, 1.3, 55.0), Key(11.2, 1.2, 20.0),
               Key(14.8, 1.3, 55.0), Key(17.6, 1.2, 20.0),
               Key(20.4, 1.3, 55.0), Key(22.9, 1.2, 20.0),
               Key(26.4, 1.3, 45.0), Key(28.3, 0.8, 55.0), Key(30.6, 1.2, 20.0),
               Key(33.2, 1.0, 0.0)),
        hips=(Key(8.6, 1.3, 0.88), Key(11.2, 1.2, 1.0),
              Key(14.8, 1.3, 0.88), Key(17.6, 1.2, 1.0),
              Key(20.4, 1.3, 0.88), Key(22.9, 1.2, 1.0),
              Key(26.4, 1.3, 0.92), Key(28.3, 0.8, 0.88), Key(30.6, 1.2, 1.0)),
        left=(Reach(4.8, 0.9, _BENCH_L), Reach(6.2, 0.6, (1.20, 1.14, 0.90)),
              Reach(7.4, 0.5, (1.14, 1.10, 0.87)),
              Reach(8.7, 1.4, (0.83, 0.30, 0.56)),  # 1: onto the line
              Reach(10.9, 0.9, 'rest'), Reach(12.2, 0.9, _BENCH_L),
              Reach(13.4, 0.6, (1.18, 1.12, 0.88)),
              Reach(14.9, 1.4, (0.84, 0.33, 0.57)),  # 2: both hands
              Reach(17.3, 0.9, 'rest'), Reach(18.5, 0.9, _BENCH_L),
              Reach(19.5, 0.6, (1.20, 1.14, 0.90)),
              Reach(20.2, 0.9, 'rest'),
              Reach(23.9, 0.9, _BENCH_L), Reach(25.3, 0.6, (1.18, 1.12, 0.88)),
              Reach(26.5, 1.3, (0.90, 0.22, 0.66)),  # 4: toward the line
              Reach(28.3, 0.8, (0.83, 0.28, 0.56)),  # 5: onto it, both hands
              Reach(30.3, 0.9, 'rest'), Reach(31.6, 0.9, _BENCH_L),
              Reach(32.6, 0.5, (1.18, 1.12, 0.88)),
              Reach(33.2, 0.8, 'rest')),
        right=(Reach(4.8, 0.9, _BENCH_R), Reach(6.6, 0.6, (1.40, 1.18, 0.88)),
               Reach(8.4, 0.9, 'rest'),
               Reach(12.3, 0.9, _BENCH_R), Reach(13.6, 0.6, (1.44, 1.26, 0.87)),
               Reach(14.9, 1.4, (0.87, 0.47, 0.60)),  # 2: both hands
               Reach(17.3, 0.9, 'rest'), Reach(18.6, 0.9, _BENCH_R),
               Reach(20.5, 1.4, (0.86, 0.40, 0.58)),  # 3: one hand at the line's end
               Reach(22.6, 0.9, 'rest'), Reach(23.9, 0.9, _BENCH_R),
               Reach(24.9, 0.6, (1.42, 1.20, 0.90)),
               Reach(26.2, 0.9, 'rest'),
               Reach(28.3, 1.1, (0.88, 0.45, 0.62)),  # 5: both hands
               Reach(30.3, 0.9, 'rest'), Reach(31.6, 0.9, _BENCH_R),
               Reach(33.2, 0.8, 'rest'))),
    PersonScenario(
        name='person_hands_over', seed=20240712, duration_s=30.0,
        start=(3.70, -1.60), yaw=143.9,
        summary='walks up carrying a part and hands it over at the flange, three times '
                '(holding the hand on the line 1.5, 1.3, 1.8 s), taking the next part '
                'from a cart in between, then leaves',
        walks=(Walk(0.5, _HANDOVER_SPOT, 1.2, arm_swing=0.0),
               Walk(25.2, (3.45, 1.95), 1.2)),
        turns=(Key(3.3, 1.2, 190.0),
               Key(8.6, 1.0, 265.0), Key(11.6, 1.0, 188.0),
               Key(16.5, 1.0, 265.0), Key(19.5, 1.0, 170.0),
               Key(24.6, 1.0, 45.74)),
        leans=(Key(4.7, 1.2, 55.0), Key(7.7, 1.2, 0.0),
               Key(9.4, 0.8, 35.0), Key(10.9, 1.0, 0.0),
               Key(12.8, 1.2, 55.0), Key(15.6, 1.2, 0.0),
               Key(17.3, 0.8, 35.0), Key(18.8, 1.0, 0.0),
               Key(20.7, 1.2, 55.0), Key(24.0, 1.2, 0.0)),
        hips=(Key(4.7, 1.2, 0.88), Key(7.7, 1.2, 1.0),
              Key(9.4, 0.8, 0.95), Key(10.9, 1.0, 1.0),
              Key(12.8, 1.2, 0.88), Key(15.6, 1.2, 1.0),
              Key(17.3, 0.8, 0.95), Key(18.8, 1.0, 1.0),
              Key(20.7, 1.2, 0.88), Key(24.0, 1.2, 1.0)),
        left=(Reach(0.0, 0.6, 'carry'), Reach(4.8, 0.8, 'rest'),
              Reach(9.6, 1.0, _CART_L), Reach(10.9, 0.8, 'carry'),
              Reach(12.9, 0.8, 'rest'),
              Reach(17.5, 1.0, _CART_L), Reach(18.8, 0.8, 'carry'),
              Reach(20.8, 1.2, (0.84, -0.06, 0.56)),  # 3: the left hand on the line
              Reach(23.8, 0.9, 'rest')),
        right=(Reach(0.0, 0.6, 'carry'),
               Reach(4.8, 1.2, (0.84, 0.04, 0.56)),  # 1
               Reach(7.5, 0.9, 'rest'),
               Reach(9.6, 1.0, _CART_R), Reach(10.9, 0.8, 'carry'),
               Reach(12.9, 1.2, (0.85, -0.06, 0.58)),  # 2
               Reach(15.4, 0.9, 'rest'),
               Reach(17.5, 1.0, _CART_R), Reach(18.8, 0.8, 'carry'),
               Reach(20.8, 0.8, 'rest'))),
    PersonScenario(
        name='person_walks_past', seed=20240713, duration_s=20.0,
        start=(1.32, -4.30), yaw=90.0,
        summary='walks briskly past the front of the cell carrying a tote (cruise '
                '1.85 m/s), puts it down outside, walks back a little farther out, '
                'arms swinging (1.6 m/s)',
        walks=(Walk(1.5, (1.32, 4.30), 1.85, ramp=1.5, arm_swing=0.0),
               Walk(9.8, (1.60, -4.30), 1.6, ramp=1.5, arm_swing=0.05)),
        turns=(Key(7.9, 1.6, 271.86),),
        leans=(), hips=(),
        left=(Reach(0.0, 0.6, 'carry'), Reach(8.2, 0.8, 'rest')),
        right=(Reach(0.0, 0.6, 'carry'), Reach(8.2, 0.8, 'rest'))),
)


def _keyed(t: np.ndarray, start: float, keys: tuple[Key, ...], what: str) -> np.ndarray:
    """Return a body channel on the grid: `start`, then minimum-jerk moves to each key."""
    out = np.full(t.shape, float(start))
    value, end = float(start), -np.inf
    for key in keys:
        if key.dur <= 0 or key.t < end - 1e-9:
            raise SystemExit(f'{what}: the key at {key.t} s overlaps the one before')
        s, _, _ = _min_jerk(np.clip((t - key.t) / key.dur, 0.0, 1.0))
        out += (key.value - value) * s
        value, end = key.value, key.t + key.dur
    return out


def _ramp_distance(u: np.ndarray) -> np.ndarray:
    """Return the integral of the minimum-jerk s over [0, u] (the distance of a speed ramp)."""
    return u**4 * (2.5 - 3 * u + u**2)


def _walks(sc: PersonScenario, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the hip centre's (x, y), its walking speed and the arm-swing amplitude."""
    a = np.asarray(sc.start, dtype=float)
    xy = np.tile(a, (t.shape[0], 1))
    speed, swing = np.zeros_like(t), np.zeros_like(t)
    end = -np.inf
    for w in sc.walks:
        b = np.asarray(w.to, dtype=float)
        d = float(np.linalg.norm(b - a))
        if not any(lo <= w.speed <= hi for lo, hi in WALK_SPEEDS):
            raise SystemExit(f'{sc.name}: the walk at {w.t} s: {w.speed} m/s is outside '
                             f'the walking speeds {WALK_SPEEDS}')
        if w.t < end - 1e-9 or d < w.speed * w.ramp:
            raise SystemExit(f'{sc.name}: the walk at {w.t} s overlaps the one before or '
                             'is too short to reach its speed')
        duration = d / w.speed + w.ramp
        tau = t - w.t
        up = np.clip(tau / w.ramp, 0.0, 1.0)
        down = np.clip((duration - tau) / w.ramp, 0.0, 1.0)
        fraction = _min_jerk(up)[0] * _min_jerk(down)[0]
        dist = np.where(tau <= duration - w.ramp,
                        w.speed * (w.ramp * _ramp_distance(up) + np.clip(tau - w.ramp, 0, None)),
                        d - w.speed * w.ramp * _ramp_distance(down))
        xy += dist[:, None] * ((b - a) / d)
        speed += w.speed * fraction
        swing += w.arm_swing * _gait_gain(w.speed * fraction)
        a, end = b, w.t + duration
    return xy, speed, swing


def _gait_gain(speed: np.ndarray) -> np.ndarray:
    """Return how much of the gait's bob, sway and arm swing a walking speed has (0 ... 1)."""
    return _min_jerk(np.clip(speed / 1.0, 0.0, 1.0))[0]


@dataclass(frozen=True)
class Body:
    """Noise-free motion of a person scenario on the 100 Hz grid."""

    t: np.ndarray  # (N,) s from the start
    keypoints: np.ndarray  # (N, 6, 3) in KEYPOINTS order, m
    shoulders: np.ndarray  # (N, 2, 3) left, right, m (modelled, not published)
    forward: np.ndarray  # (N, 3) unit vector of the heading
    walk_speed: np.ndarray  # (N,) speed of the walks (without bob and sway), m/s


def _elbow(shoulder: np.ndarray, hand: np.ndarray, pole: np.ndarray, t: np.ndarray,
           what: str) -> np.ndarray:
    """Place the elbow (two-link arm, UPPER_ARM and FOREARM) on the side `pole` points to."""
    v = hand - shoulder
    reach = np.linalg.norm(v, axis=1)
    bad = (reach > MAX_REACH) | (reach < MIN_REACH)
    if bad.any():
        i = int(np.argmax(bad))
        raise SystemExit(f'{what} is {reach[i]:.3f} m from its shoulder at {t[i]:.2f} s '
                         f'(reach {MIN_REACH}-{MAX_REACH} m)')
    u = v / reach[:, None]
    w = pole - np.sum(pole * u, axis=1)[:, None] * u
    w_norm = np.linalg.norm(w, axis=1)
    if w_norm.min() < 0.1:
        raise SystemExit(f'{what}: the arm points along the elbow direction')
    w /= w_norm[:, None]
    cos_a = (UPPER_ARM**2 + reach**2 - FOREARM**2) / (2 * UPPER_ARM * reach)
    return shoulder + UPPER_ARM * (cos_a[:, None] * u + np.sqrt(1 - cos_a**2)[:, None] * w)


def person_trajectory(sc: PersonScenario) -> Body:
    """Return the noise-free keypoints of a person scenario on the 100 Hz grid.

    The hip centre walks (Walk) and turns (yaw keys), the trunk leans forward and the
    knees bend (lean and hip keys), the gait adds a vertical bob, a sideways sway and
    the hanging hands' swing, and each hand moves to world points or body poses
    (Reach); the elbows follow by two-link inverse kinematics.

    Raises:
        SystemExit: Keys overlap, a walk is too short or at no walking speed, or a
            hand is out of its arm's reach.
    """
    n = int(round(sc.duration_s * RATE_HZ)) + 1
    t = np.arange(n) / RATE_HZ
    xy, speed, swing = _walks(sc, t)
    yaw = np.deg2rad(_keyed(t, sc.yaw, sc.turns, f'{sc.name} turns'))
    lean = np.deg2rad(_keyed(t, 0.0, sc.leans, f'{sc.name} leans'))
    hip_z = _keyed(t, HIP_HEIGHT, sc.hips, f'{sc.name} hips')
    gain = _gait_gain(speed)
    phase = 2 * np.pi * np.cumsum(speed / (0.75 + 0.5 * speed)) / RATE_HZ  # stride length
    zero = np.zeros_like(t)
    fwd = np.stack([np.cos(yaw), np.sin(yaw), zero], axis=1)
    left = np.stack([-np.sin(yaw), np.cos(yaw), zero], axis=1)
    up = np.array([0.0, 0.0, 1.0])
    hip = (np.stack([xy[:, 0], xy[:, 1], hip_z], axis=1)
           + (BOB * gain * np.cos(2 * phase))[:, None] * up
           + (SWAY * gain * np.sin(phase))[:, None] * left)
    trunk = np.cos(lean)[:, None] * up + np.sin(lean)[:, None] * fwd
    normal = np.cos(lean)[:, None] * fwd - np.sin(lean)[:, None] * up
    chest = hip + CHEST_UP * trunk
    neck = hip + NECK_UP * trunk
    head = hip + HEAD_UP * trunk + HEAD_FORWARD * normal
    shoulders = np.stack([neck + SHOULDER_HALF_WIDTH * left,
                          neck - SHOULDER_HALF_WIDTH * left], axis=1)
    swing_offset = swing * np.sin(phase)
    elbows, hands = [], []
    for side, sign, reaches in ((0, 1.0, sc.left), (1, -1.0, sc.right)):
        shoulder, out = shoulders[:, side], sign * left
        what = f'{sc.name}: the {("left", "right")[side]} hand'

        def pose(to: tuple[float, float, float] | str) -> np.ndarray:
            """Return where `to` is on the grid: a body pose of this hand or a point."""
            if to == 'rest':
                fore, side_off, height = REST_POSE
                return (shoulder + (fore + sign * swing_offset)[:, None] * fwd
                        + side_off * out + height * up)
            if to == 'carry':
                fore, side_off, height = CARRY_POSE
                return shoulder + fore * fwd + side_off * out + height * up
            if isinstance(to, str):
                raise SystemExit(f'{what}: unknown pose {to!r}')
            return np.broadcast_to(np.asarray(to, dtype=float), shoulder.shape)

        hand, end = pose('rest'), -np.inf
        for r in reaches:
            if r.dur <= 0 or r.t < end - 1e-9:
                raise SystemExit(f'{what}: the move at {r.t} s overlaps the one before')
            s, _, _ = _min_jerk(np.clip((t - r.t) / r.dur, 0.0, 1.0))
            hand = hand + s[:, None] * (pose(r.to) - hand)
            end = r.t + r.dur
        pole = ELBOW_POLE[0] * fwd + ELBOW_POLE[1] * out + ELBOW_POLE[2] * up
        elbows.append(_elbow(shoulder, hand, pole / np.linalg.norm(pole, axis=1)[:, None],
                             t, what))
        hands.append(hand)
    keypoints = np.stack([head, chest, elbows[0], elbows[1], hands[0], hands[1]], axis=1)
    return Body(t, keypoints, shoulders, fwd, speed)


def horizontal_line_distance(p: np.ndarray) -> np.ndarray:
    """Return the distance of points (N, 3) to the nominal line segment, horizontally, m."""
    level = np.full((p.shape[0], 1), LINE_START[2])
    return distance_to_line(np.concatenate([p[:, :2], level], axis=1))


def keypoint_distances(keypoints: np.ndarray) -> dict[str, np.ndarray]:
    """Return the published segments' lengths, m: elbow-hand (N, 2), head-torso, torso-elbow.

    NaN where a keypoint is NaN (occluded).
    """
    elbows, hands = keypoints[:, [L_ELBOW, R_ELBOW]], keypoints[:, [L_HAND, R_HAND]]
    return {
        'elbow_hand': np.linalg.norm(hands - elbows, axis=2),
        'head_torso': np.linalg.norm(keypoints[:, HEAD] - keypoints[:, TORSO], axis=1),
        'torso_elbow': np.linalg.norm(elbows - keypoints[:, TORSO, None], axis=2),
    }


HEAD_TORSO = float(np.hypot(HEAD_UP - CHEST_UP, HEAD_FORWARD))  # m, rigid on the trunk
TORSO_SHOULDER = float(np.hypot(NECK_UP - CHEST_UP, SHOULDER_HALF_WIDTH))


def segment_problems(keypoints: np.ndarray, tolerance: float) -> list[str]:
    """Check the published segments against the body model; return what is off.

    Elbow-hand must be FOREARM and head-torso HEAD_TORSO within `tolerance`; torso-elbow
    (the shoulder turns in between) within the range the model allows, widened by it.
    """
    lengths = keypoint_distances(keypoints)
    problems = []
    for name, nominal in (('elbow_hand', FOREARM), ('head_torso', HEAD_TORSO)):
        error = np.nanmax(np.abs(lengths[name] - nominal))
        if error > tolerance:
            problems.append(f'{name} off its {nominal:.3f} m by {error:.3f} m')
    lo, hi = UPPER_ARM - TORSO_SHOULDER - tolerance, UPPER_ARM + TORSO_SHOULDER + tolerance
    te = lengths['torso_elbow']
    if np.nanmin(te) < lo or np.nanmax(te) > hi:
        problems.append(f'torso_elbow in [{np.nanmin(te):.3f}, {np.nanmax(te):.3f}] m')
    return problems


def check_person(sc: PersonScenario, body: Body) -> dict[str, float]:
    """Check the human-motion and keep-out limits of a person's noise-free motion.

    Returns:
        Figures for the report: peak speeds (walk, torso, head, hands, elbows), m/s;
        peak accelerations, m/s^2; the closest hand-line distance, m; the torso's smallest
        horizontal distance to the line, m; the smallest distance of any part of the body
        to the base axis, m; the head's top height, m.

    Raises:
        SystemExit: A limit is violated.
    """
    kp, dt = body.keypoints, 1.0 / RATE_HZ
    v = np.gradient(kp, dt, axis=0)
    speed = np.linalg.norm(v, axis=2)
    accel = np.linalg.norm(np.gradient(v, dt, axis=0), axis=2)
    n = kp.shape[0]
    hand_line = distance_to_line(kp[:, [L_HAND, R_HAND]].reshape(-1, 3)).reshape(n, 2)
    elbows, hands = kp[:, [L_ELBOW, R_ELBOW]], kp[:, [L_HAND, R_HAND]]
    limbs = [body.shoulders + f * (elbows - body.shoulders) for f in np.linspace(0, 1, 5)]
    limbs += [elbows + f * (hands - elbows) for f in np.linspace(0, 1, 5)]
    parts = np.concatenate([kp, *limbs], axis=1)
    figures = {
        'walk_speed': float(body.walk_speed.max()),
        'torso_speed': float(speed[:, TORSO].max()),
        'head_speed': float(speed[:, HEAD].max()),
        'hand_speed': float(speed[:, [L_HAND, R_HAND]].max()),
        'elbow_speed': float(speed[:, [L_ELBOW, R_ELBOW]].max()),
        'peak_accel': float(accel.max()),
        'hand_accel': float(accel[:, [L_HAND, R_HAND]].max()),
        'hand_line': float(hand_line.min()),
        'torso_line': float(horizontal_line_distance(kp[:, TORSO]).min()),
        'min_radius': float(np.hypot(parts[..., 0], parts[..., 1]).min()),
        'head_top': float(kp[:, HEAD, 2].max()),
        'z_min': float(kp[..., 2].min()),
    }
    problems = []
    if speed.max() > PERSON_MAX_SPEED + 1e-3:
        k = int(np.argmax(speed.max(axis=0)))
        problems.append(f'{KEYPOINTS[k]} at {speed.max():.3f} m/s')
    if accel.max() > PERSON_MAX_ACCEL + 0.05:
        k = int(np.argmax(accel.max(axis=0)))
        problems.append(f'{KEYPOINTS[k]} at {accel.max():.2f} m/s^2')
    if figures['min_radius'] < PERSON_BASE_RADIUS:
        problems.append(f'{figures["min_radius"]:.3f} m from the base axis')
    if figures['torso_line'] < TORSO_LINE_DISTANCE:
        i = int(np.argmin(horizontal_line_distance(kp[:, TORSO])))
        problems.append(f'torso {figures["torso_line"]:.3f} m from the line at {body.t[i]:.2f} s')
    if figures['z_min'] < 0.1:
        problems.append(f'a keypoint at z = {figures["z_min"]:.2f} m')
    radius = np.hypot(kp[[0, -1], :, 0], kp[[0, -1], :, 1])
    if radius.min() <= VOLUME_RADIUS + 0.05:
        problems.append('the person does not start and end outside the tracked volume')
    model = [np.linalg.norm(elbows - body.shoulders, axis=2) - UPPER_ARM,
             np.linalg.norm(body.shoulders - kp[:, TORSO, None], axis=2) - TORSO_SHOULDER]
    if max(np.abs(e).max() for e in model) > 1e-9:
        problems.append('shoulder-elbow or torso-shoulder off the model')
    problems += segment_problems(kp, 1e-9)
    if problems:
        raise SystemExit(f'{sc.name}: ' + '; '.join(problems))
    return figures


@dataclass(frozen=True)
class PersonSamples:
    """What a person bag holds: one PoseArray per frame that was not lost."""

    stamps_ns: np.ndarray  # (M,) header stamps
    log_ns: np.ndarray  # (M,) bag receive times
    positions: np.ndarray  # (M, 6, 3) measured keypoints, m; NaN where not seen
    tracked: np.ndarray  # (M,) someone in the volume: six poses; else an empty array
    inside: np.ndarray  # (M, 6) the keypoint is in the tracked volume (NaN if occluded)
    n_frames: int  # frames on the 100 Hz grid, incl. the lost ones


def _occlusions(rng: np.random.Generator, body: Body, inside: np.ndarray) -> np.ndarray:
    """Draw which keypoints are hidden in which frames (N, 6), among those in the volume.

    Per keypoint: single-frame dropouts, plus bursts of 3-15 frames (Poisson count at
    KEYPOINT_BURST_RATE per second in the volume), a burst four times as likely to start
    while the keypoint is within 0.3 m of the line (the arm hides it) and three times
    while it is behind the torso (an arm swung back).
    """
    kp = body.keypoints
    n = kp.shape[0]
    near_arm = distance_to_line(kp.reshape(-1, 3)).reshape(n, 6) < 0.3
    behind = np.sum((kp - kp[:, TORSO, None]) * body.forward[:, None], axis=2) < -0.02
    hidden = np.zeros((n, 6), dtype=bool)
    for k in range(6):
        hidden[:, k] = rng.random(n) < KEYPOINT_DROP_PROB[k]
        weights = inside[:, k] * (1.0 + 3.0 * near_arm[:, k] + 2.0 * behind[:, k])
        n_bursts = min(int(rng.poisson(KEYPOINT_BURST_RATE[k] * inside[:, k].sum() / RATE_HZ)),
                       int(np.count_nonzero(weights)))
        if n_bursts == 0:
            continue
        starts = rng.choice(n, size=n_bursts, replace=False, p=weights / weights.sum())
        for start in starts:
            length = int(rng.integers(KEYPOINT_BURSTS[0], KEYPOINT_BURSTS[1] + 1))
            hidden[start:start + length, k] = True
    return hidden


def synthesize_person(sc: PersonScenario) -> PersonSamples:
    """Add noise, the tracked volume, occlusions, latency and lost frames to a person."""
    body = person_trajectory(sc)
    check_person(sc, body)
    rng = np.random.default_rng(sc.seed)
    kp = body.keypoints
    n = kp.shape[0]
    measured = kp + rng.normal(0.0, PERSON_NOISE_SIGMA_M, size=kp.shape)
    inside = np.hypot(kp[..., 0], kp[..., 1]) <= VOLUME_RADIUS
    visible = inside & ~_occlusions(rng, body, inside)
    measured[~visible] = np.nan
    stamps_ns, log_ns = receive_times(rng, n)
    hands = kp[:, [L_HAND, R_HAND]].reshape(-1, 3)
    keep = ~dropped_frames(rng, (distance_to_line(hands).reshape(n, 2) < 0.3).any(axis=1))
    problems = segment_problems(measured, SEGMENT_TOLERANCE)
    if problems:
        raise SystemExit(f'{sc.name} (measured): ' + '; '.join(problems))
    return PersonSamples(stamps_ns[keep], log_ns[keep], measured[keep],
                         inside[keep].any(axis=1), inside[keep], n)


def write_person_bag(folder: Path, samples: PersonSamples) -> None:
    """Write the samples as a rosbag2 MCAP folder (PoseArray on /poses, frame 'world')."""
    with ResultBagWriter(folder) as bag:
        bag.add_topic(PERSON_TOPIC, POSE_ARRAY)
        store = bag.typestore
        pose, point = store.types['geometry_msgs/msg/Pose'], store.types['geometry_msgs/msg/Point']
        quaternion = store.types['geometry_msgs/msg/Quaternion']
        for stamp, log, positions, tracked in zip(samples.stamps_ns, samples.log_ns,
                                                  samples.positions, samples.tracked):
            poses = [pose(position=point(x=float(x), y=float(y), z=float(z)),
                          orientation=quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
                     for x, y, z in positions] if tracked else []
            bag.write(PERSON_TOPIC, int(log), bag.message(
                POSE_ARRAY, header={'stamp': stamp_fields(int(stamp)), 'frame_id': FRAME_ID},
                poses=poses))


def write_bag(folder: Path, samples: Samples) -> None:
    """Write the samples as a rosbag2 MCAP folder (TransformStamped on /vicon/box/box)."""
    with ResultBagWriter(folder) as bag:
        bag.add_topic(TOPIC, MSGTYPE)
        for stamp, log, pos, q in zip(samples.stamps_ns, samples.log_ns, samples.positions,
                                      samples.quaternions):
            bag.write_transform(TOPIC, int(log), int(stamp), pos, q, FRAME_ID, CHILD_FRAME_ID)


def build(name: str, out_dir: Path) -> dict[str, float]:
    """Build one bag into out_dir/name (replacing an existing bag there); return figures."""
    scenarios = {s.name: s for s in (*SCENARIOS, *PERSON_SCENARIOS)}
    sc = scenarios.get(name)
    if sc is None:
        raise SystemExit(f'unknown bag {name!r}; known: {", ".join(scenarios)}')
    folder = out_dir / name
    if folder.exists():
        if not (folder / 'metadata.yaml').is_file():
            raise SystemExit(f'{folder} exists and is not a bag; not touching it')
        shutil.rmtree(folder)
    if isinstance(sc, PersonScenario):
        return _build_person(sc, folder)
    samples = synthesize(sc)
    write_bag(folder, samples)
    t, p = true_trajectory(sc)
    figures = check_trajectory(sc, t, p)
    gaps = np.diff(samples.stamps_ns) // DT_NS - 1
    figures.update(
        duration=sc.duration_s, frames=float(samples.n_frames),
        missing=float(samples.n_frames - samples.stamps_ns.shape[0]),
        longest_gap=float(gaps.max()),
        size_kb=sum(f.stat().st_size for f in folder.iterdir()) / 1024)
    return figures


def _build_person(sc: PersonScenario, folder: Path) -> dict[str, float]:
    """Build a person bag into folder; return check_person's figures and the counts.

    The counts: frames on the grid, messages, lost frames, empty arrays, the longest run
    of lost frames, and the occluded share of head/torso, elbows and hands (NaN while in
    the tracked volume, in the six-pose arrays).
    """
    samples = synthesize_person(sc)
    write_person_bag(folder, samples)
    figures = check_person(sc, person_trajectory(sc))
    inside = samples.inside[samples.tracked]
    occluded = np.isnan(samples.positions[samples.tracked, :, 0]) & inside
    hidden = occluded.sum(axis=0) / inside.sum(axis=0)
    gaps = np.diff(samples.stamps_ns) // DT_NS - 1
    figures.update(
        duration=sc.duration_s, frames=float(samples.n_frames),
        messages=float(samples.stamps_ns.shape[0]),
        missing=float(samples.n_frames - samples.stamps_ns.shape[0]),
        empty=float(np.count_nonzero(~samples.tracked)), longest_gap=float(gaps.max()),
        hidden_body=float(hidden[[HEAD, TORSO]].mean()),
        hidden_elbows=float(hidden[[L_ELBOW, R_ELBOW]].mean()),
        hidden_hands=float(hidden[[L_HAND, R_HAND]].mean()),
        size_kb=sum(f.stat().st_size for f in folder.iterdir()) / 1024)
    return figures


def main(argv: list[str] | None = None) -> int:
    """Command line: build all (or --only) bags into --out (default: this folder)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=Path(__file__).resolve().parent,
                        help='folder to write <name>/ bags into (default: bags/)')
    parser.add_argument('--only', nargs='+', metavar='NAME',
                        help='build only these bags')
    args = parser.parse_args(argv)
    people = {s.name for s in PERSON_SCENARIOS}
    names = args.only or [s.name for s in (*SCENARIOS, *PERSON_SCENARIOS)]
    known = {s.name for s in SCENARIOS} | people
    unknown = [n for n in names if n not in known]
    if unknown:
        raise SystemExit(f'unknown bag(s) {", ".join(unknown)}; known: {", ".join(sorted(known))}')
    args.out.mkdir(parents=True, exist_ok=True)
    boxes = [n for n in names if n not in people]
    if boxes:
        print(f'{"bag":18s} {"dur s":>6s} {"frames":>6s} {"miss":>5s} {"gap":>4s} '
              f'{"v_max":>6s} {"a_max":>6s} {"r_min":>6s} {"d_line":>6s} {"kB":>6s}')
    for name in boxes:
        f = build(name, args.out)
        print(f'{name:18s} {f["duration"]:6.1f} {f["frames"]:6.0f} {f["missing"]:5.0f} '
              f'{f["longest_gap"]:4.0f} {f["peak_speed"]:6.3f} {f["peak_accel"]:6.2f} '
              f'{f["min_radius"]:6.3f} {f["min_line_distance"]:6.3f} {f["size_kb"]:6.0f}')
    persons = [n for n in names if n in people]
    if persons:
        if boxes:
            print()
        print(f'{"bag":20s} {"dur s":>5s} {"msgs":>5s} {"miss":>4s} {"gap":>3s} {"empty":>5s} '
              f'{"nan%":>14s} {"d_hand":>6s} {"d_tors":>6s} {"v_walk":>6s} {"v_tors":>6s} '
              f'{"v_hand":>6s} {"a_max":>5s} {"r_min":>5s} {"kB":>4s}')
    for name in persons:
        f = build(name, args.out)
        nan = (f'{100 * f["hidden_body"]:4.1f} {100 * f["hidden_elbows"]:4.1f} '
               f'{100 * f["hidden_hands"]:4.1f}')
        print(f'{name:20s} {f["duration"]:5.1f} {f["messages"]:5.0f} {f["missing"]:4.0f} '
              f'{f["longest_gap"]:3.0f} {f["empty"]:5.0f} {nan:>14s} {f["hand_line"]:6.3f} '
              f'{f["torso_line"]:6.3f} {f["walk_speed"]:6.2f} {f["torso_speed"]:6.2f} '
              f'{f["hand_speed"]:6.2f} {f["peak_accel"]:5.1f} {f["min_radius"]:5.2f} '
              f'{f["size_kb"]:4.0f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
