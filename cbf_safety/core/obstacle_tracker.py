"""The obstacle tracker, in place of the Vicon bridge of Fig. 11 (Section VII-A).

Validated mocap samples in; Savitzky-Golay position, velocity and acceleration estimates out,
and a :meth:`ObstacleTracker.report` of every point the safety filter must keep clear of
(:class:`~cbf_safety.core.obstacle_states.ObstacleStates`, names with the ``#unconfirmed`` /
``#conflict`` suffixes of :mod:`cbf_safety.core.obstacle_states`).

Each tracked obstacle has a *track*: its own causal :class:`SavitzkyGolayDifferentiator` fed
with the accepted samples. The rules, each with what it defends against (numbers measured
with the defaults: 100 Hz, window 13, order 2, 1 mm sample noise):

1. **Refused outright** (counted by reason, never reported): a sample that is not finite,
   lies outside the workspace, or carries a stamp in the future.
2. **Gate** (reason ``jump``): a sample is on the track when it lies within
   ``max_speed``·Δt + 1 cm of the last accepted sample *or* of the track's constant-velocity
   prediction at its stamp (Δt: time since the last accepted sample). The prediction keeps a
   tracked obstacle faster than ``max_speed`` tracked (at 10 m/s the last-sample test alone
   refused every sample: 10 cm per frame against 4 cm allowed); the last-sample test keeps
   a person who stops or turns at up to ``max_speed`` tracked. A sample on the track whose
   stamp does not advance (duplicate, backwards) or advances by less than a quarter period
   is refused (``stamp_not_increasing``, ``stamp_too_close``: a re-sent frame 1 µs after
   the last one and 5 mm away would read as a 5 km/s velocity).
3. **Candidates**: a sample that fails the gate is counted as rejected (``jump``) but not
   dropped: it is a *candidate*, a plausible position the track does not explain (a person
   stepping out of an occlusion, a hand faster than ``max_speed``, a second source on the
   topic, or a bad frame). The newest candidate is reported as ``name#unconfirmed`` at rest
   until it is explained, so a fast obstacle reaches the filter from its first sample on,
   never as silence that only times out.
4. **Re-acquisition**: when the last ``reacquire_samples`` (3) candidates lie on a
   constant-velocity line (every residual within ``stream_tolerance_m``, 1 cm; with 1 mm
   noise the largest of 3 residuals is below 3.3 mm in 99.9 % of 10⁵ draws) and the track
   accepted nothing since the first of them, the track restarts from them
   (``reacquisitions``). A mover at 2, 5 or 10 m/s that leaves the gate, or one reappearing
   1 m away after an occlusion, is tracked again at its 3rd sample (20 ms after the first)
   and confirmed at its ``confirm_samples``-th (see 6), its velocity then off by 0.07 m/s on
   average (95 % within 0.11 m/s, 300 runs at 1 mm noise, the same at each speed). The old
   rule refused every sample of a 5 m/s mover, accepted one at rest every
   ``stale_timeout`` (0.2 s, shorter than the filter's 0.25 s timeout, so the filter never
   even braked) and refused the rest.
5. **Outliers**: a candidate the track outlives (``dismiss_after``, 2, samples accepted
   after it without it joining a stream) is *dismissed* (``dismissed``) and no longer
   reported: one bad frame costs 2 frames of an unconfirmed point and changes no estimate.
6. **Unconfirmed track**: a track (re)started (first sample, after a stale gap, or by 4) is
   reported as ``name#unconfirmed`` until it holds ``confirm_samples`` (10) samples. Measured
   with the Savitzky-Golay differentiator on 1 mm noise (standard deviations, n samples)::

        n                    3     5     7     9    10    13 (full window)
        velocity [m/s]     0.26  0.11  0.068 0.047 0.041 0.028
        accel. [m/s²]      24.6  5.3   2.2   1.15  0.88  0.45
        ½aτ², τ=0.1 s [mm]  123   26    11    5.7   4.4   2.3
        p+vτ+½aτ² [mm]      149   38    18    11    9.0   5.6

   so from 10 samples on the velocity is within 0.05 m/s and the predictor's ½aτ² term
   within 5 mm (1σ). While unconfirmed, the report carries the velocity of a straight-line
   fit to the samples (0.07 m/s at 3 samples, 0.03 at 5) and no acceleration, not the
   Savitzky-Golay one (0.26 m/s and 25 m/s² at 3); :meth:`ObstacleTracker.estimate` still
   gives the Savitzky-Golay estimate.
7. **Conflict**: when the last candidates form such a stream while the track keeps accepting
   samples (two sources interleaved on one topic: two mocap systems, a bag left playing, a
   spoofer), both are reported: the track under its name, the other stream as
   ``name#conflict`` where and as fast as a line through its last 10 samples says (a spoof
   that hides a person walking into the arm: at rest, it let the arm reach him, -120 mm;
   with its motion, 50 mm clear), for as long as that stream goes on (until it has been silent
   for ``stale_timeout_s``); ``conflicts`` counts the episodes. The track does not follow
   the second source (the first one keeps it) and neither is hidden. An input the caller
   knows to have several publishers (:meth:`ObstacleTracker.set_publishers`) has all its
   points reported as ``#conflict``.
8. **Stale**: an obstacle whose newest accepted sample is older than ``stale_timeout_s`` has
   no estimate, and after such a gap its filter restarts from fresh samples; stale points
   (candidates and conflict points too) are left out of the report.

Every sample counts once: ``accepted`` or ``rejected[reason]``. Candidates count as ``jump``
when they arrive; the sample that completes a re-acquisition counts as accepted. On the four
bundled recordings (12 727 samples, at most 1.3 m/s) no sample becomes a candidate; the only
points not confirmed are the first 9 reports of each.

Not caught here: a second source that stays within the gate of the first (4 cm per frame)
is taken into the one track; only a publisher count (:meth:`ObstacleTracker.set_publishers`)
reveals it.
"""

