"""The second-order Butterworths of mixers.filters (Paparazzi's, PX4's pre-warped one) against scipy's designs."""

import math

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from mixers.errors import DesignError
from mixers.filters import (
    BUTTERWORTH_Q,
    Butterworth2LowPass,
    biquad_response,
    butterworth2_coefficients,
    prewarped_butterworth2,
)


@pytest.mark.parametrize(("cutoff_hz", "rate_hz"), [(20.0, 400.0), (4.0, 400.0), (20.0, 100.0)])
def test_coefficients_are_the_bilinear_transform_without_prewarping(cutoff_hz, rate_hz):
    # H(s) = w^2 / (s^2 + w s / Q + w^2), s = 2 f_s (z - 1) / (z + 1): Paparazzi's K = pi f_c / f_s exactly
    w = 2.0 * math.pi * cutoff_hz
    b, a = scipy.signal.bilinear([w * w], [1.0, w / BUTTERWORTH_Q, w * w], fs=rate_hz)
    b0, b1, a1, a2 = butterworth2_coefficients(cutoff_hz, 1.0 / rate_hz)
    assert_allclose([b0, b1, b0], b / a[0], rtol=1e-12)  # measured 2e-16 (5.6e-16 for a)
    assert_allclose([1.0, a1, a2], a / a[0], rtol=1e-12)


def test_filter_is_the_difference_equation_and_runs_elementwise():
    rng = np.random.default_rng(1)
    signal = rng.normal(size=(200, 2, 3))
    b0, b1, a1, a2 = butterworth2_coefficients(20.0, 0.0025)
    expected = scipy.signal.lfilter([b0, b1, b0], [1.0, a1, a2], signal, axis=0)
    bw = Butterworth2LowPass(20.0, 0.0025, (2, 3))
    previous = np.zeros((2, 3))
    for k in range(200):
        assert_allclose(bw.update(signal[k]), expected[k], rtol=1e-12, atol=1e-14)
        assert_allclose(bw.previous, previous, rtol=1e-12, atol=1e-14)  # measured 2e-16 relative
        previous = expected[k]


def test_reset_is_a_steady_state_and_cutoffs_above_nyquist_are_refused():
    bw = Butterworth2LowPass(20.0, 0.0025, (3,))
    bw.reset(np.array([1.0, -2.0, 0.5]))
    assert_allclose(bw.update(np.array([1.0, -2.0, 0.5])), [1.0, -2.0, 0.5], rtol=1e-14)
    with pytest.raises(DesignError, match=r"cutoff_hz: expected a number in \(0, 200\) Hz"):
        butterworth2_coefficients(200.0, 0.0025)


@pytest.mark.parametrize(("cutoff_hz", "rate_hz"), [(4.0, 400.0), (4.0, 100.0), (12.5, 100.0), (0.5, 1000.0),
                                                    (40.0, 1000.0), (49.0, 100.0)])
def test_prewarped_coefficients_are_scipys_butterworth(cutoff_hz, rate_hz):
    b, a = prewarped_butterworth2(cutoff_hz, rate_hz)
    b_scipy, a_scipy = scipy.signal.butter(2, cutoff_hz / (0.5 * rate_hz))
    assert_allclose(b, b_scipy, rtol=1e-12, atol=1e-15)  # measured at most 4.4e-16 apart
    assert_allclose(a, a_scipy, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("cutoff_hz", [0.0, -1.0, 50.0, 60.0, math.nan, math.inf])
def test_prewarped_cutoff_outside_the_band_names_the_field(cutoff_hz):
    with pytest.raises(DesignError,
                       match=r"^filter_cutoff: expected a number in \(0, 50\) Hz \(below Nyquist\), found "):
        prewarped_butterworth2(cutoff_hz, 100.0, "filter_cutoff")


def test_biquad_response_is_lfilters():
    b, a = prewarped_butterworth2(4.0, 400.0)
    signal = np.random.default_rng(2).normal(size=3000)
    assert_allclose(biquad_response(b, a, signal), scipy.signal.lfilter(b, a, signal), rtol=0, atol=1e-12)
