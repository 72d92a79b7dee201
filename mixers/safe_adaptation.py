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
    ``bound_i = n * (margin * T * alpha_max_i + floor)``, where
    ``alpha_max_i = sum_j |(J^-1 M)_ij| max(|u_min_j|, |u_max_j|)`` (rad/s^2) is the
    largest angular acceleration the motors can produce about axis i. The true plant
    ``x(k+1) = A x(k) + B M Lambda u(k) + d`` differs from the prediction by
    ``B M (Lambda - I) u``, at most ``T alpha_max`` for any Lambda in [0, 1]; the
    margin (default 2) covers disturbances and another controller holding the motors
    (the autopilot's fallback), the floor gyro noise. Rejected samples are dropped
    and counted; :data:`REANCHOR_AFTER` rejections in a row mean the model, not the
    sample, is wrong: the next one is accepted and tracking re-synchronised.

:class:`AdaptationMonitor` (after (10))
    The safe set is ``S = {theta : finite, ||theta||_F < radius}`` with the projection
    radius of the allocator (:func:`default_theta_radius` by default). **Rule**: fall
    back to the fixed pseudo-inverse ``u = M^+ v_d`` (adaptation frozen) at the first
    step where theta_hat leaves S (non-finite, or at the projection boundary) or
    where at least :data:`TRIP_REJECTIONS` of the last :data:`TRIP_WINDOW` samples were
    implausible; resume adaptation, from the last theta_hat inside S, after
    ``resume_samples`` consecutive accepted samples with theta_hat in S.
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Sequence

import numpy as np

__all__ = [
    "MIN_INTERVAL_PERIODS", "REANCHOR_AFTER", "TRIP_REJECTIONS", "TRIP_WINDOW", "AdaptationMonitor",
    "GateVerdict", "SampleGate", "default_theta_radius", "max_angular_acceleration",
]

#: Samples closer than this many periods to the last accepted one are extras.
MIN_INTERVAL_PERIODS = 0.75
#: Rejections in a row after which the next sample is taken as the truth (re-anchor).
REANCHOR_AFTER = 3
#: The monitor trips when this many of the last TRIP_WINDOW samples were implausible.
TRIP_REJECTIONS = 3
TRIP_WINDOW = 10
#: Default radius: the correction (M Lambda)^+ - M^+ = 3 M^+ that Lambda = 0.25 I needs.
DEFAULT_RADIUS_PINV_MULTIPLE = 3.0


def default_theta_radius(M: np.ndarray) -> float:
    """Projection radius (Frobenius) for theta_hat: ``3 ||M^+||_F``.

    (M Lambda)^+ = M^+ / lambda for a uniform effectiveness lambda, so a correction of
    3 M^+ is what every motor at 25 % of its effectiveness needs; beyond that the
    estimate explains the data with a vehicle that could not fly. M: (n, l).
    """
    return DEFAULT_RADIUS_PINV_MULTIPLE * float(np.linalg.norm(np.linalg.pinv(M)))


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
        Added to each axis' bound (gyro noise).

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
        bound = margin * self.period_s * np.asarray(alpha_max_rad_s2, dtype=float) + floor_rad_s
        self.step_bound_rad_s = tuple(bound.tolist())
        self._BMu_array = np.zeros(3)
        self._BMu = (0.0, 0.0, 0.0)  # B M u of the last command
        self._predicted = (0.0, 0.0, 0.0)  # the next sample one period after the last accepted one
        self._t_s: float | None = None
        self._in_a_row = 0

    def reset(self) -> None:
        """Forget the last sample (after a gap or a reboot the next one starts afresh)."""
        self._t_s = None
        self._in_a_row = 0

    def check(self, t_s: float, x: Sequence[float]) -> GateVerdict:
        """Verdict for a sample x (3,) rad/s taken at ``t_s`` (s, autopilot clock, newer than the last)."""
        if self._t_s is None:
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
        if abs(x0 - p0) <= steps * d0 and abs(x1 - p1) <= steps * d1 and abs(x2 - p2) <= steps * d2:
            self._in_a_row = 0
            return GateVerdict.ACCEPT if steps == 1 else GateVerdict.ACCEPT_NO_ADAPT
        self._in_a_row += 1
        if self._in_a_row > REANCHOR_AFTER:
            self._in_a_row = 0
            return GateVerdict.REANCHOR
        return GateVerdict.IMPLAUSIBLE

    def commit(self, t_s: float, x: Sequence[float], u: np.ndarray) -> None:
        """Record an accepted sample x (3,) and the command u (l,) answered to it, (rad/s)^2."""
        self._t_s = t_s
        b0, b1, b2 = self._BM.dot(u, self._BMu_array).tolist()
        self._BMu = (b0, b1, b2)
        # The next sample's prediction, made now: after the command left, not when the sample is in.
        x0, x1, x2 = x
        self._predicted = self._predict(float(x0), float(x1), float(x2))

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
        Consecutive clean samples (accepted, theta_hat in S) needed to resume.
    """

    def __init__(self, radius: float, resume_samples: int) -> None:
        self.radius = float(radius)
        self._inner_radius_squared = (self.radius * (1 - 1e-9)) ** 2  # the projection's boundary is outside
        self.resume_samples = int(resume_samples)
        self.fallback = False
        self.trips = 0
        self.reason = ""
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

    def observe(self, *, implausible: bool, theta_hat: np.ndarray) -> bool | None:
        """Feed one sample's outcome and the estimate after it; returns True when falling back
        now, False when resuming now, None otherwise. During a fall-back pass the held
        estimate (:meth:`restart_point`)."""
        self._recent.append(implausible)
        safe = self.in_safe_set(theta_hat)
        if not self.fallback:
            if safe:
                if self.safe_theta_hat is None or self.safe_theta_hat.shape != theta_hat.shape:
                    self.safe_theta_hat = np.array(theta_hat, dtype=float)
                else:
                    self.safe_theta_hat[...] = theta_hat
            if not safe:
                self.reason = "theta_hat left its safe set"
            elif (implausible_count := sum(self._recent)) >= TRIP_REJECTIONS:
                self.reason = f"{implausible_count} of the last {len(self._recent)} samples implausible"
            else:
                return None
            self.fallback = True
            self.trips += 1
            self._clean = 0
            return True
        self._clean = self._clean + 1 if safe and not implausible else 0
        if self._clean >= self.resume_samples:
            self.fallback = False
            self._recent.clear()
            return False
        return None
