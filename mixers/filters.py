"""Discrete low-pass filters the autopilot laws share, as the autopilots write them.

:func:`prewarped_butterworth2` is PX4's ``LowPassFilter2p`` (``src/lib/mathlib/math/filter/LowPassFilter2p.hpp``):
the bilinear transform pre-warped to the cutoff, the design ``scipy.signal.butter(2, fc / (fs / 2))`` also gives
(to rounding), written out here because importing ``scipy.signal`` costs every process that builds a filter about
0.6 s of start-up. :func:`biquad_response` runs a biquad over a 1-D signal at design time (``lfilter``'s result).

:class:`Butterworth2LowPass` is Paparazzi's ``Butterworth2LowPass`` (``sw/airborne/filters/low_pass_filter.h
@2c866735``): a biquad from the bilinear transform *without* pre-warping, ``K = dt / (2 tau) = pi f_c dt``
(the code's approximation of ``tan(pi f_c / f_s)``), ``Q = 0.7071``::

    poly = K^2 + K / Q + 1
    a1 = 2 (K^2 - 1) / poly,  a2 = (K^2 - K / Q + 1) / poly,  b0 = K^2 / poly,  b1 = 2 b0,  b2 = b0
    y(k) = b0 x(k) + b1 x(k-1) + b0 x(k-2) - a1 y(k-1) - a2 y(k-2)

Every array may carry leading member axes; the filter runs elementwise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .errors import DesignError

__all__ = ["BUTTERWORTH_Q", "Butterworth2LowPass", "biquad_response", "butterworth2_coefficients",
           "prewarped_butterworth2"]

#: Paparazzi's quality factor for the second-order Butterworth (``init_butterworth_2_low_pass``).
BUTTERWORTH_Q = 0.7071


def _check_cutoff(cutoff_hz: float, nyquist_hz: float, field: str) -> None:
    """Refuse a cutoff that is not a finite number in (0, Nyquist), naming ``field``."""
    if not (math.isfinite(cutoff_hz) and 0.0 < cutoff_hz < nyquist_hz):
        raise DesignError(f"{field}: expected a number in (0, {nyquist_hz:g}) Hz (below Nyquist), found {cutoff_hz!r}")


def prewarped_butterworth2(cutoff_hz: float, sample_rate_hz: float,
                           field: str = "cutoff_hz") -> tuple[np.ndarray, np.ndarray]:
    """2nd-order Butterworth low-pass ``(b, a)`` (``a[0] = 1``) as PX4's ``LowPassFilter2p``.

    Bilinear transform pre-warped to the cutoff, ``w = tan(pi fc / fs)``:
    ``b = w^2 [1, 2, 1] / c``, ``a = [1, 2 (w^2 - 1) / c, (1 - sqrt(2) w + w^2) / c]``,
    ``c = 1 + sqrt(2) w + w^2``: unit gain at DC, exactly -3 dB and -90 deg at ``fc``.

    Raises
    ------
    DesignError
        The cutoff is not a finite number in (0, fs / 2); the message names ``field``.

    >>> b, a = prewarped_butterworth2(4.0, 400.0)
    >>> round(float(b.sum() / a.sum()), 12)  # unit gain at DC
    1.0
    """
    _check_cutoff(cutoff_hz, 0.5 * sample_rate_hz, field)
    w = math.tan(math.pi * cutoff_hz / sample_rate_hz)
    c = 1.0 + math.sqrt(2.0) * w + w * w
    b0 = w * w / c
    a = np.array([1.0, 2.0 * (w * w - 1.0) / c, (1.0 - math.sqrt(2.0) * w + w * w) / c])
    return np.array([b0, 2.0 * b0, b0]), a


def biquad_response(b: Sequence[float] | np.ndarray, a: Sequence[float] | np.ndarray, x: np.ndarray) -> np.ndarray:
    """``y`` for the 1-D input ``x`` from rest: ``y(k) = b0 x(k) + b1 x(k-1) + b2 x(k-2) - a1 y(k-1) - a2 y(k-2)``
    (``a[0] = 1``), as ``scipy.signal.lfilter(b, a, x)``; a plain loop, for design-time responses."""
    b0, b1, b2 = (float(v) for v in b)
    _, a1, a2 = (float(v) for v in a)
    y = np.empty(len(x))
    x1 = x2 = y1 = y2 = 0.0
    for k, value in enumerate(x.tolist()):
        out = b0 * value + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        y[k] = out
        x1, x2, y1, y2 = value, x1, out, y1
    return y


def butterworth2_coefficients(cutoff_hz: float, dt_s: float) -> tuple[float, float, float, float]:
    """``(b0, b1, a1, a2)`` of Paparazzi's second-order Butterworth (module docstring).

    Raises
    ------
    DesignError
        The cutoff is not a finite number in (0, f_s / 2).

    >>> b0, b1, a1, a2 = butterworth2_coefficients(20.0, 0.0025)
    >>> round((b0 + b1 + b0) / (1.0 + a1 + a2), 12)  # unit gain at DC
    1.0
    """
    _check_cutoff(cutoff_hz, 0.5 / dt_s, "cutoff_hz")
    K = math.pi * cutoff_hz * dt_s
    poly = K * K + K / BUTTERWORTH_Q + 1.0
    b0 = K * K / poly
    return b0, 2.0 * b0, 2.0 * (K * K - 1.0) / poly, (K * K - K / BUTTERWORTH_Q + 1.0) / poly


class Butterworth2LowPass:
    """Paparazzi's second-order Butterworth on arrays of ``shape``, started at ``value`` (its init).

    Attributes
    ----------
    output : ndarray
        ``y(k)``, the last output (Paparazzi's ``o[0]``); a view, updated in place.
    previous : ndarray
        ``y(k-1)`` (``o[1]``); a view.
    """

    def __init__(self, cutoff_hz: float, dt_s: float, shape: tuple[int, ...], value: float = 0.0) -> None:
        self.b0, self.b1, self.a1, self.a2 = butterworth2_coefficients(cutoff_hz, dt_s)
        self._x1 = np.full(shape, value, dtype=float)
        self._x2 = np.full(shape, value, dtype=float)
        self.output = np.full(shape, value, dtype=float)
        self.previous = np.full(shape, value, dtype=float)
        self._work = np.zeros(shape)

    def update(self, x: np.ndarray) -> np.ndarray:
        """Filter one sample ``x`` (shape as built); returns :attr:`output`."""
        work = self._work
        np.multiply(self.b0, x, out=work)
        work += self.b1 * self._x1
        work += self.b0 * self._x2
        work -= self.a1 * self.output
        work -= self.a2 * self.previous
        self._x2[...] = self._x1
        self._x1[...] = x
        self.previous[...] = self.output
        self.output[...] = work
        return self.output

    def reset(self, value: float | np.ndarray = 0.0) -> None:
        """Every state to ``value`` (a steady state: the next output equals ``value`` for that input)."""
        for array in (self._x1, self._x2, self.output, self.previous):
            array[...] = value
