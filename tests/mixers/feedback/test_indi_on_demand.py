"""indi_on_demand (mixers.feedback.indi_on_demand): PX4's stock loop to the bit until a disturbance, INDI after it.

The plant is the rate dynamics the law predicts with: the moment through the frame's first-order motor lag,
``m(k) = m(k-1) + a (tau(k) - m(k-1))``, then ``x(k+1) = x(k) + B (m(k) + J d)`` with a disturbance acceleration
``d``, and white gyro noise on the measured rate; hex X at 400 Hz.
"""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.allocation.px4_mixer import px4_mix
from mixers.errors import DesignError
from mixers.feedback.indi import IndiFeedback, actuator_coefficient, indi_parameters
from mixers.feedback.indi_on_demand import (
    DETECTOR_DEFAULTS,
    QUIET_DEFAULTS,
    detector_parameters,
    indi_on_demand,
    quiet_parameters,
)
from mixers.feedback.px4_rate import Px4RateFeedback, px4_rate_parameters

from ..conftest import rate_design

NOISE_RAD_S = math.radians(1.0)


def fly(frame, steps, *, noise_rad_s=NOISE_RAD_S, disturbance_rad_s2=None, command=None, shape=(), seed=0,
        parameters=None, phis=None, after_step=None):
    """The law in the loop; returns (law, moments (steps, ..., 3)); ``phis``: a list that gets each step's
    ``quiet_weight``; ``after_step(law)`` is called after each step's observe."""
    design = rate_design(frame)
    law = indi_on_demand(design, frame, px4_mix(frame).torque_units_Nm, parameters or {}, shape)
    rng = np.random.default_rng(seed)
    J = frame.inertia_kg_m2
    lag = actuator_coefficient(1.0 / frame.motor_time_constant_s, design.period_s)
    x, moment = np.zeros((*shape, 3)), np.zeros((*shape, 3))
    taus = np.empty((steps, *shape, 3))
    for k in range(steps):
        r = np.zeros(3) if command is None else command(k)
        tau = law.step(x + rng.normal(scale=noise_rad_s, size=x.shape), r, taus[k])
        law.observe(np.zeros_like(tau))
        if after_step is not None:
            after_step(law)
        if phis is not None:
            phis.append(law.quiet_weight.copy())
        d = np.zeros(3) if disturbance_rad_s2 is None else disturbance_rad_s2(k)
        moment += lag * (tau - moment)
        x = x + (design.B @ (moment + (J @ np.asarray(d).T).T)[..., None])[..., 0]
    return law, taus


def test_parameters_default_and_are_checked(hex_x):
    p = detector_parameters()
    assert (p.cutoff_hz, p.trim_cutoff_hz, p.sigmas, p.track_sigmas, p.warmup_s, p.noise_time_s) == tuple(
        DETECTOR_DEFAULTS.values()) == (1.0, 0.1, 5.0, 6.0, 0.05, 3.0)
    with pytest.raises(DesignError, match=r"^controller.parameters.DETECT_SIGMAS: expected a finite number > 0, "
                                          r"found 0.0$"):
        detector_parameters({"DETECT_SIGMAS": 0.0})
    with pytest.raises(DesignError, match="DETECT_TRIM_CUTOFF: expected below DETECT_CUTOFF"):
        detector_parameters({"DETECT_TRIM_CUTOFF": 2.0})
    with pytest.raises(DesignError, match="NOPE: not a parameter of indi_on_demand"):
        indi_on_demand(rate_design(hex_x), hex_x, px4_mix(hex_x).torque_units_Nm, {"NOPE": 1.0})
    law = indi_on_demand(rate_design(hex_x), hex_x, px4_mix(hex_x).torque_units_Nm,
                         {"MC_ROLLRATE_P": 0.3, "STABILIZATION_INDI_REF_RATE_P": 30.0})
    assert law.soft.parameters.p[0] == 0.3 and law.stiff.bandwidth_rad_s[0] == 30.0


def test_until_a_disturbance_it_is_px4s_stock_loop_to_the_bit(hex_x):
    """20 s of 1 deg/s noise at 400 Hz: no switch, and every moment is the one PX4's own law gives."""
    design = rate_design(hex_x)
    law, taus = fly(hex_x, 8000)
    assert not law.disturbed and math.isnan(float(law.switch_time_s))
    px4 = Px4RateFeedback(design, px4_mix(hex_x).torque_units_Nm, px4_rate_parameters())
    lag = actuator_coefficient(1.0 / hex_x.motor_time_constant_s, design.period_s)
    rng, x, moment, out = np.random.default_rng(0), np.zeros(3), np.zeros(3), np.empty(3)
    for k in range(8000):
        tau = px4.step(x + rng.normal(scale=NOISE_RAD_S, size=3), np.zeros(3), out)
        assert np.array_equal(tau, taus[k])
        px4.observe(np.zeros(3))
        moment += lag * (tau - moment)
        x = x + design.B @ moment


