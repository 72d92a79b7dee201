"""PX4's multicopter rate controller, as it is, in physical units.

Registered as ``px4_rate`` (:mod:`mixers.feedback.registry`); its default allocator is PX4's own
(``px4``, :mod:`mixers.allocation.px4_mixer`). Sources: PX4-Autopilot
``src/lib/rate_control/rate_control.cpp @0155b3a8`` (the law and its integrator, the same at ``@c9ecd089``),
``src/modules/mc_rate_control/MulticopterRateControl.cpp @8ab295e8`` (``MC_*RATE_K``, the saturation flags
from ``control_allocator_status``; the yaw torque filter ``_output_lpf_yaw`` of later versions),
``mc_rate_control_params.yaml @e87d6afa`` (defaults), ``src/modules/sensors/vehicle_angular_velocity/
VehicleAngularVelocity.cpp @04ac07f0`` (angular acceleration) and ``src/lib/mathlib/math/filter/AlphaFilter.hpp``.

Law, per axis, with ``dt`` the control period (PX4 measures it; here it is the design's)::

    Kp, Ki, Kd = K P, K I, K D                      (MC_*RATE_K scales P, I, D; FF is not scaled)
    alpha(k) = alpha(k-1) + a_d ((x(k) - x(k-1)) / dt - alpha(k-1))   (a_d at IMU_DGYRO_CUTOFF)
    e = r - x
    tau_n = Kp e + I - Kd alpha + FF r              (the integral of the previous step)
    e~ = min(e, 0) if sat_pos else max(e, 0) if sat_neg else e
    f = max(0, 1 - (e~ / radians(400))^2)           (the "I-term factor")
    I = clip(I + f Ki e~ dt, -INT_LIM, INT_LIM)     (kept if not finite)
    tau_n[yaw] = LPF(tau_n[yaw], MC_YAW_TQ_CUTOFF)
    tau_d = tau_unit o tau_n                        (N m)

Every first-order filter is PX4's ``AlphaFilter``: ``y += alpha (u - y)`` with
``alpha = dt / (dt + 1 / (2 pi f_c))`` (1, a pass-through, for ``f_c = 0``), starting at 0.

- The rate ``x`` arrives filtered: PX4's gyro low-pass (``IMU_GYRO_CUTOFF``, a 40 Hz second-order
  Butterworth) runs in the sensors module upstream of the rate controller and belongs to the plant's
  sensor chain here, so this law does not filter ``x`` again. PX4 differentiates that filtered rate at the
  raw gyro rate before the 20 Hz ``IMU_DGYRO_CUTOFF`` low-pass; here it is differentiated at the control rate.
- PX4's torque is normalised: one unit about each axis is ``tau_unit`` N m, the moment its allocator's
  mix normalisation gives a unit of torque setpoint (:attr:`mixers.allocation.px4_mixer.Px4Mix.torque_units_Nm`;
  hexa-X: ``sqrt(6) L CT`` roll and pitch, ``6 KM CT`` yaw). ``INT_LIM`` bounds the integral in those units.
- Saturation flags: :meth:`Px4RateFeedback.observe` receives the allocation's unallocated moment, which
  PX4 publishes in ``control_allocator_status`` at most every 5 ms ("used for slower dynamics, i.e.
  anti-integrator windup", ``ControlAllocator.cpp @009c3002``); the law takes a status every
  ``ceil(5 ms / dt)`` steps, as the rate controller sees them. ``sat_pos[i]`` is ``unallocated_n[i] > FLT_EPSILON``
  and ``sat_neg[i]`` ``< -FLT_EPSILON``, both false when the torque counts as achieved
  (``||unallocated_n||^2 < 1e-6``).
- Not modelled: landed detection (the integral always runs), battery scaling (``MC_BAT_SCALE_EN`` 0).

Works for one vehicle (shape (n,)) or a batch (``shape`` leading axes).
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
from .base import plant_prediction_error

__all__ = ["PX4_RATE_DEFAULTS", "Px4RateFeedback", "Px4RateParameters", "alpha_filter_coefficient",
           "bandwidth_matched_parameters", "px4_rate_parameters"]

_AXES = ("ROLL", "PITCH", "YAW")
_INT_LIM = ("MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM")
#: rate_control.cpp: the I-term factor's rate-error scale, radians(400).
I_FACTOR_RATE_RAD_S = math.radians(400.0)
#: ControlAllocator.cpp: control_allocator_status is published at most this often.
STATUS_PERIOD_S = 0.005
_FLT_EPSILON = float(np.finfo(np.float32).eps)
_ACHIEVED = 1e-6  # torque_setpoint_achieved: squared norm of the normalised unallocated torque

#: PX4's parameters of this law and their defaults (mc_rate_control_params.yaml @e87d6afa,
#: imu_gyro_parameters.yaml @921345ae for IMU_DGYRO_CUTOFF).
PX4_RATE_DEFAULTS: Mapping[str, float] = MappingProxyType({
    "MC_ROLLRATE_P": 0.15, "MC_ROLLRATE_I": 0.2, "MC_ROLLRATE_D": 0.003, "MC_ROLLRATE_FF": 0.0,
    "MC_ROLLRATE_K": 1.0, "MC_RR_INT_LIM": 0.3,
    "MC_PITCHRATE_P": 0.15, "MC_PITCHRATE_I": 0.2, "MC_PITCHRATE_D": 0.003, "MC_PITCHRATE_FF": 0.0,
    "MC_PITCHRATE_K": 1.0, "MC_PR_INT_LIM": 0.3,
    "MC_YAWRATE_P": 0.2, "MC_YAWRATE_I": 0.1, "MC_YAWRATE_D": 0.0, "MC_YAWRATE_FF": 0.0,
    "MC_YAWRATE_K": 1.0, "MC_YR_INT_LIM": 0.3,
    "MC_YAW_TQ_CUTOFF": 2.0,
    "IMU_DGYRO_CUTOFF": 20.0,
})


@dataclass(frozen=True, kw_only=True, slots=True)
class Px4RateParameters:
    """The law's parameters in SI, per axis (roll, pitch, yaw); torques in PX4's normalised units.

    Attributes
    ----------
    p, i, d, ff, k : (3,)     MC_*RATE_P (per rad/s), _I (per rad), _D (per rad/s^2), _FF, _K
    integrator_limit : (3,)   MC_RR/PR/YR_INT_LIM
    yaw_torque_cutoff_hz : float   MC_YAW_TQ_CUTOFF (0: no filter)
    dgyro_cutoff_hz : float        IMU_DGYRO_CUTOFF (0: no filter)
    """

    p: np.ndarray
    i: np.ndarray
    d: np.ndarray
    ff: np.ndarray
    k: np.ndarray
    integrator_limit: np.ndarray
    yaw_torque_cutoff_hz: float
    dgyro_cutoff_hz: float


def px4_rate_parameters(parameters: Mapping[str, float] | None = None) -> Px4RateParameters:
    """:data:`PX4_RATE_DEFAULTS` overridden by ``parameters`` (PX4 names), checked.

    Raises
    ------
    DesignError
        An unknown name, a non-finite value, or a negative gain, limit or cutoff.
    """
    values = dict(PX4_RATE_DEFAULTS)
    for name, value in (parameters or {}).items():
        if name not in PX4_RATE_DEFAULTS:
            raise DesignError(f"controller.parameters.{name}: not a parameter of px4_rate")
        values[name] = float(value)
    for name, value in values.items():
        if not math.isfinite(value) or value < 0.0:
            raise DesignError(f"controller.parameters.{name}: expected a finite number >= 0, found {value!r}")

    def axes(suffix: str) -> np.ndarray:
        return np.array([values[f"MC_{axis}RATE_{suffix}"] for axis in _AXES])

    return Px4RateParameters(p=axes("P"), i=axes("I"), d=axes("D"), ff=axes("FF"), k=axes("K"),
                             integrator_limit=np.array([values[name] for name in _INT_LIM]),
                             yaw_torque_cutoff_hz=values["MC_YAW_TQ_CUTOFF"],
                             dgyro_cutoff_hz=values["IMU_DGYRO_CUTOFF"])


def alpha_filter_coefficient(dt_s: float, cutoff_hz: float) -> float:
    """``AlphaFilter``'s ``alpha = dt / (dt + 1 / (2 pi f_c))``; 1 (no filtering) for ``f_c <= 0``.

    >>> round(alpha_filter_coefficient(0.0025, 20.0), 6)  # IMU_DGYRO_CUTOFF at 400 Hz
    0.239057
    """
    if cutoff_hz <= 0.0:
        return 1.0
    return dt_s / (dt_s + 1.0 / (2.0 * math.pi * cutoff_hz))


def bandwidth_matched_parameters(frame: Frame, torque_units_Nm: np.ndarray,
                                 omega_m_rad_s: float | np.ndarray) -> dict[str, float]:
    """PX4 gains whose rate loop has the bandwidth ``omega_m`` of a reference model (docs/baselines.md, B1b).

    ``tau_unit Kp / J = omega_m`` (the P loop's crossover on the rigid body ``J w' = tau``),
    ``Ki = Kp omega_m / 8`` (a design choice, not a PX4 value), D, FF, K, INT_LIM and the filters stock.

    Parameters
    ----------
    frame : Frame
        Its inertia diagonal ``J`` (kg m^2).
    torque_units_Nm : (3,)
        N m per normalised torque unit (:attr:`mixers.allocation.px4_mixer.Px4Mix.torque_units_Nm`).
    omega_m_rad_s : float or (3,)
        Bandwidth per axis (rad/s), e.g. the modulus of the reference model's eigenvalues.

    Returns
    -------
    dict
        ``MC_ROLLRATE_P``, ``MC_ROLLRATE_I``, ... for ``controller.parameters``.
    """
    omega = np.broadcast_to(np.asarray(omega_m_rad_s, dtype=float), (3,))
    if not np.all(np.isfinite(omega) & (omega > 0.0)):
        raise DesignError(f"omega_m_rad_s: expected finite numbers > 0, found {omega.tolist()}")
    kp = omega * np.diag(frame.inertia_kg_m2) / np.asarray(torque_units_Nm, dtype=float)
    ki = kp * omega / 8.0
    out: dict[str, float] = {}
    for axis, p, i in zip(_AXES, kp.tolist(), ki.tolist(), strict=True):
        out[f"MC_{axis}RATE_P"] = p
        out[f"MC_{axis}RATE_I"] = i
    return out


class Px4RateFeedback:
    """PX4's rate controller (module docstring); tau_d in N m.

    Parameters
    ----------
    design : Design
        ``period_s`` (dt) and ``B = dt J^-1`` (for :meth:`prediction_error`).
    torque_units_Nm : (3,)
        N m per normalised torque unit about roll, pitch, yaw.
    parameters : Px4RateParameters
    shape : tuple of int
        Leading member axes (``()`` for one vehicle).
    """

    name: ClassVar[str] = "px4_rate"

    def __init__(self, design: Design, torque_units_Nm: np.ndarray, parameters: Px4RateParameters,
                 shape: tuple[int, ...] = ()) -> None:
        units = np.asarray(torque_units_Nm, dtype=float)
        if units.shape != (3,) or not np.all(np.isfinite(units) & (units > 0.0)):
            raise DesignError(f"torque_units_Nm: expected 3 finite numbers > 0, found {units.tolist()}")
        dt = float(design.period_s)
        self.parameters = parameters
        self._B = design.B
        self._dt = dt
        self._units = units
        self._kp = parameters.k * parameters.p
        self._ki_dt = parameters.k * parameters.i * dt
        self._kd = parameters.k * parameters.d
        self._ff = parameters.ff.copy()
        self._limit = parameters.integrator_limit.copy()
        self._a_dgyro = alpha_filter_coefficient(dt, parameters.dgyro_cutoff_hz)
        self._a_yaw = alpha_filter_coefficient(dt, parameters.yaw_torque_cutoff_hz)
        self._status_every = max(1, math.ceil(STATUS_PERIOD_S / dt - 1e-9))
        full = (*shape, 3)
        self._integral = np.zeros(full)
        self._alpha = np.zeros(full)  # filtered angular acceleration, rad/s^2
        self._x_last = np.zeros(full)  # rate of the last step, for the derivative and the prediction error
        self._x_prev = np.zeros(full)  # x(k-1) for prediction_error
        self._tau_prev = np.zeros(full)
        self._tau = np.zeros(full)
        self._yaw = np.zeros(shape)  # yaw torque low-pass state (normalised)
        self._sat_pos = np.zeros(full, dtype=bool)
        self._sat_neg = np.zeros(full, dtype=bool)
        self._r = np.zeros(full)
        self._e = np.zeros(full)  # x - r, the protocol's error
        self._work = np.zeros(full)
        self._term = np.zeros(full)
        self._status_count = 0
        self._fresh = True  # no x(k-1) yet: the derivative starts at 0
        self._settled = True

    @property
    def desired(self) -> np.ndarray:
        """The setpoint ``r(k)`` of the last step."""
        return self._r

    @property
    def error(self) -> np.ndarray:
        """``x(k) - r(k)`` of the last step."""
        return self._e

    @property
    def integral(self) -> np.ndarray:
        """PX4's ``_rate_int`` (normalised torque), shape (..., 3); a view."""
        return self._integral

    @property
    def saturation(self) -> tuple[np.ndarray, np.ndarray]:
        """The flags the integrator uses now: (positive, negative), bool (..., 3); views."""
        return self._sat_pos, self._sat_neg

    def step(self, x: np.ndarray, r: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``tau_d(k)`` (N m) into ``out`` for the filtered rate ``x`` and setpoint ``r`` (rad/s)."""
        self.settle()
        if self._fresh:
            self._x_last[...] = x
            self._fresh = False
        # angular acceleration: differentiate the filtered rate, AlphaFilter at IMU_DGYRO_CUTOFF
        np.subtract(x, self._x_last, out=self._work)
        self._work /= self._dt
        self._work -= self._alpha
        self._work *= self._a_dgyro
        self._alpha += self._work
        self._x_last[...] = x
        self._r[...] = r
        np.subtract(x, r, out=self._e)
        rate_error = self._work
        np.subtract(r, x, out=rate_error)
        tau = self._tau
        np.multiply(self._kp, rate_error, out=tau)
        tau += self._integral
        tau -= np.multiply(self._kd, self._alpha, out=self._term)
        tau += np.multiply(self._ff, r, out=self._term)
        self._update_integral(rate_error)
        yaw = tau[..., 2]
        self._yaw += self._a_yaw * (yaw - self._yaw)
        yaw[...] = self._yaw
        np.multiply(tau, self._units, out=out)
        tau[...] = out  # kept in N m for the prediction error
        self._settled = False
        return out

    def _update_integral(self, rate_error: np.ndarray) -> None:
        """``updateIntegral``: saturation-clamped error, I-term factor, first-order step, limit."""
        e = rate_error  # modified in place, as PX4 does (the torque is already computed)
        np.minimum(e, 0.0, out=e, where=self._sat_pos)
        np.maximum(e, 0.0, out=e, where=self._sat_neg)
        factor = np.square(e / I_FACTOR_RATE_RAD_S)
        np.subtract(1.0, factor, out=factor)
        np.maximum(factor, 0.0, out=factor)
        candidate = self._integral + factor * self._ki_dt * e
        finite = np.isfinite(candidate)
        np.clip(candidate, -self._limit, self._limit, out=candidate)
        np.copyto(self._integral, candidate, where=finite)

    def settle(self) -> None:
        """Keep ``x(k)`` and ``tau_d(k)`` for the prediction error. Idempotent."""
        if self._settled:
            return
        self._x_prev[...] = self._x_last
        self._tau_prev[...] = self._tau
        self._settled = True

    def observe(self, unallocated_Nm: np.ndarray) -> None:
        """A ``control_allocator_status`` every ``ceil(5 ms / dt)`` steps: the saturation flags."""
        due = self._status_count == 0
        self._status_count = (self._status_count + 1) % self._status_every
        if not due:
            return
        normalised = np.divide(unallocated_Nm, self._units, out=self._term)
        missed = np.einsum("...i,...i->...", normalised, normalised) >= _ACHIEVED
        np.logical_and(normalised > _FLT_EPSILON, missed[..., None], out=self._sat_pos)
        np.logical_and(normalised < -_FLT_EPSILON, missed[..., None], out=self._sat_neg)

    def prediction_error(self, out: np.ndarray) -> np.ndarray:
        """``x(k+1) - x(k) - B tau_d(k)``."""
        return plant_prediction_error(self._B, self._x_prev, self._x_last, self._tau_prev, out)

    def resync(self, x: np.ndarray) -> None:
        """After a gap: differentiate from ``x`` (no derivative kick); integral and filters kept."""
        self.settle()
        self._x_last[...] = x
        self._fresh = False

    def reset(self) -> None:
        self._settled = True
        self._fresh = True
        self._status_count = 0
        for array in (self._integral, self._alpha, self._x_last, self._x_prev, self._tau_prev, self._tau, self._yaw,
                      self._r, self._e):
            array[...] = 0.0
        self._sat_pos[...] = False
        self._sat_neg[...] = False
