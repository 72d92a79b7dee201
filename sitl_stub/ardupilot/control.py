"""ArduPilot's rate loop and matrix mixer, as the personality runs them at 400 Hz.

:class:`RatePid` follows ``AC_PID::update_all`` (three axes at once): the target and the error
are low-pass filtered (``FLTT``, ``FLTE``), the derivative of the error too (``FLTD``); the
integrator only grows while the mixer reports no limit on that axis or when the error shrinks
it, and is held within +-``IMAX``; the output ``P + I + D`` goes to ``motors:set_roll`` etc.,
``FF * target`` separately to ``set_roll_ff``. Outputs are normalised (1 = full authority).

:func:`mix` follows ``AP_MotorsMatrix::output_armed_stabilizing`` without battery/air
compensation (gain 1), without the thrust-boost / lost-motor branch
(``check_for_failed_motor``), with ``throttle_avg_max`` equal to the throttle input (there is
no altitude controller here) and ``throttle_thrust_max`` 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MixLimits", "RateGains", "RatePid", "mix"]


def _lowpass_alpha(dt_s: float, cutoff_hz: float) -> float:
    """``calc_lowpass_alpha_dt``: 1 (no filter) for a cutoff <= 0."""
    if cutoff_hz <= 0.0 or dt_s <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt_s / (dt_s + rc)


@dataclass(frozen=True, kw_only=True, slots=True)
class RateGains:
    """One axis of ``ATC_RAT_{RLL,PIT,YAW}_*`` (normalised output per rad/s; filters in Hz)."""

    p: float
    i: float
    d: float
    ff: float = 0.0
    imax: float = 0.5
    filt_t_hz: float = 20.0
    filt_e_hz: float = 0.0
    filt_d_hz: float = 20.0


@dataclass(slots=True)
class MixLimits:
    """``limit.roll/pitch/yaw/throttle_*`` flags the mixer sets; the PIDs read them next step."""

    rpy: np.ndarray  # bool, shape (3,)
    throttle_lower: bool = False
    throttle_upper: bool = False


class RatePid:
    """Three ``AC_PID`` rate controllers (roll, pitch, yaw).

    Parameters
    ----------
    gains : tuple of three RateGains
    """

    def __init__(self, gains: tuple[RateGains, RateGains, RateGains]) -> None:
        self.gains = gains
        self._kp = np.array([g.p for g in gains])
        self._ki = np.array([g.i for g in gains])
        self._kd = np.array([g.d for g in gains])
        self._kff = np.array([g.ff for g in gains])
        self._imax = np.array([g.imax for g in gains])
        self.target = np.zeros(3)
        self.error = np.zeros(3)
        self.derivative = np.zeros(3)
        self.integrator = np.zeros(3)
        self._reset = True
        self.p_term = np.zeros(3)
        self.d_term = np.zeros(3)

    def update(self, target_rad_s: np.ndarray, measured_rad_s: np.ndarray, dt_s: float,
               limit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One step; returns (P + I + D, FF), each shape (3,), normalised.

        ``limit`` (bool, (3,)): the mixer saturated that axis last step (integrator held).
        """
        target = np.asarray(target_rad_s, dtype=float)
        measured = np.asarray(measured_rad_s, dtype=float)
        if self._reset:
            self._reset = False
            self.target = target.copy()
            self.error = self.target - measured
            self.derivative = np.zeros(3)
        else:
            error_last = self.error.copy()
            alpha_t = np.array([_lowpass_alpha(dt_s, g.filt_t_hz) for g in self.gains])
            alpha_e = np.array([_lowpass_alpha(dt_s, g.filt_e_hz) for g in self.gains])
            alpha_d = np.array([_lowpass_alpha(dt_s, g.filt_d_hz) for g in self.gains])
            self.target = self.target + alpha_t * (target - self.target)
            self.error = self.error + alpha_e * ((self.target - measured) - self.error)
            self.derivative = self.derivative + alpha_d * ((self.error - error_last) / dt_s - self.derivative)
        grows = ~limit | (self.integrator * self.error < 0.0)
        self.integrator = np.where(grows, self.integrator + self.error * self._ki * dt_s, self.integrator)
        self.integrator = np.clip(self.integrator, -self._imax, self._imax)
        self.p_term = self.error * self._kp
        self.d_term = self.derivative * self._kd
        return self.p_term + self.integrator + self.d_term, self.target * self._kff


