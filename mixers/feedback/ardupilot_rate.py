"""ArduPilot's rate loop (``AC_PID``), as ArduCopter runs it at 400 Hz, in physical units.

Registered as ``ardupilot_rate`` (:mod:`mixers.feedback.registry`); its default allocator is ArduPilot's
matrix mixer (``ardupilot``, :mod:`mixers.allocation.ardupilot_matrix`). The SITL stub's ArduPilot
personality runs the same :class:`RatePid`.

:class:`RatePid` follows ``AC_PID::update_all`` (ArduPilot ``libraries/AC_PID/AC_PID.cpp``, a recent
version, commit not recorded; ``@00e79c1a`` has the same structure) for three axes at once::

    alpha(f) = dt / (dt + 1 / (2 pi f))        (1 for f = 0: no filter)
    target += alpha(FLTT) (r - target)
    error  += alpha(FLTE) ((target - x) - error)
    deriv  += alpha(FLTD) ((error - error_prev) / dt - deriv)      (derivative of the filtered error)
    I = clip(I + Ki error dt, -IMAX, IMAX)      only while not limited, or when it shrinks |I|
    out = Kp error + I + Kd deriv ;  ff = FF target      (normalised: 1 = full authority)

The first step after a reset takes the target and error unfiltered, the derivative 0. The ``limit``
flags are the mixer's from the previous step (``_motors.limit.roll`` etc.); SMAX (slew limiter),
PDMX and the D_FF term are off at their defaults and not modelled. Defaults:
``AC_AttitudeControl_Multi.h @0074fbc9`` (:data:`ARDUPILOT_RATE_DEFAULTS`).

Physical units (:class:`ArduPilotRateFeedback`): ``tau_d = tau_unit o (out + ff)``, ``tau_unit`` the moment
of one unit of mixer input about each axis, from the frame's normalised factor table
(:func:`mixers.allocation.ardupilot_matrix.ardupilot_torque_units`; hexa-X: ``1.5 L T_max`` roll,
``sqrt(3) L T_max`` pitch, ``3 KM T_max`` yaw with thrust linear in output, ``MOT_THST_EXPO`` 0). A saturation
flag is set for the next step where the allocation reports an unallocated moment on that axis
(:meth:`ArduPilotRateFeedback.observe`).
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
from .base import plant_prediction_error

__all__ = ["ARDUPILOT_RATE_DEFAULTS", "ArduPilotRateFeedback", "RateGains", "RatePid", "ardupilot_rate_gains"]

_AXES = ("RLL", "PIT", "YAW")
_KEYS = ("P", "I", "D", "FF", "IMAX", "FLTT", "FLTE", "FLTD")

#: ArduCopter 4.x defaults of the rate loop (AC_AttitudeControl_Multi.h @0074fbc9).
ARDUPILOT_RATE_DEFAULTS: Mapping[str, float] = MappingProxyType({
    "ATC_RAT_RLL_P": 0.135, "ATC_RAT_RLL_I": 0.135, "ATC_RAT_RLL_D": 0.0036, "ATC_RAT_RLL_FF": 0.0,
    "ATC_RAT_RLL_IMAX": 0.5, "ATC_RAT_RLL_FLTT": 20.0, "ATC_RAT_RLL_FLTE": 0.0, "ATC_RAT_RLL_FLTD": 20.0,
    "ATC_RAT_PIT_P": 0.135, "ATC_RAT_PIT_I": 0.135, "ATC_RAT_PIT_D": 0.0036, "ATC_RAT_PIT_FF": 0.0,
    "ATC_RAT_PIT_IMAX": 0.5, "ATC_RAT_PIT_FLTT": 20.0, "ATC_RAT_PIT_FLTE": 0.0, "ATC_RAT_PIT_FLTD": 20.0,
    "ATC_RAT_YAW_P": 0.18, "ATC_RAT_YAW_I": 0.018, "ATC_RAT_YAW_D": 0.0, "ATC_RAT_YAW_FF": 0.0,
    "ATC_RAT_YAW_IMAX": 0.5, "ATC_RAT_YAW_FLTT": 20.0, "ATC_RAT_YAW_FLTE": 2.5, "ATC_RAT_YAW_FLTD": 0.0,
})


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


def ardupilot_rate_gains(parameters: Mapping[str, float] | None = None, *,
                         where: str = "controller.parameters") -> tuple[RateGains, RateGains, RateGains]:
    """:data:`ARDUPILOT_RATE_DEFAULTS` overridden by ``parameters`` (ArduPilot names), per axis; ``where``
    names them in errors.

    Raises
    ------
    DesignError
        An unknown name, or a value that is not a finite number >= 0.
    """
    values = dict(ARDUPILOT_RATE_DEFAULTS)
    for name, value in (parameters or {}).items():
        if name not in ARDUPILOT_RATE_DEFAULTS:
            raise DesignError(f"{where}.{name}: not a parameter of ardupilot_rate")
        values[name] = float(value)
    for name, value in values.items():
        if not math.isfinite(value) or value < 0.0:
            raise DesignError(f"{where}.{name}: expected a finite number >= 0, found {value!r}")

    def axis(name: str) -> RateGains:
        value = {key: values[f"ATC_RAT_{name}_{key}"] for key in _KEYS}
        return RateGains(p=value["P"], i=value["I"], d=value["D"], ff=value["FF"], imax=value["IMAX"],
                         filt_t_hz=value["FLTT"], filt_e_hz=value["FLTE"], filt_d_hz=value["FLTD"])

    roll, pitch, yaw = (axis(name) for name in _AXES)
    return roll, pitch, yaw


class RatePid:
    """Three ``AC_PID`` rate controllers (roll, pitch, yaw).

    Parameters
    ----------
    gains : tuple of three RateGains
    shape : tuple of int
        Leading member axes (``()`` for one vehicle); the arrays are (..., 3).
    """

    def __init__(self, gains: tuple[RateGains, RateGains, RateGains], shape: tuple[int, ...] = ()) -> None:
        self.gains = gains
        self._kp = np.array([g.p for g in gains])
        self._ki = np.array([g.i for g in gains])
        self._kd = np.array([g.d for g in gains])
        self._kff = np.array([g.ff for g in gains])
        self._imax = np.array([g.imax for g in gains])
        self._shape = (*shape, 3)
        self._alphas_for: float | None = None
        self._alphas = np.ones((3, 3))
        self.target = np.zeros(self._shape)
        self.error = np.zeros(self._shape)
        self.derivative = np.zeros(self._shape)
        self.integrator = np.zeros(self._shape)
        self._reset = True
        self.p_term = np.zeros(self._shape)
        self.d_term = np.zeros(self._shape)

    def _filter_alphas(self, dt_s: float) -> np.ndarray:
        """(3, 3): the FLTT, FLTE, FLTD coefficients per axis for ``dt_s``, computed once per period."""
        if self._alphas_for != dt_s:
            self._alphas = np.array([[_lowpass_alpha(dt_s, getattr(g, name)) for g in self.gains]
                                     for name in ("filt_t_hz", "filt_e_hz", "filt_d_hz")])
            self._alphas_for = dt_s
        return self._alphas

    def update(self, target_rad_s: np.ndarray, measured_rad_s: np.ndarray, dt_s: float,
               limit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One step; returns (P + I + D, FF), each shape (..., 3), normalised.

        ``limit`` (bool, (..., 3)): the mixer saturated that axis last step (integrator held).
        """
        target = np.asarray(target_rad_s, dtype=float)
        measured = np.asarray(measured_rad_s, dtype=float)
        if self._reset:
            self._reset = False
            self.target = np.broadcast_to(target, self._shape).copy()
            self.error = self.target - measured
            self.derivative = np.zeros(self._shape)
        else:
            error_last = self.error.copy()
            alpha_t, alpha_e, alpha_d = self._filter_alphas(dt_s)
            self.target = self.target + alpha_t * (target - self.target)
            self.error = self.error + alpha_e * ((self.target - measured) - self.error)
            self.derivative = self.derivative + alpha_d * ((self.error - error_last) / dt_s - self.derivative)
        grows = ~limit | (self.integrator * self.error < 0.0)
        self.integrator = np.where(grows, self.integrator + self.error * self._ki * dt_s, self.integrator)
        self.integrator = np.clip(self.integrator, -self._imax, self._imax)
        self.p_term = self.error * self._kp
        self.d_term = self.derivative * self._kd
        return self.p_term + self.integrator + self.d_term, self.target * self._kff

    def reset(self) -> None:
        """Back to the first step: the next :meth:`update` takes target and error unfiltered, I = 0."""
        self._reset = True
        self.integrator = np.zeros(self._shape)

    def restart(self) -> None:
        """After a gap: the next step takes target and error unfiltered, the integrator kept."""
        self._reset = True


