"""CSV logs (``.csv``, ``.csv.gz``) with a column map (``--map MAP.yaml``)::

    time: timestamp                  # column of the sample time
    time_unit: ms                    # s | ms | us
    rates: [controller.r_roll, controller.r_pitch, -controller.r_yaw]   # p, q, r in rad/s, body FRD
    motors: [m1, m2, m3, m4]         # the frame's motor order
    motor_range: [0, 65535]          # command of zero and of full thrust
    motor_thrust: linear             # linear | quadratic: how a command becomes thrust
    specific_force_z: -controller.accelz   # optional, body FRD z (about -g in hover)
    specific_force_unit: g           # m_s2 | g

A leading ``-`` on a rate or specific-force column flips its sign (a body frame with y left and z up
becomes FRD by flipping q or r and z). One row per sample; the motor columns are the commands in force
from that row's time to the next. Empty cells are missing values.
"""

from __future__ import annotations

import csv
import gzip
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mixers.errors import ConfigError
from mixers.fields import Section, load_yaml_mapping
from mixers.geometry import GRAVITY_M_S2

from .log import MOTOR_THRUST_MODELS, FlightLog, LogError, checked_flight

TIME_UNITS_S = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
FORCE_UNITS_M_S2 = {"m_s2": 1.0, "g": GRAVITY_M_S2}


@dataclass(frozen=True, kw_only=True, slots=True)
class ColumnMap:
    """A parsed ``--map`` file (module docstring); column names keep their leading ``-``."""

    time: str
    time_unit_s: float
    rates: tuple[str, str, str]
    motors: tuple[str, ...]
    motor_range: tuple[float, float]
    motor_thrust: str
    specific_force_z: str | None
    specific_force_unit_m_s2: float


def load_column_map(path: str | Path) -> ColumnMap:
    """Read and check a map file; a :class:`ConfigError` names the key and the value."""
    where = f"map '{path}'"
    s = Section(load_yaml_mapping(path, "map"), where)
    time = s.string("time")
    unit = s.string("time_unit", choices=tuple(TIME_UNITS_S))
    rates = _names(s.sequence("rates"), f"{where}.rates")
    if len(rates) != 3:
        raise ConfigError(f"{where}.rates: expected 3 columns [P, Q, R], found {len(rates)}")
    motors = _names(s.sequence("motors"), f"{where}.motors")
    if not motors:
        raise ConfigError(f"{where}.motors: at least one motor column is needed")
    low, high = s.vector("motor_range", length=2)
    if not high > low:
        raise ConfigError(f"{where}.motor_range: expected [LOW, HIGH] with HIGH > LOW, found [{low:g}, {high:g}]")
    thrust = s.string("motor_thrust", choices=MOTOR_THRUST_MODELS)
    force = s.string("specific_force_z", None)
    force_unit = s.string("specific_force_unit", "m_s2", choices=tuple(FORCE_UNITS_M_S2))
    s.finish()
    return ColumnMap(time=time, time_unit_s=TIME_UNITS_S[unit], rates=(rates[0], rates[1], rates[2]),
                     motors=tuple(motors), motor_range=(float(low), float(high)), motor_thrust=thrust,
                     specific_force_z=force, specific_force_unit_m_s2=FORCE_UNITS_M_S2[force_unit])


def _names(items: list[object], where: str) -> list[str]:
    for i, item in enumerate(items):
        if not isinstance(item, str) or not item.lstrip("-"):
            raise ConfigError(f"{where}[{i}]: expected a column name, found {item!r}")
    return [str(item) for item in items]


class CsvReader:
    """A CSV log read through a :class:`ColumnMap`."""

    name = "csv"

    def __init__(self, column_map: ColumnMap) -> None:
        self.map = column_map

    def read(self, path: Path, *, motor_count: int) -> FlightLog:
        m = self.map
        if len(m.motors) != motor_count:
            raise LogError(f"{path}: the map names {len(m.motors)} motor columns, the frame has {motor_count} motors")
        header, rows = _read_table(path)
        index = {name: i for i, name in enumerate(header)}
        wanted = [m.time, *m.rates, *m.motors, *([m.specific_force_z] if m.specific_force_z else [])]
        columns: dict[str, np.ndarray] = {}
        for spec in wanted:
            name = spec[1:] if spec.startswith("-") else spec
            if name not in index:
                raise LogError(f"{path}: column '{name}' (from the map) is not in the header")
            column = _numbers(rows, index[name], path, name)
            columns[spec] = -column if spec.startswith("-") else column
        low, high = m.motor_range
        motors = (np.column_stack([columns[c] for c in m.motors]) - low) / (high - low)
        force = None
        if m.specific_force_z is not None:
            force = columns[m.specific_force_z] * m.specific_force_unit_m_s2
        return checked_flight(
            path=path, format=self.name, t_s=columns[m.time] * m.time_unit_s,
            rates_rad_s=np.column_stack([columns[c] for c in m.rates]), motors_norm=motors,
            motor_thrust=m.motor_thrust, specific_force_z_m_s2=force,
            sources={"rates": f"columns {', '.join(m.rates)}", "outputs": f"columns {', '.join(m.motors)}",
                     "specific_force": m.specific_force_z or "none"},
            rates_field=f"column '{m.rates[0].lstrip('-')}'",
        )


def _read_table(path: Path) -> tuple[list[str], list[list[str]]]:
    opener = gzip.open if path.name.endswith(".gz") else open
    try:
        with opener(path, "rb") as raw:
            text = io.TextIOWrapper(raw, encoding="utf-8", newline="")
            table = list(csv.reader(text))
    except (UnicodeDecodeError, gzip.BadGzipFile, EOFError, csv.Error) as exc:
        raise LogError(f"{path}: not a readable CSV file ({exc})") from None
    if not table:
        raise LogError(f"{path}: empty file, no header row")
    return [name.strip() for name in table[0]], table[1:]


def _numbers(rows: list[list[str]], column: int, path: Path, name: str) -> np.ndarray:
    values = np.full(len(rows), np.nan)
    for r, row in enumerate(rows):
        cell = row[column].strip() if column < len(row) else ""
        if not cell:
            continue
        try:
            values[r] = float(cell)
        except ValueError:
            raise LogError(f"{path}: line {r + 2}, column '{name}': {cell!r} is not a number") from None
    return values
