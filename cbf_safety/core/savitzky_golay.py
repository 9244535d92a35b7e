"""Causal Savitzky–Golay differentiation of a sampled position signal (paper Section VII-A).

The experiment of Section VII measures only positions — the robot joints through High Speed
Position Output and the obstacle through the motion-capture system at 100 Hz — and estimates the
velocities and accelerations the barrier of eq. (17) and the QP of eq. (18) need "by using a
Savitzky-Golay filter [17]". A Savitzky–Golay filter fits a polynomial of order ``polyorder`` by
least squares to the last ``window`` samples and evaluates the polynomial and its derivatives.

For on-line use the estimate is *causal*: the polynomial is evaluated at the newest sample, so
no future sample is needed (the price is a larger noise gain than the centred filter). On an
evenly spaced window the fit is a fixed linear combination of the samples; its coefficients are
computed once with :func:`scipy.signal.savgol_coeffs`. When the stamps in the window are not
evenly spaced — a motion-capture segment that was occluded for a frame is simply not published —
the polynomial is fitted on the actual stamps with :func:`numpy.polynomial.polynomial.polyfit`
instead, so a gap yields a correct estimate rather than a silently mis-scaled one.
"""

from dataclasses import dataclass
import math

import numpy as np
from numpy.polynomial import polynomial as npoly
from numpy.typing import ArrayLike
from scipy.signal import savgol_coeffs

from cbf_safety.core.errors import ConfigError


@dataclass(frozen=True)
class KinematicEstimate:
    """Position, velocity and acceleration estimated at one stamp.

    Attributes:
        stamp_s: Stamp of the newest sample, which the estimate refers to [s].
        position: Smoothed position, shape ``(dim,)`` [m or rad].
        velocity: First time derivative, shape ``(dim,)`` [m/s or rad/s].
        acceleration: Second time derivative, shape ``(dim,)`` [m/s² or rad/s²]; zero when
            the filter order (or the number of samples so far) is below 2.
    """

    stamp_s: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