from __future__ import annotations

from collections import Counter
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.obstacle_states import (CONFIRMED, CONFLICT, UNCONFIRMED, ObstacleStates,
                                             point_name)
from cbf_safety.core.savitzky_golay import KinematicEstimate, SavitzkyGolayDifferentiator
from cbf_safety.core.validation import all_finite, fields_positive

REJECTION_REASONS = ('non_finite', 'out_of_workspace', 'jump', 'stamp_not_increasing',
                     'stamp_too_close', 'stamp_in_future')
#: Smallest stamp interval accepted, as a fraction of ``period_s``.
MIN_INTERVAL_PERIODS = 0.25
#: Added to ``max_speed``·Δt in the gate, for the mocap noise, m.
GATE_MARGIN_M = 0.01
STREAM_CONFLICT = 'two inconsistent streams'


@dataclass(frozen=True)
class ObstacleTrackerConfig:
    """Parameters of the tracker (the first six are the ``obstacle_tracker`` node's).

    Attributes:
        window: Savitzky-Golay window, samples.
        polyorder: Savitzky-Golay polynomial order.
        period_s: nominal sample period of the mocap, s (100 Hz in the paper).
        stale_timeout_s: an obstacle without an accepted sample for this long is stale, s.
        max_speed: largest speed change the gate lets through, m/s: a sample farther than
            ``max_speed``·Δt + 1 cm from both the last accepted sample and the prediction
            is a candidate.
        workspace_radius_m: samples farther than this from the world origin are rejected, m.
        max_future_s: a stamp later than "now" by more than this is rejected, s.
        reacquire_samples: consecutive candidates on one constant-velocity line that restart
            the track (or, while the track keeps accepting, make a conflict); at least 3
            (any 2 points lie on a line).
        stream_tolerance_m: largest distance of a candidate from the line fitted to the
            stream, m (1 mm noise: below 3.3 mm in 99.9 % of cases, at most 4.3 mm).
        confirm_samples: samples a (re)started track needs before it is reported confirmed
            (10: velocity within 0.05 m/s and ½aτ² within 5 mm at 1 mm noise, 1σ).
        dismiss_after: samples the track accepts after a candidate before the candidate is
            dismissed as an outlier (no longer reported).
    """

    window: int = 13
    polyorder: int = 2
    period_s: float = 0.01
    stale_timeout_s: float = 0.2
    max_speed: float = 3.0
    workspace_radius_m: float = 5.0
    max_future_s: float = 0.05
    reacquire_samples: int = 3
    stream_tolerance_m: float = 0.01
    confirm_samples: int = 10
    dismiss_after: int = 2

    def __post_init__(self) -> None:
        if int(self.window) < 2 or not 0 <= int(self.polyorder) < int(self.window):
            raise ConfigError(f'need window >= 2 and 0 <= polyorder < window, got window='
                              f'{self.window}, polyorder={self.polyorder}')
        fields_positive(self, ('period_s', 'stale_timeout_s', 'max_speed',
                               'workspace_radius_m', 'max_future_s', 'stream_tolerance_m'))
        for name, low in (('reacquire_samples', 3), ('confirm_samples', 1),
                          ('dismiss_after', 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
                    or value < low:
                raise ConfigError(f'{name} must be an integer >= {low}, got {value!r}')


@dataclass(eq=False)  # compared by identity
class _Sample:
    """A candidate: a sample the gate refused, and the track's accepted count when it came."""

    stamp_s: float
    position: np.ndarray
    accepted_at: int
    dismissed: bool = False


@dataclass
class _Obstacle:
    """Everything the tracker holds about one obstacle."""

    filter: SavitzkyGolayDifferentiator
    estimate: KinematicEstimate | None = None
    track: list[tuple[float, np.ndarray]] = field(default_factory=list)  # newest last
    track_samples: int = 0  # since the track (re)started
    accepted: int = 0  # samples the track ever took (candidates' clock)
    candidates: list[_Sample] = field(default_factory=list)  # not in a stream, newest last
    stream: list[_Sample] = field(default_factory=list)  # the conflicting stream
    publishers: int = 1
    radius_m: float = 0.0

    @property
    def last(self) -> tuple[float, np.ndarray] | None:
        return self.track[-1] if self.track else None


class ObstacleTracker:
    """Tracks named obstacle points; see the module docstring for its rules.

    Attributes:
        accepted: samples accepted.
        rejected: samples rejected, by reason (candidates under ``jump``).
        reacquisitions: tracks restarted from a consistent stream of candidates.
        conflicts: episodes of a second, inconsistent stream while the track accepted.
        publisher_conflicts: times an input was told to have more than one publisher.
        dismissed: candidates dismissed as outliers.
        reported: True when the last :meth:`add_sample` changed what :meth:`report` gives
            (the sample was accepted or became a candidate).
    """

    def __init__(self, config: ObstacleTrackerConfig, names: Sequence[str] = (),
                 radii_m: Sequence[float] | None = None) -> None:
        names = list(names)
        if len(set(names)) != len(names) or not all(names):
            raise ConfigError(f'obstacle names must be unique and non-empty, got {names!r}')
        if radii_m is not None and len(radii_m) != len(names):
            raise ConfigError(f'{len(radii_m)} radii for {len(names)} obstacle names')
        self.config = config
        self.names: list[str] = []
        self._obstacles: dict[str, _Obstacle] = {}
        for i, name in enumerate(names):
            self.add_point(name, 0.0 if radii_m is None else radii_m[i])
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self.reacquisitions = 0
        self.conflicts = 0
        self.publisher_conflicts = 0
        self.dismissed = 0
        self.reported = False

    def add_point(self, name: str, radius_m: float = 0.0) -> None:
        """Track one more obstacle point (a keypoint that appeared); known: set its radius.

        ``radius_m``: the point's sphere radius, m (0: the safety filter's
        ``obstacle_radius``, which is also the floor of any radius).
        """
        if not isinstance(name, str) or not name:
            raise ConfigError(f'an obstacle point needs a non-empty name, got {name!r}')
        radius = float(radius_m)
        if not math.isfinite(radius) or radius < 0.0:
            raise ConfigError(f'obstacle {name!r}: radius must be finite and >= 0 [m], '
                              f'got {radius_m!r}')
        obstacle = self._obstacles.get(name)
        if obstacle is None:
            self._obstacles[name] = _Obstacle(self._new_filter(), radius_m=radius)
            self.names.append(name)
        else:
            obstacle.radius_m = radius

    def forget(self, now_s: float, after_s: float) -> list[str]:
        """Stop tracking the points of which nothing came for ``after_s``; return their names.

        A body tracker names each body's joints anew (marker ids body·100 + joint): without
        this, every body that ever passed would stay in the report loop.
        """
        gone = []
        for name in self.names:
            obstacle = self._obstacles[name]
            stamps = [obstacle.track[-1][0]] if obstacle.track else []
            stamps += [c.stamp_s for c in obstacle.candidates[-1:]]
            stamps += [c.stamp_s for c in obstacle.stream[-1:]]
            if not stamps or now_s - max(stamps) > after_s:
                gone.append(name)
        for name in gone:
            del self._obstacles[name]
            self.names.remove(name)
        return gone

    def _new_filter(self) -> SavitzkyGolayDifferentiator:
        cfg = self.config
        return SavitzkyGolayDifferentiator(window=int(cfg.window), polyorder=int(cfg.polyorder),
                                           dim=3, period_s=cfg.period_s)

    @property
    def rejection_rate(self) -> float:
        """Fraction of all samples seen that were rejected."""
        total = self.accepted + sum(self.rejected.values())
        return sum(self.rejected.values()) / total if total else 0.0

    # ------------------------------------------------------------------------ samples in

    def add_sample(self, name: str, stamp_s: float, position: ArrayLike,
                   now_s: float | None = None) -> str | None:
        """Validate a sample and update the obstacle's track, candidates or conflict.

        Args:
            name: which obstacle.
            stamp_s: time the sample was taken, s.
            position: (3,) position in the world frame, m.
            now_s: current time, s; enables the future-stamp test.

        Returns:
            None when accepted (also when it completes a re-acquisition), else the rejection
            reason (also counted); ``jump`` for a candidate (see :attr:`reported`).
        """
        obstacle = self._obstacle(name)
        self.reported = False
        # One copy, owned by the tracker from here on (its track and candidates keep it).
        p = np.array(position, dtype=float)
        reason = self._check(obstacle, stamp_s, p, now_s)
        if reason is None:
            self._accept(obstacle, float(stamp_s), p)
        elif reason == 'jump':
            reason = self._candidate(obstacle, float(stamp_s), p)
        if reason is None:
            self.accepted += 1
            self.reported = True
        else:
            self.rejected[reason] += 1
        return reason

    def set_publishers(self, name: str, count: int) -> None:
        """Tell the tracker how many publishers the input of ``name`` has.

        More than one: every point of ``name`` is reported as ``#conflict`` (two sources
        whose samples are close enough to pass the gate would otherwise be averaged into one
        track unnoticed) until the count is back to one.
        """
        obstacle = self._obstacle(name)
        if count > 1 >= obstacle.publishers:
            self.publisher_conflicts += 1
        obstacle.publishers = int(count)

    def _obstacle(self, name: str) -> _Obstacle:
        obstacle = self._obstacles.get(name)
        if obstacle is None:
            raise ConfigError(f'unknown obstacle {name!r}; tracked: {", ".join(self.names)}')
        return obstacle

    def _check(self, obstacle: _Obstacle, stamp_s: float, p: np.ndarray,
               now_s: float | None) -> str | None:
        """Why the sample ``p`` (a float array) is refused or a candidate; None: on the track."""
        cfg = self.config
        if p.shape != (3,) or not all_finite(p) or not math.isfinite(stamp_s):
            return 'non_finite'
        # |p| as np.linalg.norm computes it for a vector (sqrt of p·p), without its overhead.
        if math.sqrt(p.dot(p)) > cfg.workspace_radius_m:
            return 'out_of_workspace'
        if now_s is not None and stamp_s > now_s + cfg.max_future_s:
            return 'stamp_in_future'
        last = obstacle.last
        if last is None:
            return None
        elapsed = stamp_s - last[0]
        # After a stale gap anything goes (the track restarts); a stamp far behind the track
        # is on it (its allowance is large) and refused below as not increasing.
        if elapsed <= cfg.stale_timeout_s:
            allowed = cfg.max_speed * abs(elapsed) + GATE_MARGIN_M
            step = p - last[1]
            if math.sqrt(step.dot(step)) > allowed:
                stamp, q, v, _ = self._kinematics(obstacle)
                off = p - (q + v * (stamp_s - stamp))
                if not math.sqrt(off.dot(off)) <= allowed:
                    return 'jump'
        if elapsed <= 0.0:
            return 'stamp_not_increasing'
        if elapsed < MIN_INTERVAL_PERIODS * cfg.period_s:
            return 'stamp_too_close'
        return None

    def _accept(self, obstacle: _Obstacle, stamp_s: float, position: np.ndarray) -> None:
        """Put a checked sample on the track; ``position`` is a (3,) float array it keeps."""
        track = obstacle.track
        if track and stamp_s - track[-1][0] > self.config.stale_timeout_s:
            self._restart(obstacle)  # an old window would mix in a stale position
        # Checked by _check (finite, (3,), stamp after the track's): no second validation.
        obstacle.estimate = obstacle.filter.update_unchecked(stamp_s, position)
        track.append((stamp_s, position))
        if len(track) > 2:
            del track[:-max(int(self.config.confirm_samples), 2)]
        obstacle.track_samples += 1
        obstacle.accepted += 1
        for candidate in obstacle.candidates:
            if not candidate.dismissed and \
                    obstacle.accepted - candidate.accepted_at >= self.config.dismiss_after:
                candidate.dismissed = True
                self.dismissed += 1

    def _restart(self, obstacle: _Obstacle) -> None:
        obstacle.filter.reset()
        obstacle.track.clear()
        obstacle.track_samples = 0

    def _candidate(self, obstacle: _Obstacle, stamp_s: float,
                   position: np.ndarray) -> str | None:
        """Take a sample the gate refused; None when it completes a re-acquisition."""
        cfg = self.config
        k = int(cfg.reacquire_samples)
        sample = _Sample(stamp_s, position, obstacle.accepted)
        self.reported = True
        stream = obstacle.stream
        if stream and stamp_s - stream[-1].stamp_s <= cfg.stale_timeout_s:
            group = stream[-(k - 1):] + [sample]
            if self._on_line(group):
                return self._stream(obstacle, group)
        obstacle.candidates.append(sample)
        # Only the last k candidates can still form a stream; older ones are superseded.
        del obstacle.candidates[:-k]
        group = obstacle.candidates[-k:]
        if len(group) == k and self._on_line(group):
            return self._stream(obstacle, group)
        return 'jump'

    def _on_line(self, group: list[_Sample]) -> bool:
        """Tell whether the samples advance in time and lie on one constant-velocity line."""
        cfg = self.config
        t = np.array([s.stamp_s for s in group])
        if not np.all(np.diff(t) >= MIN_INTERVAL_PERIODS * cfg.period_s) or \
                t[-1] - t[0] > cfg.stale_timeout_s:
            return False
        p = np.array([s.position for s in group])
        fitted = _line_fit(t - t[-1], p)[2]
        return bool(np.all(np.linalg.norm(p - fitted, axis=1) <= cfg.stream_tolerance_m))

    def _stream(self, obstacle: _Obstacle, group: list[_Sample]) -> str | None:
        """Take a consistent stream of candidates: re-acquire, or a conflict."""
        if group[0].accepted_at == obstacle.accepted:  # the track took nothing meanwhile
            obstacle.candidates.clear()
            obstacle.stream.clear()
            self._restart(obstacle)
            for sample in group:
                self._accept(obstacle, sample.stamp_s, sample.position)
            self.reacquisitions += 1
            return None
        stream = obstacle.stream
        if not stream or group[-1].stamp_s - stream[-1].stamp_s > self.config.stale_timeout_s:
            self.conflicts += 1  # a new episode (the stream was silent or never there)
            stream.clear()
        for sample in group:
            if sample in obstacle.candidates:
                obstacle.candidates.remove(sample)
            if sample not in stream:
                stream.append(sample)
        # Kept for the conflict point's velocity (a line fit, as a young track's).
        del stream[:-max(int(self.config.reacquire_samples), int(self.config.confirm_samples))]
        return 'jump'

    # ------------------------------------------------------------------------ estimates out

    def _kinematics(self, obstacle: _Obstacle
                    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """(stamp, position, velocity, acceleration) the track reports and predicts with."""
        estimate = obstacle.estimate
        if obstacle.track_samples >= self.config.confirm_samples and estimate is not None:
            return (estimate.stamp_s, estimate.position, estimate.velocity,
                    estimate.acceleration)
        track = obstacle.track[-obstacle.track_samples:]
        t = np.array([s for s, _ in track])
        p = np.array([q for _, q in track])
        position, velocity, _ = _line_fit(t - t[-1], p)
        return float(t[-1]), position, velocity, np.zeros(3)

    def estimate(self, name: str, now_s: float) -> KinematicEstimate | None:
        """Return the newest Savitzky-Golay estimate of an obstacle (None: stale or never seen).

        Confirmed or not: see :meth:`report` for what the filter needs.
        """
        obstacle = self._obstacles[name]
        last = obstacle.last
        if last is None or now_s - last[0] > self.config.stale_timeout_s:
            return None
        return obstacle.estimate

    def estimates(self, now_s: float) -> dict[str, KinematicEstimate | None]:
        """Return the newest estimate of every obstacle (None for stale ones)."""
        return {name: self.estimate(name, now_s) for name in self.names}

    def confirmed(self, name: str, now_s: float) -> bool:
        """Tell whether the obstacle has a fresh track with enough samples for its velocity."""
        obstacle = self._obstacles[name]
        return self.estimate(name, now_s) is not None and \
            obstacle.track_samples >= self.config.confirm_samples

    def conflict_reasons(self, name: str, now_s: float) -> list[str]:
        """Return why the obstacle's input is in conflict now (empty when it is not).

        ``'N publishers'`` while the caller says so, ``'two inconsistent streams'`` while a
        second stream is fresh (its newest sample at most ``stale_timeout_s`` before
        ``now_s``); both when both hold.
        """
        obstacle = self._obstacles[name]
        reasons = []
        if obstacle.publishers > 1:
            reasons.append(f'{obstacle.publishers} publishers')
        if obstacle.stream and not now_s - obstacle.stream[-1].stamp_s > \
                self.config.stale_timeout_s:
            reasons.append(STREAM_CONFLICT)
        return reasons

    def conflict(self, name: str, now_s: float) -> str | None:
        """Return the :meth:`conflict_reasons` joined by ``'; '``, or None when there are none."""
        return '; '.join(self.conflict_reasons(name, now_s)) or None

    def report(self, now_s: float) -> ObstacleStates:
        """Every point the filter must keep clear of, at the newest sample's stamp.

        Per obstacle, when fresh (its stamp at most ``stale_timeout_s`` before ``now_s``):
        the track under its name (``#unconfirmed`` while under-sampled); the newest pending
        candidate as ``#unconfirmed``, at rest; the conflicting stream as ``#conflict``,
        where and as fast as a line through its last samples says; all ``#conflict`` while
        the input has several
        publishers. The points are carried to the newest stamp among them at constant
        velocity (at most ``stale_timeout_s``, as between two mocap frames; the
        acceleration is kept). With no fresh point the report is empty, stamped ``now_s``.
        """
        stale = self.config.stale_timeout_s
        points: list[tuple[str, float, np.ndarray, np.ndarray, np.ndarray, float]] = []
        zero = np.zeros(3)
        for name in self.names:
            obstacle = self._obstacles[name]
            several = obstacle.publishers > 1
            radius = obstacle.radius_m
            last = obstacle.last
            if last is not None and not now_s - last[0] > stale:
                stamp, p, v, a = self._kinematics(obstacle)
                status = UNCONFIRMED if obstacle.track_samples < self.config.confirm_samples \
                    else CONFIRMED
                points.append((point_name(name, CONFLICT if several else status),
                               stamp, p, v, a, radius))
            pending = [c for c in obstacle.candidates if not c.dismissed] \
                if obstacle.candidates else None
            if pending and not now_s - pending[-1].stamp_s > stale:
                points.append((point_name(name, CONFLICT if several else UNCONFIRMED),
                               pending[-1].stamp_s, pending[-1].position, zero, zero, radius))
            if obstacle.stream and not now_s - obstacle.stream[-1].stamp_s > stale:
                # The other stream moves as its samples say (a line fit): a person it
                # carries, walking into the arm, must be kept clear of with that motion.
                t = np.array([c.stamp_s for c in obstacle.stream])
                p = np.array([c.position for c in obstacle.stream])
                position, velocity, _ = _line_fit(t - t[-1], p)
                points.append((point_name(name, CONFLICT), float(t[-1]), position, velocity,
                               zero, radius))
        if not points:
            empty = np.zeros((0, 3))
            return ObstacleStates(float(now_s), [], empty, empty.copy(), empty.copy(),
                                  radii=np.zeros(0))
        radii = np.array([point[5] for point in points], dtype=float)
        if len(points) == 1:  # the usual report: the one point is the newest (horizon 0)
            name, stamp, p, v, a, _ = points[0]
            return ObstacleStates(float(stamp), [name], np.array([p], dtype=float),
                                  np.array([v], dtype=float), np.array([a], dtype=float),
                                  radii=radii)
        stamp = max(point[1] for point in points)
        horizons = np.clip([stamp - point[1] for point in points], 0.0, stale)
        velocities = np.array([point[3] for point in points], dtype=float)
        positions = np.array([point[2] for point in points], dtype=float) + \
            velocities * horizons[:, None]
        return ObstacleStates(float(stamp), [point[0] for point in points], positions,
                              velocities, np.array([point[4] for point in points], dtype=float),
                              radii=radii)


def _line_fit(t: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares constant-velocity line through positions ``p`` (n, 3) at times ``t``.

    Returns its position at t = 0, its velocity and the fitted positions (n, 3); one sample
    (or no time spread) gives that position at rest.
    """
    t_mean = float(np.mean(t))
    p_mean = p.mean(axis=0)
    dt = t - t_mean
    spread = float(dt @ dt)
    velocity = (dt @ (p - p_mean)) / spread if spread > 0.0 else np.zeros(p.shape[1])
    if not np.isfinite(velocity).all():
        velocity = np.zeros(p.shape[1])
    return p_mean - velocity * t_mean, velocity, p_mean + dt[:, None] * velocity
