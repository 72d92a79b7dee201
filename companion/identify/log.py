"""What every log reader hands the estimator: one flight as SI arrays, and the reader interface.

A reader turns a file of its format into a :class:`FlightLog`; it converts units and axes at
this boundary (body FRD, rad/s, m/s^2, commands normalised to 0..1 of the motor range), so the
estimator sees one shape whatever the autopilot. Missing or unusable content is a
:class:`LogError`, one line naming the file, the field and the value (``companion identify``
exits 2 with it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from mixers.errors import ConfigError

#: How a normalised motor command c in 0..1 becomes thrust: ``linear`` T = c T_max (the SITL stub,
#: ArduPilot with MOT_THST_EXPO linearising, PX4's THR_MDL_FAC 0), ``quadratic`` T = c^2 T_max (a
#: command proportional to rotor speed).
MOTOR_THRUST_MODELS = ("linear", "quadratic")


class LogError(ConfigError):
    """A log lacks what identification needs, or holds a value that cannot be read (exit 2)."""


@dataclass(frozen=True, kw_only=True, slots=True)
class FlightLog:
    """One flight, resampled onto the rate samples.

    Attributes
    ----------
    path : Path
    format : str                     reader name (``csv``, ``tlog``, ``ulog``, ``dataflash``)
    t_s : (N,)                       time of each rate sample (s), increasing
    rates_rad_s : (N, 3)             body rates p, q, r (rad/s, FRD)
    motors_norm : (N, l)             command of each motor in force from t_s[k] to t_s[k+1], in 0..1 of
                                     its range (values outside: a request the mixer clipped);
                                     NaN where the log has no output for that sample
    motor_thrust : str               one of :data:`MOTOR_THRUST_MODELS`
    specific_force_z_m_s2 : (N,) or None
                                     body-z specific force (about -g in hover), NaN where missing
    sources : dict                   which log fields gave rates, outputs and specific force
    """

    path: Path
    format: str
    t_s: np.ndarray
    rates_rad_s: np.ndarray
    motors_norm: np.ndarray
    motor_thrust: str
    specific_force_z_m_s2: np.ndarray | None
    sources: dict[str, str]

    @property
    def motor_count(self) -> int:
        return int(self.motors_norm.shape[1])

    @property
    def rate_hz(self) -> float:
        """Median sample rate of the rates (Hz)."""
        return 1.0 / float(np.median(np.diff(self.t_s)))


class LogReader(Protocol):
    """One file format: ``read`` returns the flight with ``motor_count`` motors (the frame's)."""

    name: str

    def read(self, path: Path, *, motor_count: int) -> FlightLog: ...


def nearest_samples(t_s: np.ndarray, t_values_s: np.ndarray, values: np.ndarray, *, tolerance_s: float) -> np.ndarray:
    """``values`` (M, ...) at the times ``t_s`` (N,): the row stamped nearest each time, NaN where none
    lies within ``tolerance_s`` (outputs and rates come from different messages; no interpolation, so
    a sample is never paired with an output it did not fly with)."""
    order = np.argsort(t_values_s, kind="stable")
    t_values_s, values = t_values_s[order], values[order]
    out = np.full((t_s.size, *values.shape[1:]), np.nan)
    if t_values_s.size == 0:
        return out
    last = t_values_s.size - 1
    after = np.clip(np.searchsorted(t_values_s, t_s), 0, last)
    before = np.clip(after - 1, 0, last)
    pick = np.where(np.abs(t_values_s[after] - t_s) < np.abs(t_values_s[before] - t_s), after, before)
    close = np.abs(t_values_s[pick] - t_s) <= tolerance_s
    out[close] = values[pick[close]]
    return out


def checked_flight(*, path: Path, format: str, t_s: np.ndarray, rates_rad_s: np.ndarray, motors_norm: np.ndarray,
                   motor_thrust: str, specific_force_z_m_s2: np.ndarray | None, sources: dict[str, str],
                   rates_field: str) -> FlightLog:
    """A :class:`FlightLog` after the checks every reader shares: time increasing, enough samples."""
    t_s = np.asarray(t_s, dtype=float)
    order = np.argsort(t_s, kind="stable")
    t_s = t_s[order]
    keep = np.concatenate([[True], np.diff(t_s) > 0.0])  # repeated stamps: the first sample only
    order = order[keep]
    t_s = t_s[keep]
    if t_s.size < 2:
        raise LogError(f"{path}: {rates_field}: {t_s.size} sample(s), identification needs a flight of rates")
    return FlightLog(
        path=path, format=format, t_s=t_s, rates_rad_s=np.asarray(rates_rad_s, dtype=float)[order],
        motors_norm=np.asarray(motors_norm, dtype=float)[order], motor_thrust=motor_thrust,
        specific_force_z_m_s2=None if specific_force_z_m_s2 is None
        else np.asarray(specific_force_z_m_s2, dtype=float)[order],
        sources=sources,
    )