class SavitzkyGolayDifferentiator:
    """Causal Savitzky–Golay estimator of position, velocity and acceleration.

    One instance filters one ``dim``-dimensional signal (an obstacle point, or a robot's
    joint vector). Feed samples in time order with :meth:`update`; each call returns the
    estimate at the sample just given.

    Args:
        window: Number of samples fitted, at least 2 (13 samples are 0.12 s at 100 Hz).
        polyorder: Order of the fitted polynomial, ``1 <= polyorder < window``. Order 1 gives
            velocity only (the acceleration is then always zero).
        dim: Size of one sample.
        period_s: Nominal sampling period [s] (0.01 s for the 100 Hz motion capture).
        spacing_tolerance: Largest relative deviation of a stamp interval from ``period_s``
            for the window still to count as evenly spaced (the precomputed coefficients are
            then used); a larger deviation, such as a dropped sample (interval ≈ 2 periods),
            switches to a least-squares fit on the actual stamps.

    Raises:
        ConfigError: If an argument is out of range.
    """

    def __init__(self, window: int = 13, polyorder: int = 2, dim: int = 3,
                 period_s: float = 0.01, spacing_tolerance: float = 0.05) -> None:
        for name, value in (('window', window), ('polyorder', polyorder), ('dim', dim)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ConfigError(f'{name} must be an integer, got {value!r}')
        if window < 2:
            raise ConfigError(f'window must be at least 2 samples, got {window}')
        if not 1 <= polyorder < window:
            raise ConfigError(
                f'polyorder must satisfy 1 <= polyorder < window ({window}), got {polyorder}')
        if dim < 1:
            raise ConfigError(f'dim must be at least 1, got {dim}')
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ConfigError(f'period_s must be a positive number of seconds, got {period_s}')
        if not (math.isfinite(spacing_tolerance) and 0.0 <= spacing_tolerance < 1.0):
            raise ConfigError(
                f'spacing_tolerance must lie in [0, 1), got {spacing_tolerance}')
        self._window = int(window)
        self._polyorder = int(polyorder)
        self._dim = int(dim)
        self._period = float(period_s)
        self._tolerance = float(spacing_tolerance)
        # _coeffs[n] is a (3, n) matrix: rows give position, velocity and acceleration at the
        # newest of n evenly spaced samples (oldest first). Orders are lowered while n is
        # smaller than polyorder + 1, so the start-up estimates use what there is.
        self._coeffs: list[np.ndarray] = [np.zeros((3, 0))]
        for n in range(1, self._window + 1):
            order = min(self._polyorder, n - 1)
            self._coeffs.append(np.vstack([
                savgol_coeffs(n, order, deriv=deriv, delta=self._period, pos=n - 1, use='dot')
                for deriv in range(3)]))
        # Ring buffer written twice (at i and i + window) so the last n samples are always one
        # contiguous, chronologically ordered slice: no copy or roll per update.
        self._stamps = np.zeros(2 * self._window)
        self._samples = np.zeros((2 * self._window, self._dim))
        self._head = 0
        self._count = 0
        self._last_stamp = -math.inf
        self._even_limit = self._tolerance * self._period
        # Samples since the last interval off the nominal period (the newest sample counts
        # 0): the window of n samples is evenly spaced when this is at least n - 1.
        self._even_run = 0

    @property
    def ready(self) -> bool:
        """True once ``window`` samples are in the buffer (full-order, full-window estimates)."""
        return self._count >= self._window

    @property
    def window(self) -> int:
        """Number of samples fitted."""
        return self._window

    @property
    def polyorder(self) -> int:
        """Order of the fitted polynomial."""
        return self._polyorder

    @property
    def dim(self) -> int:
        """Size of one sample."""
        return self._dim

    @property
    def period_s(self) -> float:
        """Nominal sampling period [s]."""
        return self._period

    def reset(self) -> None:
        """Forget every sample (for example after a long occlusion of a tracked obstacle)."""
        self._head = 0
        self._count = 0
        self._last_stamp = -math.inf
        self._even_run = 0

    def update(self, stamp_s: float, sample: ArrayLike) -> KinematicEstimate:
        """Add one sample and return the estimate at its stamp.

        Args:
            stamp_s: Stamp of the sample [s]; must be strictly after the previous one.
            sample: Measured position, shape ``(dim,)`` [m or rad].

        Returns:
            The estimate at ``stamp_s``. Its arrays are read-only.

        Raises:
            ValueError: If the stamp is not finite or not strictly after the previous one, or
                the sample has the wrong shape or a non-finite entry. The filter state is left
                unchanged, so the caller may skip the sample and continue.
        """
        stamp = float(stamp_s)
        if not math.isfinite(stamp):
            raise ValueError(f'sample stamp must be finite, got {stamp_s}')
        if stamp <= self._last_stamp:
            raise ValueError(
                f'sample stamp {stamp!r} s is not after the previous one {self._last_stamp!r} s')
        x = np.asarray(sample, dtype=float)
        if x.shape != (self._dim,):
            raise ValueError(f'sample must have shape ({self._dim},), got {x.shape}')
        if not np.isfinite(x).all():
            raise ValueError(f'sample has a non-finite entry: {x}')

        return self.update_unchecked(stamp, x)

    def update_unchecked(self, stamp_s: float, sample: np.ndarray) -> KinematicEstimate:
        """:meth:`update` for a caller that has validated the sample itself.

        Args:
            stamp_s: Stamp of the sample [s], finite and strictly after the previous one.
            sample: Measured position, a finite float array of shape ``(dim,)`` [m or rad].

        Returns:
            The estimate at ``stamp_s``, as :meth:`update` gives it (read-only arrays).
        """
        w = self._window
        i = self._head
        # The window is evenly spaced while every interval in it is within the tolerance of
        # the period: tracked per sample instead of re-checking the window's intervals.
        if abs((stamp_s - self._last_stamp) - self._period) <= self._even_limit:
            self._even_run += 1
        else:
            self._even_run = 0
        self._stamps[i] = self._stamps[i + w] = stamp_s
        self._samples[i] = self._samples[i + w] = sample
        self._head = (i + 1) % w
        n = self._count = min(self._count + 1, w)
        self._last_stamp = stamp_s

        end = i + w + 1  # one past the newest copy
        if n < 2 or self._even_run >= n - 1:
            out = self._coeffs[n].dot(self._samples[end - n:end])
        else:
            out = self._fit_uneven(self._stamps[end - n:end], self._samples[end - n:end])
        out.setflags(write=False)
        return KinematicEstimate(stamp_s, out[0], out[1], out[2])

    def _fit_uneven(self, stamps: np.ndarray, samples: np.ndarray) -> np.ndarray:
        """Least-squares polynomial on the actual stamps, differentiated at the newest one."""
        order = min(self._polyorder, len(stamps) - 1)
        # Time in periods relative to the newest sample keeps the Vandermonde matrix well
        # conditioned; the newest sample is then at x = 0 and derivatives are the coefficients.
        x = (stamps - stamps[-1]) / self._period
        c = npoly.polyfit(x, samples, order)  # shape (order + 1, dim), lowest power first
        out = np.zeros((3, self._dim))
        out[0] = c[0]
        out[1] = c[1] / self._period
        if order >= 2:
            out[2] = 2.0 * c[2] / self._period ** 2
        return out
