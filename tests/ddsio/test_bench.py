"""The receive-latency benchmark runs and prints its table; no timing is asserted (figures vary by machine)."""

from __future__ import annotations

import math

import pytest

from ddsio.bench import LatencyResult, format_table, run_benchmark
from ddsio.errors import DdsConfigError


def test_table_reports_the_added_median():
    results = [LatencyResult("waitset", 100.0, 150, 100, 120.0, 150.0, 200.0, 300.0, 0.8),
               LatencyResult("asyncio", 100.0, 150, 100, 170.0, 240.0, 400.0, 500.0, 1.2)]
    table = format_table(results)
    assert "added by the asyncio hand-off at 100 Hz: 50 us (p50)" in table
    assert len(table.splitlines()) == 4


def test_bad_arguments_are_named():
    with pytest.raises(DdsConfigError, match="rate 0 Hz"):
        run_benchmark(rates_hz=(0,))
    with pytest.raises(DdsConfigError, match="duration -1 s"):
        run_benchmark(rates_hz=(100,), duration_s=-1)


@pytest.mark.slow
def test_benchmark_runs_both_ways_between_two_processes(capsys, domain_id):
    results = run_benchmark(rates_hz=(100.0,), duration_s=0.5, domain_id=domain_id)
    assert [r.mode for r in results] == ["waitset", "asyncio"]
    for r in results:
        assert r.sent == 100 and 0 < r.timed <= r.sent - 50 and not math.isnan(r.p50_us)
    assert "added by the asyncio hand-off at 100 Hz" in capsys.readouterr().out
