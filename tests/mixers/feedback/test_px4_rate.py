"""PX4's rate controller (mixers.feedback.px4_rate): one step by hand, the I-term factor, anti-windup, filters.

Tolerances of 1e-12 to 1e-15 on hand-derived values allow rounding only: the same operations in another
order (measured at most 2.6e-15 relative).
"""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.errors import DesignError
from mixers.feedback.px4_rate import (
    PX4_RATE_DEFAULTS,
    Px4RateFeedback,
    alpha_filter_coefficient,
    bandwidth_matched_parameters,
    px4_rate_parameters,
)

from ..conftest import rate_design

DT = 0.0025
UNITS = np.array([2.0, 3.0, 0.5])  # N m per normalised unit, chosen to tell the axes apart


def law(frame, shape=(), **overrides):
    return Px4RateFeedback(rate_design(frame), UNITS, px4_rate_parameters(overrides), shape)


def test_defaults_are_pxs_and_unknown_names_are_refused():
    p = px4_rate_parameters()
    assert_allclose(p.p, [0.15, 0.15, 0.2]) and assert_allclose(p.i, [0.2, 0.2, 0.1])
    assert_allclose(p.d, [0.003, 0.003, 0.0]) and assert_allclose(p.integrator_limit, 0.3)
    assert (p.yaw_torque_cutoff_hz, p.dgyro_cutoff_hz) == (2.0, 20.0)
    assert len(PX4_RATE_DEFAULTS) == 20
    with pytest.raises(DesignError, match="MC_ROLLRATE_Q: not a parameter of px4_rate"):
        px4_rate_parameters({"MC_ROLLRATE_Q": 1.0})
    with pytest.raises(DesignError, match=r"MC_YAWRATE_P: expected a finite number >= 0, found -1\.0"):
        px4_rate_parameters({"MC_YAWRATE_P": -1.0})


def test_filter_coefficients():
    # AlphaFilter: dt / (dt + 1 / (2 pi f)); IMU_DGYRO_CUTOFF 20 Hz at 400 Hz: 0.0025 / (0.0025 + 0.0079577)
    assert alpha_filter_coefficient(DT, 20.0) == pytest.approx(0.0025 / (0.0025 + 1 / (40 * math.pi)), rel=1e-15)
    assert alpha_filter_coefficient(DT, 20.0) == pytest.approx(0.239057, abs=5e-7)
    assert alpha_filter_coefficient(DT, 2.0) == pytest.approx(0.030459, abs=5e-7)  # MC_YAW_TQ_CUTOFF
    assert alpha_filter_coefficient(DT, 0.0) == 1.0  # 0 disables the filter


def test_two_steps_by_hand_with_every_term(hex_x):
    # K = 1.5 on roll scales P, I, D but not FF (MulticopterRateControl::parameters_updated)
    feedback = law(hex_x, MC_ROLLRATE_K=1.5, MC_ROLLRATE_FF=0.1)
    a_d, a_y = alpha_filter_coefficient(DT, 20.0), alpha_filter_coefficient(DT, 2.0)
    kp, ki, kd = np.array([1.5 * 0.15, 0.15, 0.2]), np.array([1.5 * 0.2, 0.2, 0.1]), np.array([1.5 * 0.003, 0.003, 0])
    ff = np.array([0.1, 0.0, 0.0])
    x0, x1, r = np.array([0.1, -0.2, 0.05]), np.array([0.12, -0.2, 0.05]), np.array([0.3, 0.0, 0.0])
    out = np.empty(3)

    # step 0: no previous rate, so the derivative is 0; the integral is still 0 in the output
    e0 = r - x0  # [0.2, 0.2, -0.05]
    tau0 = kp * e0 + ff * r  # [0.075, 0.03, -0.01]
    assert_allclose(tau0, [0.075, 0.03, -0.01], rtol=1e-15)
    yaw0 = a_y * tau0[2]  # the yaw torque low-pass from 0
    feedback.step(x0, r, out)
    assert_allclose(out, UNITS * [tau0[0], tau0[1], yaw0], rtol=1e-14)
    assert_allclose(feedback.error, x0 - r, rtol=1e-15) and assert_allclose(feedback.desired, r, rtol=0)
    i_factor = 1.0 - (e0 / math.radians(400.0)) ** 2
    integral0 = i_factor * ki * e0 * DT
    assert_allclose(feedback.integral, integral0, rtol=1e-14)

    # step 1: derivative (x1 - x0) / dt through the 20 Hz AlphaFilter; the output uses the integral of step 0
    feedback.settle()
    alpha1 = a_d * (x1 - x0) / DT  # [1.91246, 0, 0] rad/s^2
    e1 = r - x1
    tau1 = kp * e1 + integral0 - kd * alpha1 + ff * r
    yaw1 = yaw0 + a_y * (tau1[2] - yaw0)
    feedback.step(x1, r, out)
    assert_allclose(out, UNITS * [tau1[0], tau1[1], yaw1], rtol=1e-14)
    assert_allclose(feedback.integral, integral0 + (1.0 - (e1 / math.radians(400.0)) ** 2) * ki * e1 * DT,
                    rtol=1e-14)


def test_i_term_factor_fades_the_integration_with_the_rate_error(hex_x):
    feedback = law(hex_x, MC_ROLLRATE_I=1.0, MC_RR_INT_LIM=10.0, MC_PITCHRATE_I=1.0, MC_PR_INT_LIM=10.0,
                   MC_YAWRATE_I=1.0, MC_YR_INT_LIM=10.0)
    errors = np.radians([200.0, 400.0, -500.0])  # factor 1 - (e / 400 deg/s)^2: 0.75, 0, max(0, -0.5625) = 0
    feedback.step(np.zeros(3), errors, np.empty(3))
    assert_allclose(feedback.integral, [0.75 * errors[0] * DT, 0.0, 0.0], rtol=1e-14, atol=0)


