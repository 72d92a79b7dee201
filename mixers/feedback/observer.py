"""Rate control on a Kalman estimate of the rates and of the disturbance acceleration.

Registered as ``observer``. INDI (:mod:`mixers.feedback.indi`) cancels whatever the model does not explain
(a weak motor's trim moment, a centre-of-gravity offset, turbulence) with the *measured* angular
acceleration, a derivative of the gyro: with real gyro noise (1-2 deg/s at the rate loop) that derivative
is most of what reaches the motors (measured on ``hover_motor_fault`` at 1 deg/s, no fault: true-rate RMS
0.0173 rad/s for INDI against 0.0045 for PX4's PID). This law estimates the same disturbance with a
Kalman filter whose gain follows the noise it measures: with little noise it is as fast as INDI, with much
it trusts the model and rejects the noise.

Model, per body axis i (the disturbance ``d`` in rad/s^2, a random walk)::

    w(k+1) = w(k) + dt (b(k) + d(k))        b(k) = (J^-1 tau_a(k))_i, the modelled moment's acceleration
    d(k+1) = d(k) + q_k,  E[q_k^2] = j^2 dt     (j: ``disturbance_jerk_rad_s3``)
    y(k) = w(k) + n_k,    E[n_k^2] = sigma^2    (sigma measured online, at least ``noise_floor_deg_s``)

``tau_a`` is the realised moment (``tau_d - unallocated``) through the first-order actuator model INDI
uses (corner ``actuator_frequency_rad_s``, the frame's ``1 / motor_time_constant_s`` by default), averaged
over the period. The filter is the time-varying Kalman filter of this model (2 x 2 per axis, so the gain
follows sigma as it is measured), and the law is::

    tau_d(k) = J (Kw o (r - w_hat(k)) - d_hat(k))         (Kw: ``rate_gain_*_per_s``, 1/s)

The noise: for white noise the second difference ``y(k) - 2 y(k-1) + y(k-2)`` has variance
``6 sigma^2`` (a flying vehicle's own rates add ``w'' dt^2``, negligible at a rate loop's sample rate);
``sigma^2`` is its exponential mean square over :data:`NOISE_TIME_S` divided by 6, each term clipped at
:data:`NOISE_CLIP_SIGMAS` of the estimate so that a manoeuvre's step does not count as noise.

What it guarantees: for the model above, the filter is the minimum-variance linear estimate of ``(w, d)``
given the measurements (Kalman), so its disturbance estimate is unbiased for a constant ``d`` (a motor's
trim moment is removed exactly in steady state, as by INDI or an integrator). In continuous time the
filter's bandwidth is ``(j^2 / (sigma^2 dt))^(1/4)``: ten times the noise costs a factor 1.8 in speed,
where INDI's fixed filter passes the noise's derivative unchanged.

Works for one vehicle or a batch (leading ``shape`` axes); all state (..., 3).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from ..design import Design
from ..errors import DesignError
from ..geometry import Frame
from ..linalg import matvec
from .base import plant_prediction_error
from .indi import actuator_coefficient

__all__ = ["NOISE_CLIP_SIGMAS", "NOISE_TIME_S", "OBSERVER_DEFAULTS", "ObserverFeedback", "ObserverParameters",
           "observer_parameters"]

#: The change detector: the innovation's exponential mean over this time (s, at least 4 periods) ...
DETECT_TIME_S = 0.02
#: ... beyond this many of its standard deviations under the model (a Gaussian: 6e-5 per step) opens the
#: disturbance's covariance.
DETECT_SIGMAS = 4.0
#: The noise estimate's time constant (s) ...
NOISE_TIME_S = 1.0
#: ... and the clip of each squared second difference, in estimated standard deviations (of the difference).
NOISE_CLIP_SIGMAS = 4.0

_AXES = ("p", "q", "r")

#: Parameters and defaults (SI; ``actuator_frequency_rad_s`` NaN: the frame's ``1 / motor_time_constant_s``).
OBSERVER_DEFAULTS: Mapping[str, float] = MappingProxyType({
    "rate_gain_p_per_s": 25.0, "rate_gain_q_per_s": 25.0, "rate_gain_r_per_s": 12.0,
    "disturbance_jerk_rad_s3": 300.0,
    "noise_floor_deg_s": 0.02,
    "actuator_frequency_rad_s": math.nan,
})


@dataclass(frozen=True, kw_only=True, slots=True)
class ObserverParameters:
    """The law's parameters in SI.

    Attributes
    ----------
    rate_gain_per_s : (3,)           Kw
    disturbance_jerk_rad_s3 : float  j, the random walk's intensity (rad/s^3 per sqrt(Hz))
    noise_floor_rad_s : float        least sigma
    actuator_frequency_rad_s : float
    """

    rate_gain_per_s: np.ndarray
    disturbance_jerk_rad_s3: float
    noise_floor_rad_s: float
    actuator_frequency_rad_s: float


def observer_parameters(parameters: Mapping[str, float] | None, frame: Frame) -> ObserverParameters:
    """:data:`OBSERVER_DEFAULTS` overridden by ``parameters``.

    Raises
    ------
    DesignError
        An unknown name or a value that is not a finite number > 0.
    """
    values = dict(OBSERVER_DEFAULTS)
    for name, value in (parameters or {}).items():
        if name not in OBSERVER_DEFAULTS:
            raise DesignError(f"controller.parameters.{name}: not a parameter of observer")
        values[name] = float(value)
    if math.isnan(values["actuator_frequency_rad_s"]):
        values["actuator_frequency_rad_s"] = 1.0 / frame.motor_time_constant_s
    for name, value in values.items():
        if not math.isfinite(value) or value <= 0.0:
            raise DesignError(f"controller.parameters.{name}: expected a finite number > 0, found {value!r}")
    return ObserverParameters(
        rate_gain_per_s=np.array([values[f"rate_gain_{a}_per_s"] for a in _AXES]),
        disturbance_jerk_rad_s3=values["disturbance_jerk_rad_s3"],
        noise_floor_rad_s=math.radians(values["noise_floor_deg_s"]),
        actuator_frequency_rad_s=values["actuator_frequency_rad_s"],
    )


class ObserverFeedback:
    """The Kalman-observer rate law (module docstring); tau_d in N m.

    Parameters
    ----------
    design : Design
        ``period_s`` (dt) and ``B = dt J^-1`` (for :meth:`prediction_error`).
    frame : Frame
        The inertia ``J`` (kg m^2).
    parameters : ObserverParameters
    shape : tuple of int
        Leading member axes (``()`` for one vehicle).
    """

    name: ClassVar[str] = "observer"

    def __init__(self, design: Design, frame: Frame, parameters: ObserverParameters,
                 shape: tuple[int, ...] = ()) -> None:
        dt = float(design.period_s)
        full = (*shape, 3)
        self.parameters = parameters
        self._dt = dt
        self._B = design.B
        self._J = np.asarray(frame.inertia_kg_m2, dtype=float)
        self._J_inv = np.linalg.inv(self._J)
        self._kw = parameters.rate_gain_per_s.copy()
        self._act = actuator_coefficient(parameters.actuator_frequency_rad_s, dt)
        self._q_d = parameters.disturbance_jerk_rad_s3**2 * dt
        self._noise_weight = min(1.0, dt / NOISE_TIME_S)
        self._detect_time_s = max(DETECT_TIME_S, 4.0 * dt)
        self._detect_weight = dt / self._detect_time_s
        self._mean_innovation = np.zeros(full)
        self.detections = 0
        self._floor_var = parameters.noise_floor_rad_s**2
        self._full = full
        self._rate = np.zeros(full)  # w_hat
        self._dist = np.zeros(full)  # d_hat, rad/s^2
        self._p00 = np.zeros(full)
        self._p01 = np.zeros(full)
        self._p11 = np.zeros(full)
        self._noise_var = np.full(full, self._floor_var)
        self._noise_samples = 0
        self._y1 = np.zeros(full)  # y(k-1), y(k-2)
        self._y2 = np.zeros(full)
        self._history = 0
        self._actuator = np.zeros(full)  # tau_a, N m
        self._accel = np.zeros(full)  # b over the coming period, rad/s^2
        self._realised = np.zeros(full)
        self._work = np.zeros(full)
        self._r = np.zeros(full)
        self._e = np.zeros(full)
        self._x_now = np.zeros(full)
        self._x_prev = np.zeros(full)
        self._tau = np.zeros(full)
        self._tau_prev = np.zeros(full)
        self._fresh = True
        self._settled = True

    @property
    def desired(self) -> np.ndarray:
        """The rate command ``r(k)`` of the last step."""
        return self._r

    @property
    def error(self) -> np.ndarray:
        """``x(k) - r(k)`` of the last step."""
        return self._e

    @property
    def bandwidth_rad_s(self) -> np.ndarray:
        """The rate loop's bandwidth per axis (rad/s): Kw, (3,)."""
        return self._kw

    @property
    def disturbance(self) -> np.ndarray:
        """``d_hat(k)`` (rad/s^2), (..., 3); a view."""
        return self._dist

    @property
    def rate_estimate(self) -> np.ndarray:
        """``w_hat(k)`` (rad/s), (..., 3); a view."""
        return self._rate

    @property
    def noise_rad_s(self) -> np.ndarray:
        """The measured gyro noise sigma (rad/s), (..., 3)."""
        return np.sqrt(self._noise_var)

    def step(self, x: np.ndarray, r: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Filter ``x(k)`` and write ``tau_d(k) = J (Kw o (r - w_hat) - d_hat)`` (N m) into ``out``."""
        self.settle()
        x = np.asarray(x, dtype=float)
        self._measure_noise(x)
        if self._fresh:
            self._rate[...] = x
            self._fresh = False
        else:
            self._predict()
        self._update(x)
        np.subtract(r, self._rate, out=self._work)
        self._work *= self._kw
        self._work -= self._dist
        matvec(self._J, self._work, out)
        self._r[...] = r
        self._x_now[...] = x
        np.subtract(x, r, out=self._e)
        self._tau[...] = out
        self._realised[...] = out
        self._settled = False
        return out

    def _measure_noise(self, x: np.ndarray) -> None:
        if self._history >= 2:
            second = x - 2.0 * self._y1 + self._y2
            square = np.minimum(second * second, NOISE_CLIP_SIGMAS**2 * 6.0 * self._noise_var)
            self._noise_samples += 1
            w = max(self._noise_weight, 1.0 / self._noise_samples)
            self._noise_var += w * (np.maximum(square / 6.0, self._floor_var) - self._noise_var)
        self._history += 1
        self._y2[...] = self._y1
        self._y1[...] = x

    def _predict(self) -> None:
        dt = self._dt
        self._rate += dt * (self._accel + self._dist)
        # P <- F P F^T + Q with F = [[1, dt], [0, 1]], Q = diag(0, q_d)
        p00, p01, p11 = self._p00, self._p01, self._p11
        p00 += dt * (2.0 * p01 + dt * p11)
        p01 += dt * p11
        p11 += self._q_d

    def _update(self, y: np.ndarray) -> None:
        innovation = y - self._rate
        s = self._p00 + self._noise_var
        self._detect_change(innovation, s)
        s = self._p00 + self._noise_var
        k0, k1 = self._p00 / s, self._p01 / s
        self._rate += k0 * innovation
        self._dist += k1 * innovation
        p00, p01 = self._p00.copy(), self._p01.copy()
        self._p00 -= k0 * p00
        self._p01 -= k0 * p01
        self._p11 -= k1 * p01

    def _detect_change(self, innovation: np.ndarray, s: np.ndarray) -> None:
        """An abrupt change of the disturbance (a motor lost) biases the innovation: where its short mean leaves
        :data:`DETECT_SIGMAS` of what the model allows, the disturbance's variance is opened by the change it
        implies, ``(m / T_det)^2`` (a step of d grows the innovation by about ``d dt`` a period)."""
        beta = self._detect_weight
        mean = self._mean_innovation
        mean += beta * (innovation - mean)
        limit = DETECT_SIGMAS**2 * s * beta / (2.0 - beta)
        changed = mean * mean > limit
        if changed.any():
            implied = mean / self._detect_time_s
            self._p11 += np.where(changed, implied * implied, 0.0)
            mean[changed] = 0.0
            self.detections += int(changed.sum())

    def observe(self, unallocated_Nm: np.ndarray) -> None:
        """The moment realised at this step: ``tau_d - unallocated``."""
        np.subtract(self._tau, unallocated_Nm, out=self._realised)

    def settle(self) -> None:
        """Advance the actuator model by the realised moment; ``b`` is its mean over the coming period."""
        if self._settled:
            return
        before = self._actuator.copy()
        np.subtract(self._realised, self._actuator, out=self._work)
        self._work *= self._act
        self._actuator += self._work
        before += self._actuator
        before *= 0.5
        matvec(self._J_inv, before, self._accel)
        self._x_prev[...] = self._x_now
        self._tau_prev[...] = self._tau
        self._settled = True

    def prediction_error(self, out: np.ndarray) -> np.ndarray:
        """``x(k+1) - x(k) - B tau_d(k)``."""
        return plant_prediction_error(self._B, self._x_prev, self._x_now, self._tau_prev, out)

    def resync(self, x: np.ndarray) -> None:
        """After a gap: the estimate restarts at ``x`` with the disturbance and the noise estimate kept."""
        self.settle()
        self._rate[...] = x
        self._history = 0

    def reset(self) -> None:
        self._settled = True
        self._fresh = True
        self._history = 0
        self._noise_samples = 0
        self._noise_var[...] = self._floor_var
        self.detections = 0
        for array in (self._mean_innovation, self._rate, self._dist, self._p00, self._p01, self._p11, self._y1, self._y2, self._actuator,
                      self._accel, self._realised, self._r, self._e, self._x_now, self._x_prev, self._tau,
                      self._tau_prev):
            array[...] = 0.0
