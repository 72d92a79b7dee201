"""Reference commands r(t) for the rate loop (rad/s), as scenario files describe them.

Each reference is a small frozen dataclass with ``value_at(t_s, out)``, which
writes r(t) into a caller-owned buffer so the control loop allocates nothing. Its arrays
have shape (n,) for one vehicle or (C, n) for a batch of C (:func:`stack_references`),
the same operations either way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Reference(Protocol):
    def value_at(self, t_s: float, out: np.ndarray) -> np.ndarray:
        """Write r(t_s) (shape (n,) or (C, n), rad/s) into ``out`` and return it."""
        ...


@dataclass(frozen=True, kw_only=True, slots=True)
class ConstantReference:
    value_rad_s: np.ndarray

    def value_at(self, t_s: float, out: np.ndarray) -> np.ndarray:
        out[...] = self.value_rad_s
        return out


@dataclass(frozen=True, kw_only=True, slots=True)
class SineReference:
    """``r_i(t) = A_i sin(2 pi f_i t + phi_i)``."""

    amplitude_rad_s: np.ndarray
    frequency_hz: np.ndarray
    phase_rad: np.ndarray

    def value_at(self, t_s: float, out: np.ndarray) -> np.ndarray:
        np.multiply(self.frequency_hz, 2.0 * math.pi * t_s, out=out)
        out += self.phase_rad
        np.sin(out, out=out)
        out *= self.amplitude_rad_s
        return out


@dataclass(frozen=True, kw_only=True, slots=True)
class SquareReference:
    """``r_i(t) = +A_i`` while ``floor(2 f_i t)`` is even, else ``-A_i``."""

    amplitude_rad_s: np.ndarray
    frequency_hz: np.ndarray

    def value_at(self, t_s: float, out: np.ndarray) -> np.ndarray:
        if self.amplitude_rad_s.ndim > 1:
            # floor(2 f t) is a whole number n >= 0; n % 2 == 0 exactly when n / 2 is whole.
            half = np.floor(2.0 * self.frequency_hz * t_s) * 0.5
            out[...] = np.where(np.floor(half) == half, self.amplitude_rad_s, -self.amplitude_rad_s)
            return out
        # On Python floats (the same double arithmetic): numpy scalars cost twice as much here.
        amplitudes, frequencies = self.amplitude_rad_s.tolist(), self.frequency_hz.tolist()
        for i, (amplitude, frequency) in enumerate(zip(amplitudes, frequencies, strict=True)):
            out[i] = amplitude if math.floor(2.0 * frequency * t_s) % 2 == 0 else -amplitude
        return out


def sample(reference: Reference, times_s: np.ndarray, n: int) -> np.ndarray:
    """r at each time, shape (len(times_s), n)."""
    values = np.empty((len(times_s), n))
    for row, t_s in zip(values, times_s, strict=True):
        reference.value_at(float(t_s), row)
    return values


def stack_references(references: Sequence[Reference]) -> Reference:
    """One reference of C members (arrays (C, n)) from C references of the same type."""
    first = references[0]
    kind = type(first)
    if any(type(reference) is not kind for reference in references):
        raise ValueError(f"references: expected one type, found {sorted({type(r).__name__ for r in references})}")
    fields = {name: np.array([getattr(reference, name) for reference in references])
              for name in first.__dataclass_fields__}  # type: ignore[attr-defined]
    return kind(**fields)
