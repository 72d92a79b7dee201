"""PX4's stock rate loop while nothing disturbs the vehicle, INDI from the first disturbance on.

Registered as ``indi_on_demand`` (:mod:`mixers.feedback.registry`), the rigid body's default feedback
(:data:`mixers.scenario.RIGID_BODY_FEEDBACK`).

Why two laws
------------
With gyro noise and nothing to reject, a soft loop wins: at 1 deg/s of white noise in hover without a
fault, INDI (the stiff loop the adaptive allocation flies best behind) put 0.0182 rad/s RMS on the true rates
of the paper's hexacopter and PX4's stock gains 0.0044 (4.1 times; 2.7 on hex X at 400 Hz): INDI's measured
angular acceleration feeds the noise to the motors. After a motor fault or in turbulence the order reverses:
PX4's stock integrator is the slow loop, and the tilt it lets build is 2-14 times INDI's (docs/noise.md). No
gain of either law serves both (INDI at 2-5 Hz filters and Kw 6-13 still had 2-3.6 times PX4's quiet RMS).
So this law flies PX4's stock PID until a detector sees something to reject, then INDI, for good.

Law, per axis, every step k (``dt`` the period, ``B = dt J^-1``, ``tau_a`` INDI's actuator-model moment,
which both laws keep fed with the moment actually sent)::

    p(k) = x(k) - x(k-1) - B tau_a(k-1)     one-step prediction error: the unmodelled angular acceleration
                                            times dt, plus n(k) - n(k-1) of a gyro noise n
    f = LP_a(p),  s = LP_s(f)               AlphaFilters at DETECT_CUTOFF and DETECT_TRIM_CUTOFF: s is the
                                            slow part (a centre-of-gravity trim, which a PID's integrator holds)
    g = LP_a(x - r)                         the tracking error, filtered at DETECT_CUTOFF
    sigma^2 = mean of p^2 / 2               (running mean, then over DETECT_NOISE_TIME): white noise alone
                                            gives E p^2 = 2 sigma^2
    disturbed |= k dt >= DETECT_WARMUP and, on any axis,
                 |f - s| > kappa_d sigma a sqrt(2 / (2 - a))     (the std of LP_a of differenced white noise)
              or |g|     > kappa_e sigma sqrt(a / (2 - a))       (the std of LP_a of white noise)
    tau_d(k) = INDI(x, r) if disturbed else PX4(x, r)

with ``a`` the AlphaFilter coefficient at DETECT_CUTOFF (``kappa_d`` DETECT_SIGMAS, ``kappa_e``
DETECT_TRACK_SIGMAS). Differencing removes the noise's low frequencies, so ``f`` rises with a fault's or a
gust's unmodelled acceleration ``A`` (rad/s^2) and crosses after about ``kappa_d sigma / A`` seconds
whatever the cutoff; the tracking test catches what the prediction does not: a manoeuvre the soft loop
trails. Without noise (sigma = 0) any departure switches: INDI is then the better law everywhere.

Easing INDI once only noise is left (the quiet phase)
-----------------------------------------------------
INDI's noise is mostly its disturbance estimate: ``J wdot_f - tau_f`` with both filters at
STABILIZATION_INDI_FILT_CUTOFF (``f_c``, 20 Hz) passes the differentiated gyro noise to the motors. Once the fault
is rejected there is little left to estimate fast, so a second INDI with its synchronised filters at ``f_q`` =
QUIET_CUTOFF steps beside the first, on the same rates and told the same moments sent, and the law sends::

    tau_d = (1 - phi) tau_INDI(f_c) + phi tau_INDI(f_q)
    P     = mean of (f - s)^2 over QUIET_TIME (a running mean first)
    quiet = P < (QUIET_SIGMAS a sigma)^2 2 / (2 - a) and sigma >= QUIET_NOISE_FLOOR on every axis
                                                (white noise alone: P = (a sigma)^2 2 / (2 - a))
    phi  += dt / QUIET_RAMP        once quiet for QUIET_HOLD in a row
    phi  -= 4 dt / QUIET_RAMP      otherwise (phi kept within [0, 1])
    phi   = 0                      before the switch, at it, and whenever the tracking test fires (a manoeuvre)

Both INDIs take the same moments into their actuator models, so each stays synchronised and holds the trim in
its ``tau_f`` (both filters have unit gain at DC): the blend is an INDI whose disturbance estimate is the blend
of the two estimates, and moving ``phi`` moves the command by ``phi`` times the difference of two estimates of
the same disturbance, not by a jump of either law's state. ``P`` is the detector's own statistic averaged: it
reads quiet when the slow part of the prediction error is as small as white noise of the measured ``sigma``
makes it. In turbulence it never does and the law flies the stock INDI as before. Without noise ``sigma`` is the
model's own mismatch, which the statistic cannot tell from noise (the paper's hexacopter read quiet 23 s after
the fault and settled to 1.0e-5 rad/s instead of 5e-6): below QUIET_NOISE_FLOOR the law does not ease, so a
noise-free simulation flies exactly as without the phase. A manoeuvre trails the eased law's estimate, so the
tracking test hands it back to the stock INDI at once (noise-free square wave, before the floor: RMS 1.20 of
INDI's without that, 1.00 with it). With white gyro noise it eases a few seconds after the fault and the RMS
falls (docs/noise.md, "The quiet phase"). QUIET_CUTOFF 0 switches the phase off.

Guarantees: both laws step every period on the same rates until the switch (after it PX4's loop, whose moment
is never sent again, is no longer stepped), and INDI is told the moment sent
(:meth:`~mixers.feedback.indi.IndiFeedback.sent`), so its filters, actuator model and increments are those of a
vehicle it had flown: at the switch it continues from the realised moment, without a jump from its state. The
switch is one-way, so the command never chatters between the laws (a return to PX4's loop once the fault is
rejected flapped and cost tilt: docs/noise.md, "What was tried"). What is not guaranteed: how often noise
alone switches. The thresholds stand on white-noise statistics while the measured rates are filtered upstream;
measured (docs/noise.md): no switch without a disturbance on the three shipped hover scenarios at 0.5-2 deg/s,
seeds 1-10 (90 runs of 35 s), and a switch at once outdoors. A false switch costs what INDI costs.

Parameters: PX4's (:data:`~mixers.feedback.px4_rate.PX4_RATE_DEFAULTS`) and INDI's
(:data:`~mixers.feedback.indi.INDI_DEFAULTS`) under their autopilot names, the detector's
(:data:`DETECTOR_DEFAULTS`) and the quiet phase's (:data:`QUIET_DEFAULTS`). Works for one vehicle or a batch
(``shape`` leading axes, one switch and one ``phi`` per member).
"""

