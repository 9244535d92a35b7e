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
to (0.80, 0.40, 0.50) m. Every trajectory stays outside a vertical cylinder of radius
0.45 m around the base axis, at 0.2 <= z <= 1.6 m, with speed <= 1.0 m/s and acceleration
<= 2.8 m/s^2 (human arm motion); the script checks this before writing.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from cbf_safety.experiment.bag_io import ResultBagWriter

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


def write_bag(folder: Path, samples: Samples) -> None:
    """Write the samples as a rosbag2 MCAP folder (TransformStamped on /vicon/box/box)."""
    with ResultBagWriter(folder) as bag:
        bag.add_topic(TOPIC, MSGTYPE)
        for stamp, log, pos, q in zip(samples.stamps_ns, samples.log_ns, samples.positions,
                                      samples.quaternions):
            bag.write_transform(TOPIC, int(log), int(stamp), pos, q, FRAME_ID, CHILD_FRAME_ID)


def build(name: str, out_dir: Path) -> dict[str, float]:
    """Build one bag into out_dir/name (replacing an existing bag there); return figures."""
    sc = next((s for s in SCENARIOS if s.name == name), None)
    if sc is None:
        raise SystemExit(f'unknown bag {name!r}; known: {", ".join(s.name for s in SCENARIOS)}')
    folder = out_dir / name
    if folder.exists():
        if not (folder / 'metadata.yaml').is_file():
            raise SystemExit(f'{folder} exists and is not a bag; not touching it')
        shutil.rmtree(folder)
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


def main(argv: list[str] | None = None) -> int:
    """Command line: build all (or --only) bags into --out (default: this folder)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=Path(__file__).resolve().parent,
                        help='folder to write <name>/ bags into (default: bags/)')
    parser.add_argument('--only', nargs='+', metavar='NAME',
                        help='build only these bags')
    args = parser.parse_args(argv)
    names = args.only or [s.name for s in SCENARIOS]
    args.out.mkdir(parents=True, exist_ok=True)
    print(f'{"bag":18s} {"dur s":>6s} {"frames":>6s} {"miss":>5s} {"gap":>4s} '
          f'{"v_max":>6s} {"a_max":>6s} {"r_min":>6s} {"d_line":>6s} {"kB":>6s}')
    for name in names:
        f = build(name, args.out)
        print(f'{name:18s} {f["duration"]:6.1f} {f["frames"]:6.0f} {f["missing"]:5.0f} '
              f'{f["longest_gap"]:4.0f} {f["peak_speed"]:6.3f} {f["peak_accel"]:6.2f} '
              f'{f["min_radius"]:6.3f} {f["min_line_distance"]:6.3f} {f["size_kb"]:6.0f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