@pytest.mark.parametrize("acceleration_rad_s2", [1.0, 4.0])
def test_a_step_disturbance_switches_within_kappa_sigma_over_a(hex_x, acceleration_rad_s2):
    """A 1 or 4 rad/s^2 roll disturbance at 2 s: INDI takes over after about 5 sigma / A (87 or 22 ms;
    the bound allows 3 times that) and flies from then on."""
    start = 800
    law, _ = fly(hex_x, 1600, disturbance_rad_s2=lambda k: [acceleration_rad_s2 * (k >= start), 0.0, 0.0])
    delay_s = float(law.switch_time_s) - start * 0.0025
    print(f"switched {delay_s * 1e3:.1f} ms after the step")
    assert law.disturbed and 0.0 <= delay_s <= 3.0 * 5.0 * NOISE_RAD_S / acceleration_rad_s2


def test_without_noise_any_departure_switches(hex_x):
    law, _ = fly(hex_x, 400, noise_rad_s=0.0, disturbance_rad_s2=lambda k: [0.0, 1e-6 * (k >= 200), 0.0])
    assert law.disturbed and 0.5 < float(law.switch_time_s) <= 0.5050  # the step after the first departure


def test_a_manoeuvre_the_soft_loop_trails_switches(hex_x):
    """A 10 deg/s roll-rate step at 1 s: PX4's stock loop trails it and the tracking test hands over to INDI."""
    law, _ = fly(hex_x, 800, command=lambda k: np.array([math.radians(10.0) * (k >= 400), 0.0, 0.0]))
    assert law.disturbed and 1.0 <= float(law.switch_time_s) <= 1.05


def test_a_constant_trim_is_left_to_the_integrator(hex_x):
    """The slow part of the prediction error is not a disturbance: a constant 0.05 rad/s^2 from the start (a
    centre of gravity off) does not switch while PX4's integrator takes it."""
    law, _ = fly(hex_x, 8000, disturbance_rad_s2=lambda k: [0.05, 0.0, 0.0])
    assert not law.disturbed


def test_indi_continues_from_the_moments_sent(hex_x):
    """INDI's actuator model is fed PX4's moments while PX4 flies: its state is their first-order lag."""
    law, taus = fly(hex_x, 400)
    a = actuator_coefficient(indi_parameters({}, hex_x).actuator_frequency_rad_s, 0.0025)
    lag = np.zeros(3)
    for tau in taus:
        lag += a * (tau - lag)
    law.settle()
    assert_allclose(law.stiff.actuator_moment, lag, rtol=1e-12, atol=1e-15)
    assert isinstance(law.stiff, IndiFeedback)


def test_after_the_switch_px4s_loop_is_no_longer_stepped_and_nothing_it_holds_reaches_the_motors(hex_x):
    """A 2 rad/s^2 roll disturbance at 1 s switches. A flight whose PX4 loop is filled with NaN right after the
    switch sends the same moments to the bit, and its PX4 loop still holds the NaN at the end: it was not stepped
    again."""
    def disturbance(k):
        return [2.0 * (k >= 400), 0.0, 0.0]

    poisoned_at = []

    def poison(law):
        if law.disturbed and not poisoned_at:
            law.soft.step(np.full(3, np.nan), np.zeros(3), np.empty(3))
            poisoned_at.append(law)

    law, taus = fly(hex_x, 1200, disturbance_rad_s2=disturbance)
    poisoned, poisoned_taus = fly(hex_x, 1200, disturbance_rad_s2=disturbance, after_step=poison)
    assert law.disturbed and 1.0 < float(law.switch_time_s) < 1.1
    assert np.array_equal(poisoned_taus, taus)
    assert np.isnan(poisoned.soft.error).all() and np.isfinite(law.soft.error).all()


def test_members_of_a_batch_switch_on_their_own(hex_x):
    law, _ = fly(hex_x, 1200, shape=(2,), disturbance_rad_s2=lambda k: np.array(
        [[0.0, 0.0, 0.0], [2.0 * (k >= 600), 0.0, 0.0]]))
    assert law.disturbed.tolist() == [False, True]
    assert math.isnan(law.switch_time_s[0]) and 1.5 <= law.switch_time_s[1] <= 1.6


# The quiet phase: after a fault in white noise, INDI eases to its QUIET_CUTOFF filters.

FAULT_STEP = 800  # 2 s at 400 Hz
QUIET_OFF = {"QUIET_CUTOFF": 0.0}


def roll_fault(k):
    """A 4 rad/s^2 roll disturbance from 2 s: a motor's lost moment, which INDI's increments then hold."""
    return [4.0 * (k >= FAULT_STEP), 0.0, 0.0]