from __future__ import annotations

import dataclasses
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
from .indi import INDI_DEFAULTS, IndiFeedback, IndiParameters, indi_parameters
from .px4_rate import (
    PX4_RATE_DEFAULTS,
    Px4RateFeedback,
    Px4RateParameters,
    alpha_filter_coefficient,
    px4_rate_parameters,
)

__all__ = ["DETECTOR_DEFAULTS", "INDI_ON_DEMAND_DEFAULTS", "QUIET_DEFAULTS", "DetectorParameters",
           "IndiOnDemandFeedback", "QuietParameters", "check_indi_on_demand", "detector_parameters", "indi_on_demand",
           "quiet_parameters"]

#: The detector's parameters: cutoffs in Hz, thresholds in standard deviations, times in s. The filtered
#: differences of white noise are nearly white themselves (most of LP_a's output is ``a n(k)``), so each sample
#: is a fresh look: at 5 sigmas a Gaussian sample crosses once in 1.7 million, about 2.5 times an hour at
#: 400 Hz on three axes (measured on the rate plant at 1 deg/s: 0 of 12 20-s flights switched at 5, 2 of 12
#: at 4.5; tests/mixers/feedback/test_indi_on_demand.py).
DETECTOR_DEFAULTS: Mapping[str, float] = MappingProxyType({
    "DETECT_CUTOFF": 1.0,
    "DETECT_TRIM_CUTOFF": 0.1,
    "DETECT_SIGMAS": 5.0,
    "DETECT_TRACK_SIGMAS": 6.0,
    "DETECT_WARMUP": 0.05,
    "DETECT_NOISE_TIME": 3.0,
})