def test_integral_is_held_within_its_limit(hex_x):
    feedback = law(hex_x, MC_ROLLRATE_I=100.0)
    for _ in range(200):
        feedback.step(np.zeros(3), np.array([1.0, -1.0, 0.0]), np.empty(3))
    factor = 1.0 - (1.0 / math.radians(400.0)) ** 2  # the I-term factor at 1 rad/s
    assert_allclose(feedback.integral[:2], [0.3, -factor * 0.2 * DT * 200], rtol=1e-12)  # roll at MC_RR_INT_LIM


def test_saturation_flags_stop_the_integral_in_the_saturated_direction_only(hex_x):
    feedback = law(hex_x)
    out = np.empty(3)
    feedback.step(np.zeros(3), np.zeros(3), out)
    feedback.observe(np.array([0.1, -0.1, 0.0]) * UNITS)  # roll short of positive torque, pitch of negative
    sat_pos, sat_neg = feedback.saturation
    assert sat_pos.tolist() == [True, False, False] and sat_neg.tolist() == [False, True, False]
    feedback.step(np.zeros(3), np.array([0.5, -0.5, 0.5]), out)  # errors that would push into saturation
    assert feedback.integral[0] == 0.0 and feedback.integral[1] == 0.0 and feedback.integral[2] > 0.0
    feedback.step(np.zeros(3), np.array([-0.5, 0.5, 0.0]), out)  # errors that come out of it integrate
    assert feedback.integral[0] < 0.0 and feedback.integral[1] > 0.0


def test_status_counts_as_achieved_below_1e_6_and_arrives_every_5_ms(hex_x):
    feedback = law(hex_x)  # 400 Hz: a status every ceil(5 ms / 2.5 ms) = 2 steps
    out = np.empty(3)
    feedback.step(np.zeros(3), np.zeros(3), out)
    feedback.observe(np.array([5e-4, 5e-4, 5e-4]) * UNITS)  # ||unallocated_n||^2 = 7.5e-7 < 1e-6: achieved
    assert not np.any(feedback.saturation[0])
    feedback.step(np.zeros(3), np.zeros(3), out)
    feedback.observe(np.array([1.0, 0.0, 0.0]) * UNITS)  # between two publications: not seen
    assert not np.any(feedback.saturation[0])
    feedback.step(np.zeros(3), np.zeros(3), out)
    feedback.observe(np.array([1e-3, 0.0, 0.0]) * UNITS)  # 1e-6, not below it: saturated
    assert feedback.saturation[0].tolist() == [True, False, False]


def test_derivative_of_a_rate_ramp_settles_on_the_slope(hex_x):
    feedback = law(hex_x, MC_ROLLRATE_P=0.0, MC_ROLLRATE_I=0.0, MC_ROLLRATE_D=1.0)
    a_d, slope = alpha_filter_coefficient(DT, 20.0), 4.0  # rad/s^2
    out = np.empty(3)
    for k in range(40):
        feedback.step(np.array([slope * DT * k, 0.0, 0.0]), np.zeros(3), out)
        # derivative 0 at k = 0, then the first-order response 1 - (1 - a)^k to the constant slope
        assert out[0] == pytest.approx(-UNITS[0] * slope * (1.0 - (1.0 - a_d) ** k), rel=1e-12, abs=1e-15)


def test_prediction_error_is_that_of_the_rate_plant(hex_x):
    design = rate_design(hex_x)
    feedback = law(hex_x)
    x0, x1, out = np.array([0.1, 0.0, -0.1]), np.array([0.2, 0.1, 0.0]), np.empty(3)
    tau0 = feedback.step(x0, np.zeros(3), out).copy()
    feedback.settle()
    feedback.step(x1, np.zeros(3), out)
    assert_allclose(feedback.prediction_error(np.empty(3)), x1 - x0 - design.B @ tau0, rtol=1e-14)


def test_batch_members_fly_as_single_laws(hex_x):
    rng = np.random.default_rng(3)
    batch, singles = law(hex_x, shape=(2,)), [law(hex_x), law(hex_x)]
    out_batch, out = np.empty((2, 3)), np.empty(3)
    for _ in range(20):
        x, r, unallocated = rng.normal(size=(2, 3)), rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
        batch.step(x, r, out_batch)
        batch.observe(unallocated)
        for c, single in enumerate(singles):
            single.step(x[c], r[c], out)
            single.observe(unallocated[c])
            assert_allclose(out_batch[c], out, rtol=1e-14, atol=1e-15)


def test_bandwidth_matched_gains(hex_x):
    units = np.array([3.16, 3.16, 0.576])
    params = bandwidth_matched_parameters(hex_x, units, np.array([2.0, 2.0, 0.1]))
    J = np.diag(hex_x.inertia_kg_m2)
    kp = np.array([params["MC_ROLLRATE_P"], params["MC_PITCHRATE_P"], params["MC_YAWRATE_P"]])
    ki = np.array([params["MC_ROLLRATE_I"], params["MC_PITCHRATE_I"], params["MC_YAWRATE_I"]])
    assert_allclose(units * kp / J, [2.0, 2.0, 0.1], rtol=1e-14)  # tau_unit Kp / J = omega_m
    assert_allclose(ki / kp, [0.25, 0.25, 0.0125], rtol=1e-14)  # Ki / Kp = omega_m / 8
    assert set(params) <= set(PX4_RATE_DEFAULTS)  # D, FF, K, limits stay stock
    with pytest.raises(DesignError, match="omega_m_rad_s"):
        bandwidth_matched_parameters(hex_x, units, 0.0)
