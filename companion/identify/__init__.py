"""``companion identify``: per-motor effectiveness from a flight log, by the live loop's learner.

One reader per format behind :class:`~companion.identify.log.LogReader` (``csv_reader``,
``tlog_reader``, ``ulog_reader``, ``dataflash_reader``), the replay and its estimate
(``estimator``), the naming rule and the JSON contract (``report``), the plot (``plot``).
Method, assumptions and limits: ``docs/identify.md``.
"""

from __future__ import annotations

from pathlib import Path

from mixers.geometry import Frame

from .estimator import identify, relative
from .log import FlightLog, LogError, LogReader
from .report import Report

__all__ = ["LogError", "Report", "identify_logs", "read_log", "reader_for"]


def reader_for(path: Path, map_path: Path | None) -> LogReader:
    """The reader for ``path`` by its suffix (``.csv``/``.csv.gz`` need ``map_path``)."""
    name = path.name.lower()
    if name.endswith((".csv", ".csv.gz")):
        from .csv_reader import CsvReader, load_column_map

        if map_path is None:
            raise LogError(f"{path}: a CSV log needs --map MAP.yaml (time, rates, motors, motor_range, motor_thrust)")
        return CsvReader(load_column_map(map_path))
    if name.endswith(".tlog"):
        from .tlog_reader import TlogReader

        return TlogReader()
    if name.endswith(".ulg"):
        from .ulog_reader import UlogReader

        return UlogReader()
    if name.endswith(".bin"):
        from .dataflash_reader import DataflashReader

        return DataflashReader()
    raise LogError(f"{path}: unknown log format (expected .ulg, .bin, .tlog, .csv or .csv.gz)")


def read_log(path: Path, *, motor_count: int, map_path: Path | None = None) -> FlightLog:
    """Read ``path`` with the reader its suffix names."""
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    return reader_for(path, map_path).read(path, motor_count=motor_count)


def identify_logs(path: Path, frame: Frame, *, baseline: Path | None = None, map_path: Path | None = None) -> Report:
    """Identify ``path`` against ``frame``'s nominal model, or against the healthy flight ``baseline``."""
    log = read_log(path, motor_count=frame.motor_count, map_path=map_path)
    estimate = identify(log, frame)
    if baseline is None:
        return Report(log=log, estimate=estimate, baseline_log=None, baseline=None,
                      effectiveness=estimate.effectiveness, uncertainty=estimate.uncertainty, frame=frame.name)
    baseline_log = read_log(baseline, motor_count=frame.motor_count, map_path=map_path)
    reference = identify(baseline_log, frame)
    ratio, spread = relative(estimate, reference)
    return Report(log=log, estimate=estimate, baseline_log=baseline_log, baseline=reference,
                  effectiveness=ratio, uncertainty=spread, frame=frame.name)
