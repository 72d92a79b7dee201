"""The results table: one row per case, Parquet (pyarrow) or CSV when pyarrow is absent.

A table is a ``dict`` of equal-length 1-D numpy arrays, column name -> values.
Files are written atomically (temporary file, then rename), so an interrupted
campaign leaves whole chunk files or none.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

Table = dict[str, np.ndarray]


def have_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def table_suffix() -> str:
    return ".parquet" if have_pyarrow() else ".csv"


def write_table(table: Table, path: Path) -> None:
    """Write ``table`` to ``path`` (``.parquet`` or ``.csv``) atomically."""
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    if path.suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.table({name: np.asarray(values) for name, values in table.items()}), temporary)
    else:
        with temporary.open("w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(list(table))
            for row in zip(*table.values(), strict=True):
                writer.writerow([repr(float(v)) if isinstance(v, np.floating) else v for v in row])
    os.replace(temporary, path)


def read_table(path: Path) -> Table:
    """Columns of a table written by :func:`write_table` (CSV: numbers where every value parses)."""
    path = Path(path)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return {name: column.to_numpy(zero_copy_only=False) for name, column in
                zip(pq.read_table(path).column_names, pq.read_table(path).columns, strict=True)}
    with path.open(newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    table: Table = {}
    for i, name in enumerate(rows[0]):
        values = [row[i] for row in rows[1:]]
        table[name] = _parse_column(values)
    return table


def _parse_column(values: list[str]) -> np.ndarray:
    if values and all(v in ("True", "False") for v in values):
        return np.array([v == "True" for v in values])
    try:
        integers = [int(v) for v in values]
    except ValueError:
        pass
    else:
        return np.array(integers, dtype=np.int64)
    try:
        return np.array([float(v) for v in values])
    except ValueError:
        return np.array(values)


def concatenate(tables: Sequence[Table]) -> Table:
    """Rows of ``tables`` one after another, then sorted by ``case``."""
    joined = {name: np.concatenate([t[name] for t in tables]) for name in tables[0]}
    order = np.argsort(joined["case"], kind="stable")
    return {name: values[order] for name, values in joined.items()}


def summary_rows(table: Table) -> list[dict[str, object]]:
    """One row per (vehicle, model, allocation form, allocator, feedback law): counts and error statistics."""
    keys = list(zip(table["vehicle"].tolist(), table["model"].tolist(), table["allocation_axes"].tolist(),
                    table["allocator"].tolist(), table["feedback"].tolist(), strict=True))
    rows = []
    for key in sorted(set(keys)):
        mask = np.array([k == key for k in keys])
        rms = table["rms_error_rad_s"][mask]
        recovery = table["recovery_time_s"][mask]
        rows.append({
            "vehicle": key[0], "model": key[1], "axes": key[2], "allocator": key[3], "feedback": key[4],
            "cases": int(mask.sum()),
            "rms_median_rad_s": float(np.nanmedian(rms)) if np.isfinite(rms).any() else float("nan"),
            "rms_p95_rad_s": float(np.nanpercentile(rms, 95)) if np.isfinite(rms).any() else float("nan"),
            "within_bounds": float(np.mean(table["within_bounds"][mask])),
            "recovered": float(np.mean(np.isfinite(recovery))),
            "recovery_median_s": float(np.nanmedian(recovery)) if np.isfinite(recovery).any() else float("nan"),
        })
    return rows


def format_summary(rows: list[dict[str, object]]) -> str:
    header = (f"{'vehicle':<17} {'model':<10} {'axes':<18} {'allocator':<14} {'feedback':<15} {'cases':>6} "
              f"{'rms med':>9} {'rms p95':>9} {'in bounds':>9} {'recovered':>9} {'rec med s':>9}")
    lines = [header, "-" * len(header)]
    for row in rows:
        lines.append(
            f"{row['vehicle']!s:<17} {row['model']!s:<10} {row['axes']!s:<18} {row['allocator']!s:<14} "
            f"{row['feedback']!s:<15} {row['cases']:>6} {row['rms_median_rad_s']:>9.4g} {row['rms_p95_rad_s']:>9.4g} "
            f"{row['within_bounds']:>9.1%} {row['recovered']:>9.1%} {row['recovery_median_s']:>9.3g}"
        )
    lines.append("(rms: RMS of ||x - x_r|| in rad/s, median and 95th percentile over the cases)")
    return "\n".join(lines)
