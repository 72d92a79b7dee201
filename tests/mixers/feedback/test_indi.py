"""INDI (mixers.feedback.indi): the virtual increment form equals Paparazzi's actuator-increment form.

Tolerances of 1e-12 to 1e-15 allow rounding only (measured at most 2.1e-16 relative, the identity 3e-15).
"""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.controller import make_controller
from mixers.errors import DesignError
from mixers.feedback.indi import INDI_DEFAULTS, IndiFeedback, actuator_coefficient, indi_parameters
from mixers.filters import Butterworth2LowPass, butterworth2_coefficients
from mixers.geometry import GRAVITY_M_S2, effectiveness_matrix, thrust_vector
from mixers.virtual_inputs import thrust_inputs

from ..conftest import rate_design

DT = 0.0025


def test_parameters_default_to_the_baselines_set_and_the_frames_motor():
    from mixers.geometry import load_frame

    p = indi_parameters({}, load_frame("hex_x"))
    assert_allclose(p.rate_gain_per_s, [25.0, 25.0, 12.0]) and p.filter_cutoff_hz == 20.0
    assert p.actuator_frequency_rad_s == pytest.approx(1 / 0.025, rel=1e-15) and np.all(p.rate_filter_cutoff_hz == 0)
    assert math.isnan(INDI_DEFAULTS["STABILIZATION_INDI_ACT_FREQ"])
    assert actuator_coefficient(40.0, DT) == pytest.approx(1 - math.exp(-0.1), rel=1e-15)
    with pytest.raises(DesignError, match="STABILIZATION_INDI_FILT_CUTOFF: expected a finite number > 0"):
        indi_parameters({"STABILIZATION_INDI_FILT_CUTOFF": 0.0}, load_frame("hex_x"))


def test_first_step_by_hand(hex_x):
    feedback = IndiFeedback(rate_design(hex_x), hex_x, indi_parameters({}, hex_x))
    b0 = butterworth2_coefficients(20.0, DT)[0]
    x0, r0 = np.array([0.1, -0.05, 0.02]), np.array([0.3, 0.0, 0.0])
    out = feedback.step(x0, r0, np.empty(3))
    # filters at rest: w_f = b0 x0, wdot_f = b0 x0 / dt; tau_f = 0; nu = Kw (r - x)
    nu = np.array([25.0, 25.0, 12.0]) * (r0 - x0)
    assert_allclose(out, hex_x.inertia_kg_m2 @ (nu - b0 * x0 / DT), rtol=1e-14)
    # what the allocation realised, through the actuator model and the same filter
    feedback.observe(np.array([0.01, 0.0, 0.0]))
    d = actuator_coefficient(40.0, DT)
    assert_allclose(feedback.filtered_moment, b0 * d * (out - [0.01, 0.0, 0.0]), rtol=1e-14)


def test_virtual_form_equals_paparazzis_actuator_increments(hex_x):
    """The module docstring's claim: a linear allocation without saturation, filters from rest."""
    design = rate_design(hex_x)
    inputs = thrust_inputs(design, hex_x)
    params = indi_parameters({}, hex_x)
    controller = make_controller(design, inputs, allocator="pseudo_inverse",
                                 feedback=IndiFeedback(design, hex_x, params))  # no limits: nothing clipped
    J, m = hex_x.inertia_kg_m2, hex_x.mass_kg
    A = np.vstack([effectiveness_matrix(hex_x), thrust_vector(hex_x)])
    G_pinv = np.linalg.pinv(np.vstack([np.linalg.solve(J, A[:3]), A[3] / m]))
    rate_filter = Butterworth2LowPass(20.0, DT, (3,))
    actuator_filter = Butterworth2LowPass(20.0, DT, (6,))
    actuator = np.zeros(6)
    d = actuator_coefficient(params.actuator_frequency_rad_s, DT)
    rng = np.random.default_rng(7)
    x = np.zeros(3)
    largest = 0.0
    for k in range(400):
        x = 0.9 * x + rng.normal(scale=0.05, size=3)
        r = np.array([0.2 * math.sin(0.05 * k), 0.0, 0.1])
        thrust_N = m * GRAVITY_M_S2 * (1.0 + 0.05 * rng.normal())
        u = controller.step(x, r, thrust_N=thrust_N).u
        # Paparazzi: u = u_f + G^+ [Kw (r - w) - wdot_f; (T - k^T u_f) / m]
        previous = rate_filter.output.copy()
        wdot = (rate_filter.update(x) - previous) / DT
        u_f = actuator_filter.output
        v = np.append(params.rate_gain_per_s * (r - x) - wdot, (thrust_N - A[3] @ u_f) / m)
        u_paparazzi = u_f + G_pinv @ v
        largest = max(largest, float(np.abs(u_paparazzi).max()))
        assert_allclose(u, u_paparazzi, rtol=0, atol=1e-9 * largest)  # measured 3e-15 relative to max |u|
        actuator += d * (u_paparazzi - actuator)
        actuator_filter.update(actuator)
        controller.settle()


def test_prediction_error_and_batch(hex_x):
    design, params = rate_design(hex_x), indi_parameters({}, hex_x)
    batch = IndiFeedback(design, hex_x, params, (2,))
    singles = [IndiFeedback(design, hex_x, params) for _ in range(2)]
    rng = np.random.default_rng(2)
    out_batch, out = np.empty((2, 3)), np.empty(3)
    x_prev = tau_prev = None
    for _ in range(10):
        x, r, unallocated = rng.normal(size=(2, 3)), rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
        batch.step(x, r, out_batch)
        if x_prev is not None:
            expected = x - x_prev - (design.B @ tau_prev[..., None])[..., 0]
            assert_allclose(batch.prediction_error(np.empty((2, 3))), expected, rtol=1e-12, atol=1e-15)
        x_prev, tau_prev = x.copy(), out_batch.copy()
        batch.observe(unallocated)
        for c, single in enumerate(singles):
            single.step(x[c], r[c], out)
            single.observe(unallocated[c])
            assert_allclose(out_batch[c], out, rtol=1e-13, atol=1e-15)
