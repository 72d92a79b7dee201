"""Command shaping (mixers.feedback.shaping) and the paper's reference-model law (mixers.feedback.reference_model).

Each shaped law is checked against a twin of the same law stepped by hand with the setpoint the module docstring
writes out; the twins are kept on the same realised moment, so that any difference is the shaping's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.design import make_design
from mixers.feedback import FeedbackRequest, build_feedback
from mixers.feedback.indi import IndiFeedback, indi_parameters
from mixers.feedback.reference_model import ReferenceModelFeedback
from mixers.feedback.shaping import ShapedFeedback
from mixers.geometry import effectiveness_matrix

from ..conftest import rate_design

RATE_HZ = 250.0
DT = 1.0 / RATE_HZ


def model_design(frame, pole_per_s: float = -5.0):
    """The docstring's case: a first-order model of ``pole_per_s`` on every axis, at 250 Hz."""
    return make_design(M=effectiveness_matrix(frame), inertia_kg_m2=frame.inertia_kg_m2, period_s=DT,
                       continuous_A=np.diag([pole_per_s] * 3), R=np.eye(3), r_star=0.2)


def square(k: int) -> np.ndarray:
    """A 10 deg/s square wave at 0.5 Hz (yaw at half of it, pitch reversed)."""
    return np.deg2rad(10.0) * math.copysign(1.0, math.sin(math.pi * k * DT + 0.1)) * np.array([1.0, -1.0, 0.5])


def test_a_law_without_a_bandwidth_is_given_the_models_response(hex_x):
    """PX4's rate controller says no bandwidth: the setpoint is ``x_r(k)`` of (8) itself; ``desired`` is x_r(k),
    ``error`` x - x_r(k), ``x_r`` the next state; the prediction error is the law's own."""
    design = model_design(hex_x)
    request = FeedbackRequest(design=design, frame=hex_x)
    shaped = ShapedFeedback(build_feedback("px4_rate", request), design)
    twin = build_feedback("px4_rate", request)
    assert getattr(twin, "bandwidth_rad_s", None) is None
    rng = np.random.default_rng(0)
    x_r = np.zeros(3)
    out_shaped, out_twin = np.empty(3), np.empty(3)
    for k in range(200):
        x, r = rng.normal(scale=0.1, size=3), square(k)
        shaped.step(x, r, out_shaped)
        twin.step(x, x_r, out_twin)
        assert np.array_equal(out_shaped, out_twin)
        assert np.array_equal(shaped.desired, x_r) and np.array_equal(shaped.error, x - x_r)
        if k:
            assert np.array_equal(shaped.prediction_error(np.empty(3)), twin.prediction_error(np.empty(3)))
        x_r = design.A_r @ x_r + design.B_r @ r
        assert_allclose(shaped.x_r, x_r, rtol=1e-15, atol=1e-18)
        unallocated = rng.normal(scale=1e-3, size=3)
        shaped.observe(unallocated)
        twin.observe(unallocated)


def test_indi_is_led_by_the_models_acceleration(hex_x):
    """INDI says its bandwidth Kw (25, 25, 12): its setpoint ``x_r + (x_r(k+1) - x_r(k)) / (Kw dt)`` makes
    ``nu = Kw (x_r - x) + x_r'``, so the moment differs from INDI's on ``x_r`` by ``J x_r'`` exactly, per axis."""
    design = model_design(hex_x)
    params = indi_parameters({}, hex_x)
    shaped = ShapedFeedback(IndiFeedback(design, hex_x, params), design)
    twin = IndiFeedback(design, hex_x, params)
    assert_allclose(twin.bandwidth_rad_s, [25.0, 25.0, 12.0])
    rng = np.random.default_rng(1)
    x_r = np.zeros(3)
    out_shaped, out_twin = np.empty(3), np.empty(3)
    for k in range(200):
        x, r = rng.normal(scale=0.1, size=3), square(k)
        shaped.step(x, r, out_shaped)
        twin.step(x, x_r, out_twin)
        x_r_next = design.A_r @ x_r + design.B_r @ r
        feed_forward = hex_x.inertia_kg_m2 @ ((x_r_next - x_r) / DT)
        assert_allclose(out_shaped - out_twin, feed_forward, rtol=1e-9, atol=1e-12 * np.abs(out_twin).max())
        shaped.observe(np.zeros(3))  # both realise the shaped law's moment
        twin.observe(out_twin - out_shaped)
        x_r = x_r_next


