"""ArduPilot's rate loop (mixers.feedback.ardupilot_rate): AC_PID by hand, as the personality runs it, in N m.

Tolerances of 1e-14 and 1e-15 allow rounding only (measured at most 1.7e-16 relative).
"""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.allocation.ardupilot_matrix import ardupilot_torque_units
from mixers.errors import DesignError
from mixers.feedback.ardupilot_rate import (
    ARDUPILOT_RATE_DEFAULTS,
    ArduPilotRateFeedback,
    RatePid,
    ardupilot_rate_gains,
)
from sitl_stub.ardupilot import vehicle as personality

from ..conftest import rate_design

DT = 0.0025


def test_torque_units_of_the_example_hexa(example_hexa):
    # docs/reference.md section 8 (the baselines survey, 2.2): 1.5 L T_max = 2.68, sqrt(3) L T_max = 3.10,
    # 3 KM T_max = 0.975 N m (3 digits)
    units = ardupilot_torque_units(example_hexa)
    assert_allclose(units, [2.68, 3.10, 0.975], rtol=0, atol=0.005)
    assert_allclose(units, [1.5 * 0.275 * 6.5, math.sqrt(3) * 0.275 * 6.5, 3 * 0.05 * 6.5], rtol=1e-14)


def test_the_personality_flies_these_defaults_and_gains():
    assert {k: personality.DEFAULT_PARAMETERS[k] for k in ARDUPILOT_RATE_DEFAULTS} == dict(ARDUPILOT_RATE_DEFAULTS)
    assert personality._gains(personality.DEFAULT_PARAMETERS) == ardupilot_rate_gains()
    with pytest.raises(DesignError, match="ATC_RAT_RLL_Q: not a parameter of ardupilot_rate"):
        ardupilot_rate_gains({"ATC_RAT_RLL_Q": 1.0})


def test_two_ac_pid_steps_by_hand():
    pid = RatePid(ardupilot_rate_gains())
    a20, a25 = DT / (DT + 1 / (40 * math.pi)), DT / (DT + 1 / (5 * math.pi))  # FLTT/FLTD 20 Hz, yaw FLTE 2.5 Hz
    kp, ki, kd = np.array([0.135, 0.135, 0.18]), np.array([0.135, 0.135, 0.018]), np.array([0.0036, 0.0036, 0.0])
    no_limit = np.zeros(3, dtype=bool)
    r0, x0 = np.array([0.5, -0.2, 0.3]), np.array([0.1, 0.0, 0.0])
    # first step: target and error unfiltered, derivative 0, I = Ki e dt
    out, ff = pid.update(r0, x0, DT, no_limit)
    e0 = r0 - x0
    assert_allclose(out, kp * e0 + ki * e0 * DT, rtol=1e-15) and np.all(ff == 0.0)
    # second step: target through FLTT; error through FLTE (off on roll and pitch, 2.5 Hz on yaw); D on FLTD
    r1, x1 = np.array([0.6, -0.2, 0.3]), np.array([0.12, 0.01, 0.02])
    target1 = r0 + a20 * (r1 - r0)
    e1 = e0 + np.array([1.0, 1.0, a25]) * ((target1 - x1) - e0)
    d1 = np.array([a20, a20, 1.0]) * (e1 - e0) / DT  # yaw FLTD 0: unfiltered (and D = 0 there)
    out, _ = pid.update(r1, x1, DT, no_limit)
    assert_allclose(out, kp * e1 + ki * (e0 + e1) * DT + kd * d1, rtol=1e-14)


def test_law_is_the_personalitys_pid_in_newton_metres(hex_x):
    feedback = ArduPilotRateFeedback(rate_design(hex_x), ardupilot_torque_units(hex_x), ardupilot_rate_gains())
    pid = RatePid(personality._gains(personality.DEFAULT_PARAMETERS))  # the personality's controller
    units = ardupilot_torque_units(hex_x)
    rng = np.random.default_rng(5)
    out = np.empty(3)
    limit = np.zeros(3, dtype=bool)
    for k in range(50):
        x, r = rng.normal(scale=0.3, size=3), rng.normal(scale=0.3, size=3)
        feedback.step(x, r, out)
        rpy, ff = pid.update(r, x, DT, limit)
        assert_allclose(out / units, rpy + ff, rtol=1e-14, atol=1e-16)
        limit = np.array([k % 3 == 0, False, k % 5 == 0])  # the mixer's flags for the next step
        feedback.observe(np.where(limit, 0.1, 0.0) * units)
        assert np.array_equal(feedback.limit, limit)


def test_limited_axis_integrator_may_only_shrink(hex_x):
    units = ardupilot_torque_units(hex_x)
    feedback = ArduPilotRateFeedback(rate_design(hex_x), units, ardupilot_rate_gains())
    out = np.empty(3)
    feedback.step(np.zeros(3), np.array([1.0, 1.0, 0.0]), out)
    held = feedback.pid.integrator.copy()
    feedback.observe(np.array([0.2, 0.0, 0.0]))  # roll limited
    feedback.step(np.zeros(3), np.array([1.0, 1.0, 0.0]), out)
    assert feedback.pid.integrator[0] == held[0] and feedback.pid.integrator[1] > held[1]
    feedback.observe(np.array([0.2, 0.0, 0.0]))
    feedback.step(np.array([2.0, 0.0, 0.0]), np.zeros(3), out)  # error now negative: shrinks |I|
    assert feedback.pid.integrator[0] < held[0]


def test_batch_members_fly_as_single_laws(hex_x):
    design, units, gains = rate_design(hex_x), ardupilot_torque_units(hex_x), ardupilot_rate_gains()
    batch = ArduPilotRateFeedback(design, units, gains, (2,))
    singles = [ArduPilotRateFeedback(design, units, gains) for _ in range(2)]
    rng = np.random.default_rng(9)
    out_batch, out = np.empty((2, 3)), np.empty(3)
    for _ in range(20):
        x, r, unallocated = rng.normal(size=(2, 3)), rng.normal(size=(2, 3)), rng.integers(0, 2, (2, 3)) * 0.1
        batch.step(x, r, out_batch)
        batch.observe(unallocated)
        for c, single in enumerate(singles):
            single.step(x[c], r[c], out)
            single.observe(unallocated[c])
            assert_allclose(out_batch[c], out, rtol=1e-14, atol=1e-16)