def test_quiet_parameters_default_and_are_checked(hex_x):
    p = quiet_parameters()
    assert (p.cutoff_hz, p.sigmas, p.time_s, p.hold_s, p.ramp_s, p.noise_floor_rad_s) == tuple(
        QUIET_DEFAULTS.values()) == (1.5, 5.0, 2.0, 1.0, 4.0, 5e-4)
    with pytest.raises(DesignError, match=r"^controller.parameters.QUIET_CUTOFF: expected below "
                                          r"STABILIZATION_INDI_FILT_CUTOFF \(20.0 Hz\), found 20.0$"):
        quiet_parameters({"QUIET_CUTOFF": 20.0})
    with pytest.raises(DesignError, match=r"^controller.parameters.QUIET_RAMP: expected a finite number > 0, "
                                          r"found 0.0$"):
        quiet_parameters({"QUIET_RAMP": 0.0})
    with pytest.raises(DesignError, match="QUIET_CUTOFF: expected below STABILIZATION_INDI_FILT_CUTOFF"):
        indi_on_demand(rate_design(hex_x), hex_x, px4_mix(hex_x).torque_units_Nm,
                       {"STABILIZATION_INDI_FILT_CUTOFF": 1.0})
    off = indi_on_demand(rate_design(hex_x), hex_x, px4_mix(hex_x).torque_units_Nm, QUIET_OFF)
    assert off.quiet is None and indi_on_demand(rate_design(hex_x), hex_x, px4_mix(hex_x).torque_units_Nm,
                                                {}).quiet.parameters.filter_cutoff_hz == 1.5


def test_after_a_fault_in_white_noise_it_eases_and_sends_less_noise(hex_x):
    """16 s at 1 deg/s with the fault at 2 s: the law eases fully (from about 10 s to 14 s), and over the last 2 s
    its moments carry less noise than the stock INDI's on the same draws, around the same trim."""
    law, taus = fly(hex_x, 6400, disturbance_rad_s2=roll_fault)
    stock, stock_taus = fly(hex_x, 6400, disturbance_rad_s2=roll_fault, parameters=QUIET_OFF)
    assert float(law.quiet_weight) == 1.0 and float(stock.quiet_weight) == 0.0
    last = slice(5600, None)
    noise, stock_noise = taus[last].std(axis=0), stock_taus[last].std(axis=0)
    print("moment std eased / stock", noise / stock_noise)
    assert np.all(noise < 0.6 * stock_noise)  # measured 0.52, 0.48, 0.31 (roll, pitch, yaw; 0.53, 0.48, 0.32 at 3 Hz)
    trim = hex_x.inertia_kg_m2[0, 0] * 4.0  # the moment that cancels the disturbance, N m
    assert_allclose(taus[last, 0].mean(), -trim, rtol=0.05)
    assert_allclose(stock_taus[last, 0].mean(), -trim, rtol=0.05)


def test_without_noise_it_never_eases(hex_x):
    """Noise-free, sigma is the model's own mismatch, below QUIET_NOISE_FLOOR: the stock INDI to the bit."""
    phis: list = []
    law, taus = fly(hex_x, 6400, noise_rad_s=0.0, disturbance_rad_s2=roll_fault, phis=phis)
    _, stock_taus = fly(hex_x, 6400, noise_rad_s=0.0, disturbance_rad_s2=roll_fault, parameters=QUIET_OFF)
    assert law.disturbed and max(phis) == 0.0 and np.array_equal(taus, stock_taus)


def test_until_phi_leaves_0_it_is_the_two_law_switch_to_the_bit(hex_x):
    law, taus = fly(hex_x, 1600, disturbance_rad_s2=roll_fault)
    _, stock_taus = fly(hex_x, 1600, disturbance_rad_s2=roll_fault, parameters=QUIET_OFF)
    assert law.disturbed and float(law.quiet_weight) == 0.0  # 2 s after the fault: still within the hold
    assert np.array_equal(taus, stock_taus)


def test_turbulence_keeps_the_stock_indi(hex_x):
    """A coloured disturbance (1 Hz, 2 rad/s^2 on roll and pitch) is something to estimate fast: phi stays 0."""
    phis: list = []
    law, _ = fly(hex_x, 4800, phis=phis, disturbance_rad_s2=lambda k: [
        2.0 * math.sin(2 * math.pi * k / 400), 2.0 * math.cos(2 * math.pi * k / 400), 0.0])
    assert law.disturbed and max(phis) == 0.0


def test_a_manoeuvre_hands_back_to_the_stock_indi_at_once(hex_x):
    """Eased after the fault, a 10 deg/s roll-rate step at 16 s: the tracking test sets phi to 0 within 10 ms, and
    it eases again once quiet."""
    step_at = 6400
    phis: list = []
    fly(hex_x, 12000, phis=phis, disturbance_rad_s2=roll_fault,
        command=lambda k: np.array([math.radians(10.0) * (k >= step_at), 0.0, 0.0]))
    phi = np.array(phis)
    assert phi[step_at - 1] == 1.0 and np.all(phi[step_at + 4:step_at + 400] == 0.0)
    print("phi at the end", phi[-1])
    assert phi[-1] > 0.0


def test_members_of_a_batch_ease_on_their_own(hex_x):
    """Member 0 has the fault, member 1 the fault and a 1 Hz gust: only member 0 eases."""
    def disturbance(k):
        gust = 2.0 * math.sin(2 * math.pi * k / 400)
        return np.array([roll_fault(k), [roll_fault(k)[0] + gust, gust, 0.0]])

    law, _ = fly(hex_x, 6400, shape=(2,), disturbance_rad_s2=disturbance)
    assert law.disturbed.tolist() == [True, True] and law.quiet_weight.tolist() == [1.0, 0.0]
