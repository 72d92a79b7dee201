"""mixers.spectra: the real-log method's figures of known signals."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from mixers.spectra import gyro_figures


def test_gyro_figures_of_known_sines():
    """Sines of 1 deg/s amplitude at 400 Hz: each figure is 1/sqrt(2) times the filters' gains at its frequency
    (|H_lp| causal, |H_hp|^2 and |H_bp|^2 zero-phase; measured at most 2e-5 relative off); 0.5 Hz is removed by
    the 2 Hz high-pass (measured 0.0027 deg/s left)."""
    fs = 400.0
    t = np.arange(round(40 * fs)) / fs

    def gain(sos, f):
        return abs(scipy.signal.sosfreqz(sos, [f], fs=fs)[1][0])

    low = scipy.signal.butter(2, 20.0, fs=fs, output="sos")
    high = scipy.signal.butter(2, 2.0, btype="highpass", fs=fs, output="sos")
    band = scipy.signal.butter(2, (10.0, 20.0), btype="bandpass", fs=fs, output="sos")
    for f in (5.0, 15.0):
        rates = np.deg2rad(np.column_stack([np.sin(2 * np.pi * f * t)] * 2 + [np.zeros_like(t)]))
        figures = gyro_figures(rates, fs)
        assert figures.flight_deg_s[0] == pytest.approx(gain(low, f) * gain(high, f) ** 2 / math.sqrt(2), rel=1e-3)
        assert figures.band_deg_s[1] == pytest.approx(gain(low, f) * gain(band, f) ** 2 / math.sqrt(2), rel=1e-3)
        assert figures.raw_deg_s[0] == pytest.approx(gain(high, f) ** 2 / math.sqrt(2), rel=1e-3)
        assert figures.flight_deg_s[2] == 0.0
    slow = gyro_figures(np.deg2rad(np.column_stack([np.sin(2 * np.pi * 0.5 * t)] * 3)), fs)
    assert np.all(slow.flight_deg_s < 0.01) and np.all(slow.raw_deg_s < 0.01)
    with pytest.raises(ValueError, match="sample_rate_hz"):
        gyro_figures(np.zeros((1000, 3)), 30.0)
