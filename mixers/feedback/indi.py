"""Incremental nonlinear dynamic inversion (INDI) of the body rates, in the "virtual" increment form.

Registered as ``indi`` (:mod:`mixers.feedback.registry`); its default allocator is the weighted
least-squares priority allocation Paparazzi flies it with (``wls``, :mod:`mixers.allocation.wls`).
Smeur, Chu, de Croon, "Adaptive incremental nonlinear dynamic inversion for attitude control of micro
air vehicles", JGCD 39(3):450-461, 2016 (doi:10.2514/1.G001490); Paparazzi's matrix implementation
``sw/airborne/firmwares/rotorcraft/stabilization/stabilization_indi.c`` (``@0001342e``, the structure of
``@8c6a19a3``) and ``stabilization_indi_simple.c @eef2792d``.

Paparazzi's form (actuator increments)
--------------------------------------
Each control period, with ``G`` the effectiveness (angular acceleration per actuator command)::

    w_f = BW2(w)                       (STABILIZATION_INDI_FILT_CUTOFF)
    wdot_f(k) = (w_f(k) - w_f(k-1)) / dt
    nu = Kw o (r - w)                  (STABILIZATION_INDI_REF_RATE_P/Q/R; w first-order filtered only
                                        where STABILIZATION_INDI_FILT_CUTOFF_P/Q/R is set)
    u(k) = u_f(k) + G^+ (nu - wdot_f(k))                  (or WLS for the increment)
    a(k) = a(k-1) + d (u(k) - a(k-1)),  d = 1 - exp(-w_act dt)   (STABILIZATION_INDI_ACT_FREQ, rad/s)
    u_f(k+1) = BW2(a(k))               (the same filter as the rate: synchronised)

This law ("virtual" form, fits :class:`mixers.feedback.base.FeedbackLaw`)
-----------------------------------------------------------------------
The law never sees actuators; it sees the moment the allocation realised, ``tau_d - unallocated``
(:meth:`IndiFeedback.observe`), and passes it through the same actuator model and filter::

    tau_a(k) = tau_a(k-1) + d (tau_d(k) - unallocated(k) - tau_a(k-1)),   tau_f(k+1) = BW2(tau_a(k))
    tau_d(k) = tau_f(k) + J (nu - wdot_f(k))

Claim: with a constant linear allocation ``u = [M; k^T]^+ [tau_d; T]`` (no saturation, so nothing is
unallocated), every filter starting from rest, the same filters on each actuator and on the moment, and
``G = [J^-1 M; k^T / m]``, both forms give the same ``u(k)`` at every step.

Proof. Write ``A = [M; k^T]`` (4 x l, full row rank), ``S = diag(J^-1, 1/m)`` so that ``G = S A``, and
``P = A^+ A`` (the projector onto the row space of ``A``). For a full-row-rank ``A`` and invertible ``S``,
``(S A)^+ = A^T S^T (S A A^T S^T)^-1 = A^+ S^-1``. (i) Paparazzi's ``u`` stays in the row space: ``u_f(0) = 0``;
if ``u_f(k)`` is in it, so is ``u(k) = u_f(k) + G^+ (.)`` (``G^+`` maps into the row space), and the actuator
model and BW2 are the same linear time-invariant filter on every actuator, so they act on vectors and keep
``a`` and ``u_f(k+1)`` in the row space. Hence ``P u_f = u_f`` always. (ii) The same filters commute with
the constant matrix ``A``, so unallocated = 0 gives ``tau_f(k) = M u_f(k)`` (and the thrust target ``T`` equals
Paparazzi's absolute thrust, ``k^T u_f + k^T du = T``). Then::

    u_ours(k) = A^+ [tau_f + J (nu - wdot_f); T] = A^+ A u_f + A^+ S^-1 [nu - wdot_f; T/m - k^T u_f / m]
              = u_f + G^+ [nu - wdot_f; v_thrust] = u_Paparazzi(k)

with ``v_thrust = (T - k^T u_f) / m`` Paparazzi's incremental thrust. By induction on k the two agree.
(With saturation both feed back what was realised: Paparazzi through ``a``, this law through
``tau_d - unallocated``.) ``tests/mixers/feedback/test_indi.py`` checks the identity numerically.

Units and what differs from Paparazzi
-------------------------------------
SI inside: ``J`` is the frame's inertia (kg m^2), so ``G^+`` never appears in the law: the allocator
inverts the moments. ``Kw`` in 1/s (gains on the rate error, 25/25/12 by default: the set of
the baselines survey, docs/reference.md section 8; Paparazzi airframes define their own, there is
no code default). The rotor-inertia term ``G2`` is not modelled (the plant has none). ``nu`` uses
the measured (already sensor-filtered) rate ``x``; the synchronisation filter starts at 0 as
Paparazzi's does, the optional first-order rate filter at the first rate. Works for one vehicle or a
batch (``shape`` leading axes).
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
from ..filters import Butterworth2LowPass
from ..geometry import Frame
from ..linalg import matvec
from .base import plant_prediction_error

__all__ = ["INDI_DEFAULTS", "IndiFeedback", "IndiParameters", "actuator_coefficient", "indi_parameters"]

_AXES = ("P", "Q", "R")

#: The law's parameters (Paparazzi's names, SI: 1/s, Hz, rad/s). ``STABILIZATION_INDI_ACT_FREQ`` NaN means
#: ``1 / motor_time_constant_s`` of the frame; ``STABILIZATION_INDI_FILT_CUTOFF_P/Q/R`` 0 means the rate
#: error uses the measured rate unfiltered (Paparazzi's default when they are not defined).
INDI_DEFAULTS: Mapping[str, float] = MappingProxyType({
    "STABILIZATION_INDI_REF_RATE_P": 25.0, "STABILIZATION_INDI_REF_RATE_Q": 25.0,
    "STABILIZATION_INDI_REF_RATE_R": 12.0,
    "STABILIZATION_INDI_FILT_CUTOFF": 20.0,
    "STABILIZATION_INDI_FILT_CUTOFF_P": 0.0, "STABILIZATION_INDI_FILT_CUTOFF_Q": 0.0,
    "STABILIZATION_INDI_FILT_CUTOFF_R": 0.0,
    "STABILIZATION_INDI_ACT_FREQ": math.nan,
})


@dataclass(frozen=True, kw_only=True, slots=True)
class IndiParameters:
    """INDI's parameters in SI.

    Attributes
    ----------
    rate_gain_per_s : (3,)          Kw, angular-acceleration reference per rad/s of rate error
    filter_cutoff_hz : float        the synchronised BW2 on rate and realised moment
    rate_filter_cutoff_hz : (3,)    first-order filter on the rate in ``nu`` (0: none)
    actuator_frequency_rad_s : float  first-order actuator model's corner frequency
    """

    rate_gain_per_s: np.ndarray
    filter_cutoff_hz: float
    rate_filter_cutoff_hz: np.ndarray
    actuator_frequency_rad_s: float


def indi_parameters(parameters: Mapping[str, float] | None, frame: Frame) -> IndiParameters:
    """:data:`INDI_DEFAULTS` overridden by ``parameters`` (Paparazzi names), the actuator model from ``frame``.

    Raises
    ------
    DesignError
        An unknown name or a value that is not a finite number (> 0 for gains, cutoff and frequency).
    """
    values = dict(INDI_DEFAULTS)
    for name, value in (parameters or {}).items():
        if name not in INDI_DEFAULTS:
            raise DesignError(f"controller.parameters.{name}: not a parameter of indi")
        values[name] = float(value)
    if math.isnan(values["STABILIZATION_INDI_ACT_FREQ"]):
        values["STABILIZATION_INDI_ACT_FREQ"] = 1.0 / frame.motor_time_constant_s
    for name, value in values.items():
        optional = name.startswith("STABILIZATION_INDI_FILT_CUTOFF_")
        if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not optional):
            raise DesignError(f"controller.parameters.{name}: expected a finite number "
                              f"{'>= 0' if optional else '> 0'}, found {value!r}")
    return IndiParameters(
        rate_gain_per_s=np.array([values[f"STABILIZATION_INDI_REF_RATE_{a}"] for a in _AXES]),
        filter_cutoff_hz=values["STABILIZATION_INDI_FILT_CUTOFF"],
        rate_filter_cutoff_hz=np.array([values[f"STABILIZATION_INDI_FILT_CUTOFF_{a}"] for a in _AXES]),
        actuator_frequency_rad_s=values["STABILIZATION_INDI_ACT_FREQ"],
    )


def actuator_coefficient(frequency_rad_s: float, dt_s: float) -> float:
    """Paparazzi's ``act_dyn_discrete = 1 - exp(-w_act dt)`` of the first-order actuator model.

    >>> round(actuator_coefficient(40.0, 0.0025), 6)  # 25 ms motor at 400 Hz
    0.095163
    """
    return -math.expm1(-frequency_rad_s * dt_s)


class IndiFeedback:
    """INDI in the virtual increment form (module docstring); tau_d in N m.

    Parameters
    ----------
    design : Design
        ``period_s`` (dt) and ``B = dt J^-1`` (for :meth:`prediction_error`).
    frame : Frame
        The inertia ``J`` (kg m^2).
    parameters : IndiParameters
    shape : tuple of int
        Leading member axes (``()`` for one vehicle).
    """

    name: ClassVar[str] = "indi"

    def __init__(self, design: Design, frame: Frame, parameters: IndiParameters,
                 shape: tuple[int, ...] = ()) -> None:
        dt = float(design.period_s)
        full = (*shape, 3)
        self.parameters = parameters
        self._dt = dt
        self._B = design.B
        self._J = np.asarray(frame.inertia_kg_m2, dtype=float)
        self._kw = parameters.rate_gain_per_s.copy()
        self._act = actuator_coefficient(parameters.actuator_frequency_rad_s, dt)
        self._rate_filter = Butterworth2LowPass(parameters.filter_cutoff_hz, dt, full)
        self._moment_filter = Butterworth2LowPass(parameters.filter_cutoff_hz, dt, full)
        # Paparazzi's FirstOrderLowPass (bilinear): y = (x + x_prev + (c - 1) y_prev) / (1 + c), c = 2 tau / dt
        cutoff = parameters.rate_filter_cutoff_hz
        self._fo_filtered = cutoff > 0.0
        self._fo_c = np.where(self._fo_filtered, 1.0 / (math.pi * np.where(self._fo_filtered, cutoff, 1.0) * dt), 0.0)
        self._fo_in = np.zeros(full)
        self._fo_out = np.zeros(full)
        self._actuator = np.zeros(full)  # tau_a: the realised moment through the actuator model, N m
        self._realised = np.zeros(full)
        self._nu = np.zeros(full)
        self._wdot = np.zeros(full)
        self._rate = np.zeros(full)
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
        """The rate loop's bandwidth per axis (rad/s): the reference-rate gain Kw, (3,)."""
        return self._kw

    @property
    def angular_acceleration(self) -> np.ndarray:
        """``wdot_f(k)`` (rad/s^2) of the last step, shape (..., 3); a view."""
        return self._wdot

    @property
    def actuator_moment(self) -> np.ndarray:
        """``tau_a`` (N m), the realised moment through the actuator model as of the last settle, shape (..., 3);
        a view."""
        return self._actuator

    @property
    def filtered_moment(self) -> np.ndarray:
        """``tau_f`` (N m) the next step starts from, shape (..., 3); a view."""
        self.settle()
        return self._moment_filter.output

    def step(self, x: np.ndarray, r: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``tau_d(k) = tau_f(k) + J (nu - wdot_f(k))`` (N m) into ``out``."""
        self.settle()
        if self._fresh:
            self._fo_in[...] = x
            self._fo_out[...] = x
            self._fresh = False
        rate_filter = self._rate_filter
        rate_filter.update(x)
        np.subtract(rate_filter.output, rate_filter.previous, out=self._wdot)
        self._wdot /= self._dt
        rate = self._rate
        if self._fo_filtered.any():
            np.add(x, self._fo_in, out=self._work)
            self._work += (self._fo_c - 1.0) * self._fo_out
            self._work /= 1.0 + self._fo_c
            self._fo_in[...] = x
            self._fo_out[...] = self._work
            np.copyto(rate, x)
            np.copyto(rate, self._work, where=self._fo_filtered)
        else:
            rate[...] = x
        np.subtract(r, rate, out=self._nu)
        self._nu *= self._kw
        np.subtract(self._nu, self._wdot, out=self._work)
        matvec(self._J, self._work, out)
        out += self._moment_filter.output
        self._r[...] = r
        self._x_now[...] = x
        np.subtract(x, r, out=self._e)
        self._tau[...] = out
        self._realised[...] = out  # everything given unless observe() says otherwise
        self._settled = False
        return out

    def sent(self, tau_Nm: np.ndarray) -> None:
        """The moment actually sent at this step, (..., 3) N m, when another law's flew instead of this one's (a
        supervisor, :mod:`mixers.feedback.indi_on_demand`): the actuator model and :meth:`observe` take it, so the
        increments continue from what the vehicle got. Called after :meth:`step`, before :meth:`observe`."""
        self._tau[...] = tau_Nm
        self._realised[...] = tau_Nm

    def observe(self, unallocated_Nm: np.ndarray) -> None:
        """The moment realised at this step: ``tau_d - unallocated``."""
        np.subtract(self._tau, unallocated_Nm, out=self._realised)

    def settle(self) -> None:
        """Propagate the realised moment through the actuator model and the filter; keep ``x(k)``, ``tau_d(k)``."""
        if self._settled:
            return
        np.subtract(self._realised, self._actuator, out=self._work)
        self._work *= self._act
        self._actuator += self._work
        self._moment_filter.update(self._actuator)
        self._x_prev[...] = self._x_now
        self._tau_prev[...] = self._tau
        self._settled = True

    def prediction_error(self, out: np.ndarray) -> np.ndarray:
        """``x(k+1) - x(k) - B tau_d(k)``."""
        return plant_prediction_error(self._B, self._x_prev, self._x_now, self._tau_prev, out)

    def resync(self, x: np.ndarray) -> None:
        """After a gap: the rate filters restart at ``x`` (no acceleration spike); the moment state is kept."""
        self.settle()
        self._rate_filter.reset(x)
        self._fo_in[...] = x
        self._fo_out[...] = x

    def reset(self) -> None:
        self._settled = True
        self._fresh = True
        self._rate_filter.reset(0.0)
        self._moment_filter.reset(0.0)
        for array in (self._fo_in, self._fo_out, self._actuator, self._realised, self._nu, self._wdot, self._r,
                      self._e, self._x_now, self._x_prev, self._tau, self._tau_prev):
            array[...] = 0.0