#: The quiet phase's parameters (module docstring): the eased INDI's synchronised-filter cutoff in Hz (0: no
#: quiet phase), the noise test in white-noise standard deviations, its averaging time, the hold and the time
#: to ease fully in s, and the least gyro noise (rad/s, 1 sigma per sample) it eases against: 5e-4 rad/s is
#: 0.03 deg/s, the quietest real gyro's floor with the motors off (0.03-0.25 deg/s, docs/environment.md), so a
#: noise-free simulation, whose sigma is the model's own mismatch, stays on the stock INDI. The form was chosen on
#: 48 hover cases (seeds 1-2, motors 1-2) with a 3 Hz cutoff; the cutoff then from 3, 2, 1.5, 1, 0.7 and 0.5 Hz on
#: 138 cases with white noise (every motor; the paper's hexacopter seeds 1-3, hex X and the quadrotor seeds 1-2,
#: the square wave seed 1): below 1.5 Hz the RMS fell little more and the tilt grew. Checked on the grid
#: (docs/noise.md, "The quiet phase").
QUIET_DEFAULTS: Mapping[str, float] = MappingProxyType({
    "QUIET_CUTOFF": 1.5,
    "QUIET_SIGMAS": 5.0,
    "QUIET_TIME": 2.0,
    "QUIET_HOLD": 1.0,
    "QUIET_RAMP": 4.0,
    "QUIET_NOISE_FLOOR": 5e-4,
})

#: Every parameter of the law, with its default.
INDI_ON_DEMAND_DEFAULTS: Mapping[str, float] = MappingProxyType(
    {**PX4_RATE_DEFAULTS, **INDI_DEFAULTS, **DETECTOR_DEFAULTS, **QUIET_DEFAULTS})

#: The quiet phase eases back this many times faster than it eases in: a new disturbance gets the stiff INDI.
_QUIET_RETURN_SPEEDUP = 4.0


def _checked_values(defaults: Mapping[str, float], parameters: Mapping[str, float] | None,
                    zero_allowed: tuple[str, ...]) -> dict[str, float]:
    """``defaults`` overridden by the same names in ``parameters``, each a finite number > 0 (>= 0 for the
    names in ``zero_allowed``).

    Raises
    ------
    DesignError
        A value that is not, named as ``controller.parameters.NAME``.
    """
    values = {name: float((parameters or {}).get(name, default)) for name, default in defaults.items()}
    for name, value in values.items():
        zero = name in zero_allowed
        if not (math.isfinite(value) and (value >= 0.0 if zero else value > 0.0)):
            raise DesignError(f"controller.parameters.{name}: expected a finite number "
                              f"{'>= 0' if zero else '> 0'}, found {value!r}")
    return values


@dataclass(frozen=True, kw_only=True, slots=True)
class DetectorParameters:
    """The disturbance detector's parameters (module docstring), SI.

    Attributes
    ----------
    cutoff_hz, trim_cutoff_hz : float   DETECT_CUTOFF, DETECT_TRIM_CUTOFF
    sigmas, track_sigmas : float        kappa_d, kappa_e
    warmup_s : float                    no switch before (the noise estimate's first samples)
    noise_time_s : float                the noise estimate's averaging time after its running mean
    """

    cutoff_hz: float
    trim_cutoff_hz: float
    sigmas: float
    track_sigmas: float
    warmup_s: float
    noise_time_s: float


def detector_parameters(parameters: Mapping[str, float] | None = None) -> DetectorParameters:
    """:data:`DETECTOR_DEFAULTS` overridden by the ``DETECT_*`` entries of ``parameters``, checked.

    Raises
    ------
    DesignError
        A value that is not a finite number > 0 (>= 0 for DETECT_WARMUP), or a trim cutoff not below the cutoff.
    """
    values = _checked_values(DETECTOR_DEFAULTS, parameters, zero_allowed=("DETECT_WARMUP",))
    if values["DETECT_TRIM_CUTOFF"] >= values["DETECT_CUTOFF"]:
        raise DesignError(f"controller.parameters.DETECT_TRIM_CUTOFF: expected below DETECT_CUTOFF "
                          f"({values['DETECT_CUTOFF']!r} Hz), found {values['DETECT_TRIM_CUTOFF']!r}")
    return DetectorParameters(cutoff_hz=values["DETECT_CUTOFF"], trim_cutoff_hz=values["DETECT_TRIM_CUTOFF"],
                              sigmas=values["DETECT_SIGMAS"], track_sigmas=values["DETECT_TRACK_SIGMAS"],
                              warmup_s=values["DETECT_WARMUP"], noise_time_s=values["DETECT_NOISE_TIME"])


@dataclass(frozen=True, kw_only=True, slots=True)
class QuietParameters:
    """The quiet phase's parameters (module docstring), SI.

    Attributes
    ----------
    cutoff_hz : float      QUIET_CUTOFF, ``f_q`` (0: no quiet phase)
    sigmas : float         QUIET_SIGMAS
    time_s : float         QUIET_TIME
    hold_s : float         QUIET_HOLD
    ramp_s : float         QUIET_RAMP
    noise_floor_rad_s : float  QUIET_NOISE_FLOOR
    """

    cutoff_hz: float
    sigmas: float
    time_s: float
    hold_s: float
    ramp_s: float
    noise_floor_rad_s: float