def fly_indi(frame, design, *, lead: bool, steps: int = 1500) -> float:
    """RMS of ``x - x_r`` after the first second: INDI on the rate plant its own model describes (first-order
    motors of the frame's lag under a zero-order hold, ``x(k+1) = x(k) + dt J^-1 tau_a``), tracking the square
    wave through the model, with the lead (shaped) or with ``x_r(k)`` as its setpoint."""
    indi = IndiFeedback(design, frame, indi_parameters({}, frame))
    law = ShapedFeedback(indi, design) if lead else indi
    decay = math.exp(-DT / frame.motor_time_constant_s)
    average = frame.motor_time_constant_s / DT * (1.0 - decay)
    x, motors, x_r = np.zeros(3), np.zeros(3), np.zeros(3)
    out, errors = np.empty(3), []
    J_inv = np.linalg.inv(frame.inertia_kg_m2)
    for k in range(steps):
        r = square(k)
        tau = law.step(x, r if lead else x_r, out)
        errors.append(x - (law.desired if lead else x_r))
        if not lead:
            x_r = design.A_r @ x_r + design.B_r @ r
        law.observe(np.zeros(3))
        law.settle()
        x = x + DT * J_inv @ (tau - average * (tau - motors))
        motors = tau + (motors - tau) * decay
    error = np.array(errors[int(RATE_HZ):])
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def test_the_lead_makes_indi_follow_the_model_instead_of_trailing_it(hex_x):
    """The docstring's case (hex_x, 250 Hz, 10 deg/s square through a -5 1/s model): with the lead the error is
    below 0.4 of INDI's on x_r (measured 0.0085 against 0.037 rad/s)."""
    design = model_design(hex_x)
    led, trailing = fly_indi(hex_x, design, lead=True), fly_indi(hex_x, design, lead=False)
    assert trailing > 0.02
    assert led < 0.4 * trailing


def test_shaped_batch_members_equal_single_laws(hex_x):
    design = model_design(hex_x)
    params = indi_parameters({}, hex_x)
    batch = ShapedFeedback(IndiFeedback(design, hex_x, params, (2,)), design, (2,))
    singles = [ShapedFeedback(IndiFeedback(design, hex_x, params), design) for _ in range(2)]
    rng = np.random.default_rng(2)
    out_batch, out = np.empty((2, 3)), np.empty(3)
    for k in range(100):
        x, r = rng.normal(scale=0.1, size=(2, 3)), np.stack([square(k), -square(k + 40)])
        unallocated = rng.normal(scale=1e-3, size=(2, 3))
        batch.step(x, r, out_batch)
        batch.observe(unallocated)
        for c, single in enumerate(singles):
            single.step(x[c], r[c], out)
            single.observe(unallocated[c])
            assert_allclose(out_batch[c], out, rtol=1e-13, atol=1e-15)
            assert_allclose(batch.desired[c], single.desired, rtol=1e-14, atol=1e-18)


def test_resync_restarts_the_model_at_the_measured_rates(hex_x):
    design = model_design(hex_x)
    shaped = ShapedFeedback(IndiFeedback(design, hex_x, indi_parameters({}, hex_x)), design)
    for k in range(10):
        shaped.step(np.zeros(3), square(k), np.empty(3))
    x = np.array([0.2, -0.1, 0.05])
    shaped.resync(x)
    shaped.step(x, square(10), np.empty(3))
    assert np.array_equal(shaped.desired, x) and np.array_equal(shaped.error, np.zeros(3))
    shaped.reset()
    assert np.array_equal(shaped.x_r, np.zeros(3))


@pytest.mark.parametrize("rate_hz", [10.0, 400.0])
def test_reference_model_prediction_error_is_the_plants_for_any_rates(hex_x, rate_hz):
    """(8), (9), (11): ``tau_d = K2 r - K1 x``, ``e = x - x_r`` and, because ``A_r = A - B K1``, ``B_r = B K2``,
    ``e(k+1) - A_r e(k) = x(k+1) - A x(k) - B tau_d(k)`` for rates that no plant produced."""
    design = rate_design(hex_x, rate_hz)
    law = ReferenceModelFeedback(design)
    rng = np.random.default_rng(3)
    x_r = np.zeros(3)
    previous = None
    out = np.empty(3)
    for _ in range(50):
        x, r = rng.normal(scale=0.3, size=3), rng.normal(scale=0.1, size=3)
        tau = law.step(x, r, out).copy()
        assert_allclose(tau, design.K2 @ r - design.K1 @ x, rtol=1e-12, atol=1e-15)
        assert_allclose(law.error, x - x_r, rtol=1e-12, atol=1e-15)
        if previous is not None:
            x_prev, tau_prev = previous
            expected = x - design.A @ x_prev - design.B @ tau_prev
            assert_allclose(law.prediction_error(np.empty(3)), expected, rtol=0, atol=1e-12 * np.abs(x).max())
        previous = (x, tau)
        x_r = design.A_r @ x_r + design.B_r @ r
        law.settle()
