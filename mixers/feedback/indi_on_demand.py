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

Guarantees: both laws step every period on the same rates, and INDI is told the moment sent
(:meth:`~mixers.feedback.indi.IndiFeedback.sent`), so its filters, actuator model and increments are those of a
vehicle it had flown: at the switch it continues from the realised moment, without a jump from its state. The
switch is one-way, so the command never chatters between the laws (a return to PX4's loop once the fault is
rejected flapped and cost tilt: docs/noise.md, "What was tried"). What is not guaranteed: how often noise
alone switches. The thresholds stand on white-noise statistics while the measured rates are filtered upstream;
measured (docs/noise.md): no switch without a disturbance on the three shipped hover scenarios at 0.5-2 deg/s,
seeds 1-10 (90 runs of 35 s), and a switch at once outdoors. A false switch costs what INDI costs.

Parameters: PX4's (:data:`~mixers.feedback.px4_rate.PX4_RATE_DEFAULTS`) and INDI's
(:data:`~mixers.feedback.indi.INDI_DEFAULTS`) under their autopilot names, and the detector's
(:data:`DETECTOR_DEFAULTS`). Works for one vehicle or a batch (``shape`` leading axes, one switch per member).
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
from .indi import INDI_DEFAULTS, IndiFeedback, IndiParameters, indi_parameters
from .px4_rate import (
    PX4_RATE_DEFAULTS,
    Px4RateFeedback,
    Px4RateParameters,
    alpha_filter_coefficient,
    px4_rate_parameters,
)

__all__ = ["DETECTOR_DEFAULTS", "INDI_ON_DEMAND_DEFAULTS", "DetectorParameters", "IndiOnDemandFeedback",
           "check_indi_on_demand", "detector_parameters", "indi_on_demand"]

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

#: Every parameter of the law, with its default.
INDI_ON_DEMAND_DEFAULTS: Mapping[str, float] = MappingProxyType(
    {**PX4_RATE_DEFAULTS, **INDI_DEFAULTS, **DETECTOR_DEFAULTS})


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
    values = {name: float((parameters or {}).get(name, default)) for name, default in DETECTOR_DEFAULTS.items()}
    for name, value in values.items():
        zero_allowed = name == "DETECT_WARMUP"
        if not (math.isfinite(value) and (value >= 0.0 if zero_allowed else value > 0.0)):
            raise DesignError(f"controller.parameters.{name}: expected a finite number "
                              f"{'>= 0' if zero_allowed else '> 0'}, found {value!r}")
    if values["DETECT_TRIM_CUTOFF"] >= values["DETECT_CUTOFF"]:
        raise DesignError(f"controller.parameters.DETECT_TRIM_CUTOFF: expected below DETECT_CUTOFF "
                          f"({values['DETECT_CUTOFF']!r} Hz), found {values['DETECT_TRIM_CUTOFF']!r}")
    return DetectorParameters(cutoff_hz=values["DETECT_CUTOFF"], trim_cutoff_hz=values["DETECT_TRIM_CUTOFF"],
                              sigmas=values["DETECT_SIGMAS"], track_sigmas=values["DETECT_TRACK_SIGMAS"],
                              warmup_s=values["DETECT_WARMUP"], noise_time_s=values["DETECT_NOISE_TIME"])