def quiet_parameters(parameters: Mapping[str, float] | None = None,
                     stiff_cutoff_hz: float = INDI_DEFAULTS["STABILIZATION_INDI_FILT_CUTOFF"]) -> QuietParameters:
    """:data:`QUIET_DEFAULTS` overridden by the ``QUIET_*`` entries of ``parameters``, checked.

    Raises
    ------
    DesignError
        A value that is not a finite number > 0 (>= 0 for QUIET_CUTOFF, QUIET_HOLD and QUIET_NOISE_FLOOR), or a
        quiet cutoff not below the stiff INDI's ``stiff_cutoff_hz``.
    """
    values = _checked_values(QUIET_DEFAULTS, parameters,
                             zero_allowed=("QUIET_CUTOFF", "QUIET_HOLD", "QUIET_NOISE_FLOOR"))
    if values["QUIET_CUTOFF"] >= stiff_cutoff_hz:
        raise DesignError(f"controller.parameters.QUIET_CUTOFF: expected below STABILIZATION_INDI_FILT_CUTOFF "
                          f"({stiff_cutoff_hz!r} Hz), found {values['QUIET_CUTOFF']!r}")
    return QuietParameters(cutoff_hz=values["QUIET_CUTOFF"], sigmas=values["QUIET_SIGMAS"],
                           time_s=values["QUIET_TIME"], hold_s=values["QUIET_HOLD"], ramp_s=values["QUIET_RAMP"],
                           noise_floor_rad_s=values["QUIET_NOISE_FLOOR"])