def mix(factors: np.ndarray, rpy: np.ndarray, throttle: float, *, yaw_headroom: float = 0.2,
        ) -> tuple[np.ndarray, MixLimits]:
    """Motor thrust outputs (0..1) for the rate controller's outputs, as ``output_armed_stabilizing``.

    Parameters
    ----------
    factors : ndarray, shape (l, 4)
        Factor table, columns roll, pitch, yaw, throttle.
    rpy : ndarray, shape (3,)
        Roll, pitch, yaw input (P+I+D plus FF), normalised.
    throttle : float
        Throttle input in 0..1.
    yaw_headroom : float
        ``MOT_YAW_HEADROOM`` / 1000 (default 200).

    Returns
    -------
    outputs : ndarray, shape (l,)
        Thrust outputs clipped to [0, 1] (as ``output_to_motors`` constrains them).
    limits : MixLimits
    """
    roll_f, pitch_f, yaw_f, throttle_f = factors[:, 0], factors[:, 1], factors[:, 2], factors[:, 3]
    roll, pitch, yaw = (float(v) for v in rpy)
    limits = MixLimits(rpy=np.zeros(3, dtype=bool))
    throttle_thrust = float(throttle)
    throttle_thrust_max = 1.0
    if throttle_thrust <= 0.0:
        throttle_thrust = 0.0
        limits.throttle_lower = True
    if throttle_thrust >= throttle_thrust_max:
        throttle_thrust = throttle_thrust_max
        limits.throttle_upper = True
    throttle_avg_max = throttle_thrust  # no altitude controller: the average may not exceed the input
    throttle_best_rpy = min(0.5, throttle_avg_max)

    rp = roll * roll_f + pitch * pitch_f
    yaw_allowed = 1.0
    for i in range(factors.shape[0]):
        if yaw_f[i] != 0.0:
            if yaw * yaw_f[i] > 0.0:
                room = max(1.0 - (throttle_best_rpy + rp[i]), 0.0)
            else:
                room = max(throttle_best_rpy + rp[i], 0.0)
            yaw_allowed = min(yaw_allowed, abs(room / yaw_f[i]))
    yaw_allowed = max(yaw_allowed, yaw_headroom)
    if abs(yaw) > yaw_allowed:
        yaw = min(max(yaw, -yaw_allowed), yaw_allowed)
        limits.rpy[2] = True

    rpy_out = rp + yaw * yaw_f
    rpy_low = min(1.0, float(rpy_out.min()))
    rpy_high = max(-1.0, float(rpy_out.max()))
    rpy_scale = 1.0
    if rpy_high - rpy_low > 1.0:
        rpy_scale = 1.0 / (rpy_high - rpy_low)
    if throttle_avg_max + rpy_low < 0.0:
        rpy_scale = min(rpy_scale, -throttle_avg_max / rpy_low)
    rpy_high *= rpy_scale
    rpy_low *= rpy_scale
    throttle_best_rpy = -rpy_low
    thr_adj = throttle_thrust - throttle_best_rpy
    if rpy_scale < 1.0:
        limits.rpy[:] = True
        if thr_adj > 0.0:
            limits.throttle_upper = True
        thr_adj = 0.0
    elif thr_adj < 0.0:
        thr_adj = 0.0
    elif thr_adj > 1.0 - (throttle_best_rpy + rpy_high):
        thr_adj = 1.0 - (throttle_best_rpy + rpy_high)
        limits.throttle_upper = True
    outputs = (throttle_best_rpy + thr_adj) * throttle_f + rpy_scale * rpy_out
    return np.clip(outputs, 0.0, 1.0), limits
