"""Gyro figures of a flight, as docs/environment.md compares the simulation with real logs.

The method of the real-flight analysis (``/work/shared/real_flight_data.md`` section 3, reproduced in
docs/environment.md): the rates a rate controller sees are low-passed as ArduCopter's default gyro
filter does (causal 2nd-order Butterworth, 20 Hz), then the slow attitude and position manoeuvres are
removed by a zero-phase 2 Hz high-pass; the RMS per axis of what is left is the flight figure. The
10-20 Hz band of the low-passed rates (vibration and noise, little controlled motion) and the raw
rates above 2 Hz are reported with it. All figures in deg/s, roll / pitch / yaw.

Zero-phase filters are 2nd-order Butterworth run forwards and backwards (``scipy.signal.sosfiltfilt``:
the magnitude response squared, no lag). Pure: arrays in, figures out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

#: The real-flight method's filters (Hz).
LOW_PASS_HZ = 20.0
HIGH_PASS_HZ = 2.0
BAND_HZ = (10.0, 20.0)
#: Seconds left out at each end of the filtered series: the filters' start-up transients.
EDGE_S = 0.5


@dataclass(frozen=True, kw_only=True, slots=True)
class GyroFigures:
    """RMS per axis [roll, pitch, yaw] (deg/s), each shape (3,).

    Attributes
    ----------
    flight_deg_s : 20 Hz causal low-pass, then 2 Hz zero-phase high-pass (the flight figure)
    band_deg_s : 20 Hz causal low-pass, then the 10-20 Hz zero-phase band-pass
    raw_deg_s : 2 Hz zero-phase high-pass only
    """

    flight_deg_s: np.ndarray
    band_deg_s: np.ndarray
    raw_deg_s: np.ndarray


def gyro_figures(rates_rad_s: np.ndarray, sample_rate_hz: float, *, edge_s: float = EDGE_S) -> GyroFigures:
    """The figures of body rates ``rates_rad_s`` (N, 3) sampled at ``sample_rate_hz`` (above 40 Hz).

    The RMS is taken over the samples from ``edge_s`` after the start to ``edge_s`` before the end.
    """
    rates = np.asarray(rates_rad_s, dtype=float)
    if rates.ndim != 2 or rates.shape[1] != 3:
        raise ValueError(f"rates_rad_s: expected shape (N, 3), found {rates.shape}")
    if not sample_rate_hz > 2.0 * BAND_HZ[1]:
        raise ValueError(f"sample_rate_hz: must be above {2.0 * BAND_HZ[1]:g} Hz, found {sample_rate_hz!r}")
    edge = round(edge_s * sample_rate_hz)
    if rates.shape[0] <= 2 * edge + 1:
        raise ValueError(f"rates_rad_s: {rates.shape[0]} samples, fewer than the 2 x {edge_s:g} s left out")
    degrees = np.rad2deg(rates)
    low_pass = scipy.signal.butter(2, LOW_PASS_HZ, fs=sample_rate_hz, output="sos")
    high_pass = scipy.signal.butter(2, HIGH_PASS_HZ, btype="highpass", fs=sample_rate_hz, output="sos")
    band_pass = scipy.signal.butter(2, BAND_HZ, btype="bandpass", fs=sample_rate_hz, output="sos")
    controller_input = scipy.signal.sosfilt(low_pass, degrees, axis=0)

    def rms(signal: np.ndarray) -> np.ndarray:
        inner = signal[edge: signal.shape[0] - edge]
        return np.sqrt(np.mean(inner * inner, axis=0))

    return GyroFigures(
        flight_deg_s=rms(scipy.signal.sosfiltfilt(high_pass, controller_input, axis=0)),
        band_deg_s=rms(scipy.signal.sosfiltfilt(band_pass, controller_input, axis=0)),
        raw_deg_s=rms(scipy.signal.sosfiltfilt(high_pass, degrees, axis=0)),
    )