class IndiOnDemandFeedback:
    """PX4's rate loop until a disturbance, INDI after it (module docstring); tau_d in N m.

    Parameters
    ----------
    soft : Px4RateFeedback
    stiff : IndiFeedback
    quiet : IndiFeedback or None
        The eased INDI (its filters at QUIET_CUTOFF), ``None`` without a quiet phase; all built for ``design`` and
        ``shape``.
    design : Design
        ``period_s`` and ``B = dt J^-1``.
    detector : DetectorParameters
    easing : QuietParameters
    shape : tuple of int
        Leading member axes (``()`` for one vehicle).
    """

    name: ClassVar[str] = "indi_on_demand"

    def __init__(self, soft: Px4RateFeedback, stiff: IndiFeedback, quiet: IndiFeedback | None, design: Design,
                 detector: DetectorParameters, easing: QuietParameters, shape: tuple[int, ...] = ()) -> None:
        dt = float(design.period_s)
        full = (*shape, 3)
        self.soft, self.stiff, self.quiet, self.detector, self.easing = soft, stiff, quiet, detector, easing
        laws: tuple[Px4RateFeedback | IndiFeedback, ...] = (soft, stiff) if quiet is None else (soft, stiff, quiet)
        self._laws = laws
        # The laws that step: PX4's loop only until every member has switched (its moment is never sent after).
        self._stepping = self._laws
        self._B = design.B
        self._dt = dt
        a = alpha_filter_coefficient(dt, detector.cutoff_hz)
        self._a = a
        self._a_trim = alpha_filter_coefficient(dt, detector.trim_cutoff_hz)
        self._noise_weight = min(1.0, dt / detector.noise_time_s)
        self._warmup_steps = math.ceil(detector.warmup_s / dt - 1e-9)
        # thresholds per unit of sigma (module docstring)
        self._acceleration_per_sigma = detector.sigmas * a * math.sqrt(2.0 / (2.0 - a))
        self._tracking_per_sigma = detector.track_sigmas * math.sqrt(a / (2.0 - a))
        # quiet phase: (f - s)^2 is quiet below (QUIET_SIGMAS a sqrt(2 / (2 - a)) sigma)^2
        self._quiet_per_sigma_sq = (easing.sigmas * a) ** 2 * 2.0 / (2.0 - a)
        self._quiet_weight = min(1.0, dt / easing.time_s)
        self._hold_steps = math.ceil(easing.hold_s / dt - 1e-9)
        self._ease_in = dt / easing.ramp_s
        self._ease_out = _QUIET_RETURN_SPEEDUP * dt / easing.ramp_s
        self._slow_power = np.zeros(full)
        self._phi = np.zeros(shape)
        self._quiet_steps = np.zeros(shape, dtype=np.int64)
        self._quiet_out = np.zeros(full)
        self._prediction = np.zeros(full)
        self._fast = np.zeros(full)
        self._slow = np.zeros(full)
        self._tracking = np.zeros(full)
        self._noise_var = np.zeros(full)
        self._sigma = np.zeros(full)
        self._work = np.zeros(full)
        self._soft_out = np.zeros(full)
        self._disturbed = np.zeros(shape, dtype=bool)
        self._switch_step = np.full(shape, -1, dtype=np.int64)
        self._x_now = np.zeros(full)
        self._x_prev = np.zeros(full)
        self._tau = np.zeros(full)
        self._tau_prev = np.zeros(full)
        self._steps = 0
        self._settled = True

    @property
    def desired(self) -> np.ndarray:
        """The setpoint ``r(k)`` of the last step (both laws get the same; INDI steps every period)."""
        return self.stiff.desired

    @property
    def error(self) -> np.ndarray:
        """``x(k) - r(k)`` of the last step."""
        return self.stiff.error

    @property
    def bandwidth_rad_s(self) -> np.ndarray:
        """INDI's Kw (3,): the shaping lead is the stiff loop's, the one that tracks a manoeuvre."""
        return self.stiff.bandwidth_rad_s

    @property
    def disturbed(self) -> np.ndarray:
        """Whether INDI flies, bool of shape ``shape``; a view."""
        return self._disturbed

    @property
    def flying(self) -> str:
        """The law whose moment the last step sent: ``px4_rate``, or ``indi`` once every member has switched."""
        return self.stiff.name if np.all(self._disturbed) else self.soft.name

    @property
    def quiet_weight(self) -> np.ndarray:
        """``phi``, the eased INDI's share of the moment (module docstring), shape ``shape``; a view."""
        return self._phi

    @property
    def switch_time_s(self) -> np.ndarray:
        """When INDI took over (s from the first step; NaN while PX4's loop flies), shape ``shape``."""
        return np.where(self._switch_step >= 0, self._switch_step * self._dt, np.nan)

    def step(self, x: np.ndarray, r: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``tau_d(k)`` (N m) into ``out``: PX4's or, once disturbed, INDI's (eased by ``phi``)."""
        self.settle()
        if self._steps == 0:
            self._x_prev[...] = x
        self._detect(x, r)
        soft_flies = self._stepping[0] is self.soft
        if soft_flies:
            self.soft.step(x, r, self._soft_out)
        self.stiff.step(x, r, out)
        if self.quiet is not None:
            self.quiet.step(x, r, self._quiet_out)
            self._quiet_out -= out
            self._quiet_out *= self._phi[..., None]
            out += self._quiet_out
        if soft_flies:
            np.copyto(out, self._soft_out, where=~self._disturbed[..., None])
        self.stiff.sent(out)
        if self.quiet is not None:
            self.quiet.sent(out)
        self._x_now[...] = x
        self._tau[...] = out
        self._steps += 1
        self._settled = False
        return out

    def _detect(self, x: np.ndarray, r: np.ndarray) -> None:
        """The module docstring's test on step k, before either law steps (INDI's tau_a is still tau_a(k-1))."""
        p = plant_prediction_error(self._B, self._x_prev, x, self.stiff.actuator_moment, self._prediction)
        weight = max(self._noise_weight, 1.0 / (self._steps + 1))
        np.square(p, out=self._work)
        self._work *= 0.5
        self._work -= self._noise_var
        self._work *= weight
        self._noise_var += self._work
        self._fast += self._a * (p - self._fast)
        self._slow += self._a_trim * (self._fast - self._slow)
        self._tracking += self._a * (x - r - self._tracking)
        if self._steps < self._warmup_steps:
            return
        np.sqrt(self._noise_var, out=self._sigma)
        trailing = np.any(np.abs(self._tracking) > self._tracking_per_sigma * self._sigma, axis=-1)
        loud = np.abs(self._fast - self._slow) > self._acceleration_per_sigma * self._sigma
        switching = (np.any(loud, axis=-1) | trailing) & ~self._disturbed
        if np.any(switching):
            self._switch_step[switching] = self._steps
            self._disturbed |= switching
            if np.all(self._disturbed):
                self._stepping = self._laws[1:]
        if self.quiet is not None:
            self._ease(trailing | switching)

    def _ease(self, startled: np.ndarray) -> None:
        """The quiet phase's ``phi`` for this step (module docstring); ``startled``: the tracking test fired, or
        the law switched to INDI at this step."""
        np.subtract(self._fast, self._slow, out=self._work)
        np.square(self._work, out=self._work)
        self._work -= self._slow_power
        self._work *= max(self._quiet_weight, 1.0 / (self._steps - self._warmup_steps + 1))  # a running mean first
        self._slow_power += self._work
        np.square(self._sigma, out=self._work)
        self._work *= self._quiet_per_sigma_sq
        quiet = np.all((self._slow_power < self._work) & (self._sigma >= self.easing.noise_floor_rad_s), axis=-1)
        quiet &= ~startled
        self._quiet_steps += 1
        self._quiet_steps[~quiet] = 0
        self._phi += np.where(self._quiet_steps > self._hold_steps, self._ease_in, -self._ease_out)
        np.clip(self._phi, 0.0, 1.0, out=self._phi)
        self._phi[startled | ~self._disturbed] = 0.0

    def observe(self, unallocated_Nm: np.ndarray) -> None:
        for law in self._stepping:
            law.observe(unallocated_Nm)

    def settle(self) -> None:
        """Every law settles; keep ``x(k)`` and the moment sent for the prediction error. Idempotent."""
        if self._settled:
            return
        for law in self._stepping:
            law.settle()
        self._x_prev[...] = self._x_now
        self._tau_prev[...] = self._tau
        self._settled = True

    def prediction_error(self, out: np.ndarray) -> np.ndarray:
        """``x(k+1) - x(k) - B tau_d(k)`` of the moment sent."""
        return plant_prediction_error(self._B, self._x_prev, self._x_now, self._tau_prev, out)

    def resync(self, x: np.ndarray) -> None:
        """After a gap: both laws restart from ``x``; the detector's filters and the switch are kept."""
        self.settle()
        for law in self._stepping:
            law.resync(x)
        self._x_prev[...] = x
        self._x_now[...] = x

    def reset(self) -> None:
        self._settled = True
        self._steps = 0
        self._stepping = self._laws
        for law in self._laws:
            law.reset()
        for array in (self._prediction, self._fast, self._slow, self._tracking, self._noise_var, self._sigma,
                      self._soft_out, self._x_now, self._x_prev, self._tau, self._tau_prev, self._slow_power,
                      self._phi, self._quiet_out):
            array[...] = 0.0
        self._disturbed[...] = False
        self._switch_step[...] = -1
        self._quiet_steps[...] = 0