class ArduPilotRateFeedback:
    """``AC_PID`` on each axis (module docstring); tau_d in N m.

    Parameters
    ----------
    design : Design
        ``period_s`` (dt) and ``B = dt J^-1`` (for :meth:`prediction_error`).
    torque_units_Nm : (3,)
        N m per unit of mixer input (:func:`mixers.allocation.ardupilot_matrix.ardupilot_torque_units`).
    gains : tuple of three RateGains
    shape : tuple of int
        Leading member axes (``()`` for one vehicle).
    """

    name: ClassVar[str] = "ardupilot_rate"

    def __init__(self, design: Design, torque_units_Nm: np.ndarray, gains: tuple[RateGains, RateGains, RateGains],
                 shape: tuple[int, ...] = ()) -> None:
        units = np.asarray(torque_units_Nm, dtype=float)
        if units.shape != (3,) or not np.all(np.isfinite(units) & (units > 0.0)):
            raise DesignError(f"torque_units_Nm: expected 3 finite numbers > 0, found {units.tolist()}")
        self.pid = RatePid(gains, shape)
        self._units = units
        self._dt = float(design.period_s)
        self._B = design.B
        full = (*shape, 3)
        self._limit = np.zeros(full, dtype=bool)
        self._r = np.zeros(full)
        self._e = np.zeros(full)
        self._x_now = np.zeros(full)
        self._x_prev = np.zeros(full)
        self._tau = np.zeros(full)
        self._tau_prev = np.zeros(full)
        self._settled = True

    @property
    def desired(self) -> np.ndarray:
        """The setpoint ``r(k)`` of the last step (AC_PID filters it into :attr:`RatePid.target`)."""
        return self._r

    @property
    def error(self) -> np.ndarray:
        """``x(k) - r(k)`` of the last step."""
        return self._e

    @property
    def limit(self) -> np.ndarray:
        """The mixer's limit flags the next step's integrator uses, bool (..., 3); a view."""
        return self._limit

    def step(self, x: np.ndarray, r: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``tau_d(k) = tau_unit o (P + I + D + FF)`` (N m) into ``out``."""
        self.settle()
        rpy, ff = self.pid.update(r, x, self._dt, self._limit)
        np.add(rpy, ff, out=out)
        out *= self._units
        self._r[...] = r
        self._x_now[...] = x
        np.subtract(x, r, out=self._e)
        self._tau[...] = out
        self._settled = False
        return out

    def settle(self) -> None:
        """Keep ``x(k)`` and ``tau_d(k)`` for the prediction error. Idempotent."""
        if self._settled:
            return
        self._x_prev[...] = self._x_now
        self._tau_prev[...] = self._tau
        self._settled = True

    def observe(self, unallocated_Nm: np.ndarray) -> None:
        """``limit.roll/pitch/yaw`` for the next step: the axes with an unallocated moment."""
        np.not_equal(unallocated_Nm, 0.0, out=self._limit)

    def prediction_error(self, out: np.ndarray) -> np.ndarray:
        """``x(k+1) - x(k) - B tau_d(k)``."""
        return plant_prediction_error(self._B, self._x_prev, self._x_now, self._tau_prev, out)

    def resync(self, x: np.ndarray) -> None:
        """After a gap: AC_PID restarts its filters from the next sample; the integrator is kept."""
        self.settle()
        self.pid.restart()

    def reset(self) -> None:
        self._settled = True
        self.pid.reset()
        self._limit[...] = False
        for array in (self._r, self._e, self._x_now, self._x_prev, self._tau, self._tau_prev):
            array[...] = 0.0
