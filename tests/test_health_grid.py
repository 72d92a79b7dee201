"""The table of ``benchmarks/health_grid.py``: one row per scenario, noise, CG offset and fault; a healthy run
(``--no-fault``) has no failed motor, and JSON lines written before the CG and fault options count as a fault
with the CG at the centre."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def health_grid():
    sys.path.insert(0, str(BENCHMARKS))  # health_grid imports noise_grid as a sibling script
    try:
        yield importlib.import_module("health_grid")
    finally:
        sys.path.remove(str(BENCHMARKS))
        for name in ("health_grid", "noise_grid"):
            sys.modules.pop(name, None)


def case(motor: int, seed: int, estimate: list[float], *, fault: bool = True, cg_offset_m: float | None = 0.0,
         truth: float = 0.65) -> dict:
    expected = [truth if fault and i == motor - 1 else 1.0 for i in range(len(estimate))]
    result = {"scenario": "hex", "motor": motor, "seed": seed, "noise": "outdoor_hover", "estimate": estimate,
              "truth": expected, "error": max(abs(e - t) for e, t in zip(estimate, expected, strict=True)),
              "named": min(range(len(estimate)), key=estimate.__getitem__) == motor - 1 if fault else None}
    if cg_offset_m is not None:  # None: a line from before the options
        result.update(fault=fault, cg_offset_m=cg_offset_m)
    return result


def test_rows_per_offset_and_fault(health_grid) -> None:
    rows = health_grid.summary([
        case(1, 1, [0.66, 1.0, 0.99]),
        case(2, 2, [1.0, 0.58, 1.01], cg_offset_m=None),
        case(1, 1, [0.99, 1.01, 1.0], fault=False, cg_offset_m=0.01),
    ])
    assert rows[2:] == [
        "| hex | outdoor_hover | 0 | yes | 2 | 2 | 1 | 0.070 (0.040) | 0.580-0.660 | 0.990-1.010 | (2, 2, 0.070) |",
        "| hex | outdoor_hover | 0.01 | no | 1 | - | 1 | 0.010 (0.010) | - | 0.990-1.010 | - |",
    ]
