"""Guards around the adaptive law (10): a gate for each sample and a monitor for theta_hat.

The update law trusts every sample: one wrong-but-plausible rate (a 20 rad/s glitch,
an extra sample 5 ms after the real one) enters (10) as a huge prediction error and
moves ``theta_hat`` by orders of magnitude. Two pure pieces stop that:

:class:`SampleGate` (before (10))
    *Interval*: a sample closer than :data:`MIN_INTERVAL_PERIODS` control periods to the
    last accepted one is dropped (extra or double-rate telemetry never counts as a
    second step); otherwise it spans ``n = round(dt / T)`` periods, and the law adapts
    only when ``n == 1``.
    *Value*: the one-step prediction of the plant (7) from the last accepted sample and
    the command that followed it, ``x_pred = A^n x(k) + sum_{i<n} A^i B M u(k)``,
    must match the sample on every axis within
    ``bound_i = n * (margin * T * alpha_max_i + max(floor, NOISE_SIGMAS * s_i))``, where
    ``alpha_max_i = sum_j |(J^-1 M)_ij| max(|u_min_j|, |u_max_j|)`` (rad/s^2) is the
    largest angular acceleration the motors can produce about axis i. The true plant
    ``x(k+1) = A x(k) + B M Lambda u(k) + d`` differs from the prediction by
    ``B M (Lambda - I) u``, at most ``T alpha_max`` for any Lambda in [0, 1]; the
    margin (default 2) covers disturbances and another controller holding the motors
    (the autopilot's fallback), the last term gyro noise: ``s_i`` is the standard deviation of
    axis i's one-step innovation ``x - x_pred`` over accepted one-period samples (plain moments of
    the first ones, then exponential ones over :data:`NOISE_TIME_S`), about their mean, so that a
    sensor offset, which the innovation carries as a constant, does not widen the gate; rejected
    samples (a glitch) do not count. White noise of sigma per sample gives
    ``s_i = sqrt(1 + a_ii^2) sigma``, about ``sqrt(2) sigma``: the floor alone (3 deg/s) rejected
    1531 of 14000 samples at 2 deg/s on hex_x at 400 Hz (whose physical yaw term is 1.0 deg/s)
    and tripped the monitor; with the measured term none (a white-noise sample lies outside with
    probability 6e-7 per axis). Rejected samples are dropped
    and counted; after :data:`REANCHOR_AFTER` rejections in a row the model, not the
    sample, is taken to be wrong: the next implausible sample (the 4th in a row) is
    accepted as the truth and tracking re-synchronised.
    *Repetition*: a sample whose three rates equal the last accepted sample's bit for bit
    while the prediction moved by more than :data:`FROZEN_MOTION_RAD_S` on some axis is
    answered but not learnt from (``REPEATED``): the model expected motion and the sensor
    shows none, a residual that no effectiveness explains (no real sensor repeats its noise,
    and no controller can fly on a frozen one). :attr:`SampleGate.frozen_samples` counts such
    samples since the value last changed; a change resets it.

:class:`AdaptationMonitor` (after (10))
    The safe set is ``S = {theta : finite, ||theta||_F < radius}`` with the projection
    radius of the allocator (:func:`default_theta_radius` by default). **Rule**: fall
    back to the fixed pseudo-inverse ``u = M^+ v_d`` (adaptation frozen) at the first
    step where theta_hat leaves S (non-finite, or at the projection boundary) or
    where at least :data:`TRIP_REJECTIONS` of the last :data:`TRIP_WINDOW` samples were
    implausible. The estimate held meanwhile is the last theta_hat inside S (or 0).
    **Resume** (one rule per cause, which cannot oscillate): after ``hold`` consecutive
    clean samples (accepted, the held estimate inside the resume ball), where ``hold`` is
    ``resume_samples`` at the cause's first trip and doubles with each further trip of the
    same cause (at most :data:`MAX_HOLD_DOUBLINGS` times); for the safe-set cause the
    resume ball is :data:`HYSTERESIS_FRACTION` of the radius (hysteresis): an estimate held
    at its bound (a law that presses against the projection) is never resumed from, since
    resuming would trip again at the next step.

:class:`AdaptState` names what the adaptation did with the last sample (NAMED_VALUE_FLOAT
``ADAPT``) and :class:`StateShares` how long each state lasted, from times the caller gives.
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Sequence

import numpy as np

__all__ = [
    "CAUSE_IMPLAUSIBLE", "CAUSE_SAFE_SET", "FROZEN_MOTION_RAD_S", "HYSTERESIS_FRACTION", "MAX_HOLD_DOUBLINGS",
    "MIN_INTERVAL_PERIODS", "NOISE_SIGMAS", "NOISE_TIME_S", "REANCHOR_AFTER", "TRIP_REJECTIONS", "TRIP_WINDOW",
    "AdaptState", "AdaptationMonitor",
    "GateVerdict", "SampleGate", "StateShares", "default_theta_radius", "max_angular_acceleration",
    "typical_interval_s",
]

#: Samples closer than this many periods to the last accepted one are extras.
MIN_INTERVAL_PERIODS = 0.75
#: Rejections in a row after which the next implausible sample is taken as the truth (re-anchor).
REANCHOR_AFTER = 3
#: A repeated value counts as frozen only where the prediction moved more than this (rad/s) on some
#: axis in the step: a tenth of the resolution of a 16-bit gyro at +-2000 deg/s (0.061 deg/s).
FROZEN_MOTION_RAD_S = 1e-4
#: The gate's noise term: this many RMS innovations (a Gaussian beyond 5 sigma: 5.7e-7 per axis) ...
NOISE_SIGMAS = 5.0
#: ... measured as an exponential mean over this time (s).
NOISE_TIME_S = 1.0
#: The monitor trips when this many of the last TRIP_WINDOW samples were implausible.
TRIP_REJECTIONS = 3
TRIP_WINDOW = 10
#: Default radius: the correction (M Lambda)^+ - M^+ = 3 M^+ that Lambda = 0.25 I needs.
DEFAULT_RADIUS_PINV_MULTIPLE = 3.0
#: Fall-back causes (:attr:`AdaptationMonitor.cause`).
CAUSE_SAFE_SET = "safe set"
CAUSE_IMPLAUSIBLE = "implausible telemetry"
#: After a safe-set trip, adaptation resumes only from an estimate inside this fraction of the radius.
HYSTERESIS_FRACTION = 0.5
#: The hold before a resume doubles with each trip of the same cause, at most this many times.
MAX_HOLD_DOUBLINGS = 5


def default_theta_radius(M: np.ndarray) -> float:
    """Projection radius (Frobenius) for theta_hat: ``3 ||M^+||_F``.

    (M Lambda)^+ = M^+ / lambda for a uniform effectiveness lambda, so a correction of
    3 M^+ is what every motor at 25 % of its effectiveness needs; beyond that the
    estimate explains the data with a vehicle that could not fly. M: (n, l).
    """
    return DEFAULT_RADIUS_PINV_MULTIPLE * float(np.linalg.norm(np.linalg.pinv(M)))


def typical_interval_s(intervals: Sequence[float]) -> float:
    """The sample interval a stream keeps (s): the mean of the intervals strictly between half and one
    and a half times their median, so that a dropped sample (twice the interval) or an extra one
    (half of it or less) does not move it, while timestamps rounded to a clock tick average out
    (2.5 ms samples stamped in whole ms: 2 and 3 ms, mean 2.5 ms). ``intervals``: at least one, > 0."""
    ordered = sorted(intervals)
    median = ordered[len(ordered) // 2]
    kept = [v for v in ordered if 0.5 * median < v < 1.5 * median]
    return sum(kept) / len(kept)


def max_angular_acceleration(M: np.ndarray, inertia_kg_m2: np.ndarray, u_min: np.ndarray,
                             u_max: np.ndarray) -> np.ndarray:
    """``alpha_max_i = sum_j |(J^-1 M)_ij| max(|u_min_j|, |u_max_j|)``, shape (3,), rad/s^2.

    M: (3, l) torque effectiveness, N m per (rad/s)^2; inertia (3, 3) kg m^2; u limits (l,).
    """
    per_motor = np.maximum(np.abs(np.asarray(u_min, dtype=float)), np.abs(np.asarray(u_max, dtype=float)))
    return np.abs(np.linalg.solve(np.asarray(inertia_kg_m2, dtype=float), M)) @ per_motor


class GateVerdict(enum.Enum):
    ACCEPT = "accept"  # one period after the last accepted sample, as predicted: adapt
    ACCEPT_NO_ADAPT = "accept_no_adapt"  # first sample, or n > 1 periods since the last accepted one
    EARLY = "early"  # an extra sample: dropped
    IMPLAUSIBLE = "implausible"  # farther from the prediction than physics allows: dropped
    REANCHOR = "reanchor"  # implausible once too often: accepted, tracking re-synchronised
    REPEATED = "repeated"  # the last accepted value again while the prediction moved: answered, not learnt from


class SampleGate:
    """Interval and value check of each rate sample against the plant's one-step prediction.

    Parameters
    ----------
    A : (3, 3), B : (3, 3)
        Discrete plant (7).
    M : (3, l)
        Torque effectiveness (nominal, Lambda = I).
    period_s : float
        Control period T.
    alpha_max_rad_s2 : (3,)
        From :func:`max_angular_acceleration`.
    margin : float
        Multiple of the physical bound allowed (>= 1).
    floor_rad_s : float
        The least noise allowance on each axis' bound (rad/s); the measured one replaces it when larger.

    Notes
    -----
    :meth:`check` runs once per sample on three numbers, so it works on Python floats:
    numpy's per-call overhead on 3-vectors was most of the gate's cost (8.5 us a sample).
    """

    def __init__(self, *, A: np.ndarray, B: np.ndarray, M: np.ndarray, period_s: float,
                 alpha_max_rad_s2: np.ndarray, margin: float = 2.0, floor_rad_s: float = 0.05) -> None:
        A = np.asarray(A, dtype=float)
        if A.shape != (3, 3):
            raise ValueError(f"A: expected 3 x 3, found {' x '.join(map(str, A.shape))}")
        self._A = tuple(A.ravel().tolist())
        self._BM = np.asarray(B, dtype=float) @ np.asarray(M, dtype=float)
        self.period_s = float(period_s)
        physical = margin * self.period_s * np.asarray(alpha_max_rad_s2, dtype=float)
        self._physical_rad_s = tuple(physical.tolist())
        self._floor_rad_s = float(floor_rad_s)
        self._noise_weight = min(1.0, self.period_s / NOISE_TIME_S)
        self._noise_samples = 0
        self._innovation: tuple[float, float, float] | None = None  # of the last accepted one-period sample
        self._innovation_mean = (0.0, 0.0, 0.0)  # per axis (rad/s)
        self._innovation_var = (0.0, 0.0, 0.0)  # per axis, about that mean ((rad/s)^2)
        self.step_bound_rad_s = self._bounds()
        self._BMu_array = np.zeros(3)
        self._BMu = (0.0, 0.0, 0.0)  # B M u of the last command
        self._predicted = (0.0, 0.0, 0.0)  # the next sample one period after the last accepted one
        self._t_s: float | None = None
        self._x_last = (0.0, 0.0, 0.0)  # the last accepted sample
        self._in_a_row = 0
        #: Repeated samples since the value last changed (see the module docstring).
        self.frozen_samples = 0
        #: Time (s) of the last accepted sample whose value changed; None before one.
        self.changed_at_s: float | None = None

    def reset(self) -> None:
        """Forget the last sample (after a gap or a reboot the next one starts afresh; the noise estimate stays)."""
        self._t_s = None
        self._innovation = None
        self._in_a_row = 0
        self.frozen_samples = 0
        self.changed_at_s = None

    def check(self, t_s: float, x: Sequence[float]) -> GateVerdict:
        """Verdict for a sample x (3,) rad/s taken at ``t_s`` (s, autopilot clock, newer than the last)."""
        self._innovation = None
        if self._t_s is None:
            self.changed_at_s = t_s
            return GateVerdict.ACCEPT_NO_ADAPT
        periods = (t_s - self._t_s) / self.period_s
        if periods < MIN_INTERVAL_PERIODS:
            return GateVerdict.EARLY
        steps = max(1, round(periods))
        p0, p1, p2 = self._predicted
        for _ in range(steps - 1):
            p0, p1, p2 = self._predict(p0, p1, p2)
        x0, x1, x2 = x
        d0, d1, d2 = self.step_bound_rad_s
        e0, e1, e2 = x0 - p0, x1 - p1, x2 - p2
        if abs(e0) <= steps * d0 and abs(e1) <= steps * d1 and abs(e2) <= steps * d2:
            self._in_a_row = 0
            self._innovation = (e0, e1, e2) if steps == 1 else None
            l0, l1, l2 = self._x_last
            if x0 == l0 and x1 == l1 and x2 == l2:
                if max(abs(p0 - l0), abs(p1 - l1), abs(p2 - l2)) > FROZEN_MOTION_RAD_S:
                    self.frozen_samples += 1
                    return GateVerdict.REPEATED
            else:
                self.frozen_samples = 0
                self.changed_at_s = t_s
            return GateVerdict.ACCEPT if steps == 1 else GateVerdict.ACCEPT_NO_ADAPT
        self._in_a_row += 1
        if self._in_a_row > REANCHOR_AFTER:
            self._in_a_row = 0
            return GateVerdict.REANCHOR
        return GateVerdict.IMPLAUSIBLE

    def commit(self, t_s: float, x: Sequence[float], u: np.ndarray) -> None:
        """Record an accepted sample x (3,) and the command u (l,) answered to it, (rad/s)^2."""
        self._t_s = t_s
        if self._innovation is not None:
            self._learn_noise(*self._innovation)
            self._innovation = None
        b0, b1, b2 = self._BM.dot(u, self._BMu_array).tolist()
        self._BMu = (b0, b1, b2)
        # The next sample's prediction, made now: after the command left, not when the sample is in.
        x0, x1, x2 = x
        x0, x1, x2 = float(x0), float(x1), float(x2)
        self._x_last = (x0, x1, x2)
        self._predicted = self._predict(x0, x1, x2)

    @property
    def innovation_sigma_rad_s(self) -> tuple[float, float, float]:
        """The measured standard deviation of each axis' one-step innovation (rad/s), the gate's noise estimate."""
        v0, v1, v2 = self._innovation_var
        return (v0**0.5, v1**0.5, v2**0.5)

    def _bounds(self) -> tuple[float, float, float]:
        floor = self._floor_rad_s
        b0, b1, b2 = self._physical_rad_s
        s0, s1, s2 = self.innovation_sigma_rad_s
        return (b0 + max(floor, NOISE_SIGMAS * s0), b1 + max(floor, NOISE_SIGMAS * s1),
                b2 + max(floor, NOISE_SIGMAS * s2))

    def _learn_noise(self, e0: float, e1: float, e2: float) -> None:
        """Fold the committed sample's one-period innovation (rad/s per axis, within the bound) into the
        exponentially weighted mean and variance."""
        self._noise_samples += 1
        w = max(self._noise_weight, 1.0 / self._noise_samples)  # the plain mean until NOISE_TIME_S is filled
        means, variances = [], []
        for e, mean, var in zip((e0, e1, e2), self._innovation_mean, self._innovation_var, strict=True):
            d = e - mean
            means.append(mean + w * d)
            variances.append((1.0 - w) * (var + w * d * d))
        self._innovation_mean = (means[0], means[1], means[2])
        self._innovation_var = (variances[0], variances[1], variances[2])
        self.step_bound_rad_s = self._bounds()

    def _predict(self, p0: float, p1: float, p2: float) -> tuple[float, float, float]:
        """One period of (7) from rates p (rad/s) under the last command: ``A p + B M u``."""
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = self._A
        b0, b1, b2 = self._BMu
        return (a00 * p0 + a01 * p1 + a02 * p2 + b0, a10 * p0 + a11 * p1 + a12 * p2 + b1,
                a20 * p0 + a21 * p1 + a22 * p2 + b2)


class AdaptationMonitor:
    """Decides, per accepted or rejected sample, whether the adaptive allocator may run.

    Parameters
    ----------
    radius : float
        Projection radius of theta_hat (Frobenius); S is the open ball of this radius.
    resume_samples : int
        Consecutive clean samples needed to resume after a cause's first trip (the hold doubles
        with each further trip of the same cause, :data:`MAX_HOLD_DOUBLINGS` times at most).
    """

    def __init__(self, radius: float, resume_samples: int) -> None:
        self.radius = float(radius)
        self._inner_radius_squared = (self.radius * (1 - 1e-9)) ** 2  # the projection's boundary is outside
        self._resume_radius_squared = self._inner_radius_squared
        self.resume_samples = int(resume_samples)
        self.fallback = False
        self.trips = 0
        self.trips_by_cause = {CAUSE_SAFE_SET: 0, CAUSE_IMPLAUSIBLE: 0}
        self.cause: str | None = None  # of the current or last fall-back
        self.reason = ""
        self.hold_samples = self.resume_samples  # clean samples the current fall-back needs
        self._recent: deque[bool] = deque(maxlen=TRIP_WINDOW)  # True: implausible
        self._clean = 0
        self.safe_theta_hat: np.ndarray | None = None  # the last estimate seen inside S

    def restart_point(self, theta_hat: np.ndarray) -> np.ndarray:
        """The estimate to hold during a fall-back: theta_hat if in S, else the last one in S (or 0)."""
        if self.in_safe_set(theta_hat):
            return theta_hat
        return self.safe_theta_hat if self.safe_theta_hat is not None else np.zeros_like(theta_hat)

    def in_safe_set(self, theta_hat: np.ndarray) -> bool:
        """Finite and strictly inside the ball (a non-finite entry makes the squared norm nan or inf)."""
        squared = float(np.vdot(theta_hat, theta_hat))
        return squared < self._inner_radius_squared

    def resumable(self, theta_hold: np.ndarray) -> bool:
        """Whether the held estimate lies inside the resume ball of the current cause (the hysteresis)."""
        return float(np.vdot(theta_hold, theta_hold)) < self._resume_radius_squared

    def observe(self, *, implausible: bool, theta_hat: np.ndarray) -> bool | None:
        """Feed one sample's outcome and the estimate after it; returns True when falling back
        now, False when resuming now, None otherwise. During a fall-back pass the held
        estimate (:meth:`restart_point`)."""
        self._recent.append(implausible)
        if not self.fallback:
            safe = self.in_safe_set(theta_hat)
            if safe:
                if self.safe_theta_hat is None or self.safe_theta_hat.shape != theta_hat.shape:
                    self.safe_theta_hat = np.array(theta_hat, dtype=float)
                else:
                    self.safe_theta_hat[...] = theta_hat
            if not safe:
                self._trip(CAUSE_SAFE_SET, self._safe_set_reason(theta_hat))
            elif (implausible_count := sum(self._recent)) >= TRIP_REJECTIONS:
                self._trip(CAUSE_IMPLAUSIBLE,
                           f"{implausible_count} of the last {len(self._recent)} samples implausible")
            else:
                return None
            return True
        self._clean = self._clean + 1 if not implausible and self.resumable(theta_hat) else 0
        if self._clean >= self.hold_samples:
            self.fallback = False
            self._recent.clear()
            return False
        return None

    def _safe_set_reason(self, theta_hat: np.ndarray) -> str:
        norm = float(np.linalg.norm(theta_hat))
        if not np.isfinite(norm):
            return "theta_hat left its safe set (not finite)"
        return f"theta_hat left its safe set (||theta_hat||_F at {100.0 * norm / self.radius:.0f} % of its bound)"

    def _trip(self, cause: str, reason: str) -> None:
        self.fallback = True
        self.trips += 1
        self.trips_by_cause[cause] += 1
        self.cause, self.reason = cause, reason
        self.hold_samples = self.resume_samples << min(self.trips_by_cause[cause] - 1, MAX_HOLD_DOUBLINGS)
        fraction = HYSTERESIS_FRACTION if cause == CAUSE_SAFE_SET else 1.0 - 1e-9
        self._resume_radius_squared = (self.radius * fraction) ** 2
        self._clean = 0


class AdaptState(enum.IntEnum):
    """What adaptation did with the last rate sample (NAMED_VALUE_FLOAT ``ADAPT``)."""

    LEARNING = 0  # the law learnt from the step that led to it
    GATE = 1  # frozen by the sample gate (or the output): this step not learnt from
    MONITOR = 2  # frozen by the monitor: the fixed allocation flies, theta_hat held
    FALLBACK = 3  # the autopilot has control: no commands (no sample yet, stale telemetry, frozen rate sensor)
    OFF = 4  # adaptation off: disabled by the scenario, or refused (the sample rate disagrees with rate_hz)


class StateShares:
    """Time spent in each of ``count`` states over the last ``window_s`` and in all, from the
    times (s) the caller gives; :meth:`enter` costs one comparison while the state stays.

    Time is kept in buckets of ``bucket_s``: the window's share is exact to one bucket.
    """

    def __init__(self, count: int, *, window_s: float = 60.0, bucket_s: float = 1.0) -> None:
        self._count = count
        self._bucket_s = float(bucket_s)
        self._slots = round(window_s / bucket_s)
        self._buckets = [[0.0] * count for _ in range(self._slots)]
        self._bucket_index = [-1] * self._slots  # which bucket (t // bucket_s) each slot holds
        self.totals_s = [0.0] * count
        self.state: int | None = None
        self._since_s = 0.0

    def enter(self, state: int, t_s: float) -> None:
        """The state from ``t_s`` on."""
        if state == self.state:
            return
        self._account(t_s)
        self.state = state

    def _account(self, t_s: float) -> None:
        """Charge the time from the last change (or query) to ``t_s`` to the current state."""
        current, since = self.state, self._since_s
        if current is None or t_s <= since:
            self._since_s = max(since, t_s) if current is not None else t_s
            return
        self.totals_s[current] += t_s - since
        first = max(since, t_s - self._slots * self._bucket_s)  # older time is outside every window
        index = int(first // self._bucket_s)
        while first < t_s:
            end = min(t_s, (index + 1) * self._bucket_s)
            slot = index % self._slots
            if self._bucket_index[slot] != index:
                self._bucket_index[slot] = index
                self._buckets[slot] = [0.0] * self._count
            self._buckets[slot][current] += end - first
            first, index = end, index + 1
        self._since_s = t_s

    def window_shares(self, now_s: float) -> list[float]:
        """Share of each state in the last window up to ``now_s`` (zeros before any time passed)."""
        self._account(now_s)
        oldest = int(now_s // self._bucket_s) - self._slots + 1
        sums = [0.0] * self._count
        for slot, index in enumerate(self._bucket_index):
            if index >= oldest:
                for state, seconds in enumerate(self._buckets[slot]):
                    sums[state] += seconds
        total = sum(sums)
        return [v / total for v in sums] if total > 0.0 else sums

    def total_shares(self, now_s: float) -> list[float]:
        """Share of each state since the first :meth:`enter`."""
        self._account(now_s)
        total = sum(self.totals_s)
        return [v / total for v in self.totals_s] if total > 0.0 else list(self.totals_s)