def check_indi_on_demand(parameters: Mapping[str, float], frame: Frame) -> tuple[
        Px4RateParameters, IndiParameters, DetectorParameters, QuietParameters]:
    """``parameters`` (any of :data:`INDI_ON_DEMAND_DEFAULTS`' names) split between PX4's loop, INDI, the
    detector and the quiet phase, each checked.

    Raises
    ------
    DesignError
        An unknown name or a value one of the three does not take.
    """
    unknown = sorted(set(parameters) - set(INDI_ON_DEMAND_DEFAULTS))
    if unknown:
        raise DesignError(f"controller.parameters.{unknown[0]}: not a parameter of indi_on_demand")
    px4 = {name: value for name, value in parameters.items() if name in PX4_RATE_DEFAULTS}
    indi = {name: value for name, value in parameters.items() if name in INDI_DEFAULTS}
    stiff = indi_parameters(indi, frame)
    return (px4_rate_parameters(px4), stiff, detector_parameters(parameters),
            quiet_parameters(parameters, stiff.filter_cutoff_hz))


def indi_on_demand(design: Design, frame: Frame, torque_units_Nm: np.ndarray, parameters: Mapping[str, float],
                   shape: tuple[int, ...] = ()) -> IndiOnDemandFeedback:
    """The law for ``frame`` with ``parameters`` (:func:`check_indi_on_demand`); ``torque_units_Nm`` PX4's
    normalisation (3,)."""
    px4, indi, detector, easing = check_indi_on_demand(parameters, frame)
    soft = Px4RateFeedback(design, torque_units_Nm, px4, shape)
    stiff = IndiFeedback(design, frame, indi, shape)
    quiet = None
    if easing.cutoff_hz > 0.0:
        quiet = IndiFeedback(design, frame, dataclasses.replace(indi, filter_cutoff_hz=easing.cutoff_hz), shape)
    return IndiOnDemandFeedback(soft, stiff, quiet, design, detector, easing, shape)