class IndiOnDemandFeedback:
    """PX4's rate loop until a disturbance, INDI after it (module docstring); tau_d in N m.

    Parameters
    ----------
    soft : Px4RateFeedback
    stiff : IndiFeedback
        Both built for ``design`` and ``shape``.
    design : Design
        ``period_s`` and ``B = dt J^-1``.
    detector : DetectorParameters
    shape : tuple of int
        Leading member axes (``()`` for one vehicle).
    """

    name: ClassVar[str] = "indi_on_demand"

    def __init__(self, soft: Px4RateFeedback, stiff: IndiFeedback, design: Design, detector: DetectorParameters,
                 shape: tuple[int, ...] = ()) -> None:
        dt = float(design.period_s)
        full = (*shape, 3)
        self.soft, self.stiff, self.detector = soft, stiff, detector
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
        """The setpoint ``r(k)`` of the last step (both laws get the same)."""
        return self.soft.desired

    @property
    def error(self) -> np.ndarray:
        """``x(k) - r(k)`` of the last step."""
        return self.soft.error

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
    def switch_time_s(self) -> np.ndarray:
        """When INDI took over (s from the first step; NaN while PX4's loop flies), shape ``shape``."""
        return np.where(self._switch_step >= 0, self._switch_step * self._dt, np.nan)

    def step(self, x: np.ndarray, r: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``tau_d(k)`` (N m) into ``out``: PX4's or, once disturbed, INDI's."""
        self.settle()
        if self._steps == 0:
            self._x_prev[...] = x
        self._detect(x, r)
        self.soft.step(x, r, self._soft_out)
        self.stiff.step(x, r, out)
        np.copyto(out, self._soft_out, where=~self._disturbed[..., None])
        self.stiff.sent(out)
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
        loud = np.abs(self._fast - self._slow) > self._acceleration_per_sigma * self._sigma
        loud |= np.abs(self._tracking) > self._tracking_per_sigma * self._sigma
        switching = np.any(loud, axis=-1) & ~self._disturbed
        if np.any(switching):
            self._switch_step[switching] = self._steps
            self._disturbed |= switching

    def observe(self, unallocated_Nm: np.ndarray) -> None:
        self.soft.observe(unallocated_Nm)
        self.stiff.observe(unallocated_Nm)

    def settle(self) -> None:
        """Both laws settle; keep ``x(k)`` and the moment sent for the prediction error. Idempotent."""
        if self._settled:
            return
        self.soft.settle()
        self.stiff.settle()
        self._x_prev[...] = self._x_now
        self._tau_prev[...] = self._tau
        self._settled = True

    def prediction_error(self, out: np.ndarray) -> np.ndarray:
        """``x(k+1) - x(k) - B tau_d(k)`` of the moment sent."""
        return plant_prediction_error(self._B, self._x_prev, self._x_now, self._tau_prev, out)

    def resync(self, x: np.ndarray) -> None:
        """After a gap: both laws restart from ``x``; the detector's filters and the switch are kept."""
        self.settle()
        self.soft.resync(x)
        self.stiff.resync(x)
        self._x_prev[...] = x
        self._x_now[...] = x

    def reset(self) -> None:
        self._settled = True
        self._steps = 0
        self.soft.reset()
        self.stiff.reset()
        for array in (self._prediction, self._fast, self._slow, self._tracking, self._noise_var, self._sigma,
                      self._soft_out, self._x_now, self._x_prev, self._tau, self._tau_prev):
            array[...] = 0.0
        self._disturbed[...] = False
        self._switch_step[...] = -1


def check_indi_on_demand(parameters: Mapping[str, float], frame: Frame) -> tuple[
        Px4RateParameters, IndiParameters, DetectorParameters]:
    """``parameters`` (any of :data:`INDI_ON_DEMAND_DEFAULTS`' names) split between PX4's loop, INDI and the
    detector, each checked.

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
    return px4_rate_parameters(px4), indi_parameters(indi, frame), detector_parameters(parameters)


def indi_on_demand(design: Design, frame: Frame, torque_units_Nm: np.ndarray, parameters: Mapping[str, float],
                   shape: tuple[int, ...] = ()) -> IndiOnDemandFeedback:
    """The law for ``frame`` with ``parameters`` (:func:`check_indi_on_demand`); ``torque_units_Nm`` PX4's
    normalisation (3,)."""
    px4, indi, detector = check_indi_on_demand(parameters, frame)
    soft = Px4RateFeedback(design, torque_units_Nm, px4, shape)
    stiff = IndiFeedback(design, frame, indi, shape)
    return IndiOnDemandFeedback(soft, stiff, design, detector, shape)
