"""``companion bench``: every key of issue 12 with finite figures, counts that add up.

No timing asserts: the figures are only checked to exist, be finite and be consistent.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.bench.peers import percentile_us, reply_time_usec

ALLOCATOR_SIZES = ("3x6", "4x6", "4x8", "6x12")
ALLOCATOR_KEYS = ("adaptive_us", "pinv_us", "floor_us")
RATES = ("100", "250", "1000")
LOOP_KEYS = ("p50_us", "p99_us", "max_us", "missed", "cpu_percent", "echo_p50_us", "echo_p99_us",
             "echo_cpu_percent", "mavsdk_p50_us", "mavsdk_p99_us", "mavsdk_cpu_percent")
SIM_KEYS = ("linear_x_realtime", "rigid_body_x_realtime", "rigid_body_lockstep_x_realtime")


def encoded_command(time_usec: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    return mavlink.MAVLink_set_actuator_control_target_message(time_usec, 0, 1, 1, [0.0] * 8).pack(mav)


@pytest.mark.parametrize("time_usec", [0, 1, 1_000_000, 2**40 + 7])
def test_reply_time_usec_reads_the_field_pymavlink_wrote(time_usec: int) -> None:
    # time_usec = 0 with all-zero controls: MAVLink 2 trims the payload to one byte.
    assert reply_time_usec(encoded_command(time_usec)) == time_usec


def test_reply_time_usec_ignores_other_messages_and_junk() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    attitude = mavlink.MAVLink_attitude_message(1000, 0, 0, 0, 0, 0, 0).pack(mav)
    assert reply_time_usec(attitude) is None
    assert reply_time_usec(b"\xfd\x00") is None
    assert reply_time_usec(b"\xfe" + encoded_command(5)[1:]) is None


def test_percentile_is_nearest_rank_in_microseconds() -> None:
    values_ns = [1000 * k for k in range(1, 101)]  # 1..100 us
    assert percentile_us(values_ns, 0.50) == 50.0
    assert percentile_us(values_ns, 0.99) == 99.0
    assert percentile_us(values_ns, 1.0) == 100.0
    assert math.isnan(percentile_us([], 0.5))


def test_json_into_a_missing_directory_is_refused_before_running(tmp_path: Path) -> None:
    out = tmp_path / "missing" / "bench.json"
    done = subprocess.run([sys.executable, "-m", "companion", "bench", "--quick", "--json", str(out)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "--json" in done.stderr and "does not exist" in done.stderr
    assert not out.parent.exists()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_quick_bench_writes_every_key_with_finite_figures(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    done = subprocess.run([sys.executable, "-m", "companion", "bench", "--quick", "--json", str(out)],
                          capture_output=True, text=True, timeout=280, check=False)
    assert done.returncode == 0, done.stderr
    assert "companion run" in done.stdout and "bare echo" in done.stdout  # the table
    results = json.loads(out.read_text())

    assert set(results["allocator"]) == set(ALLOCATOR_SIZES)
    for size in ALLOCATOR_SIZES:
        for key in ALLOCATOR_KEYS:
            value = results["allocator"][size][key]
            assert isinstance(value, float) and math.isfinite(value) and value > 0.0, (size, key, value)

    assert set(results["loop"]) == set(RATES)
    for rate in RATES:
        row = results["loop"][rate]
        for key in LOOP_KEYS:
            assert isinstance(row[key], (int, float)) and math.isfinite(row[key]), (rate, key, row[key])
        samples = row["samples"]
        assert samples == round(2.0 * int(rate))  # --quick: 2 s per figure
        assert row["answered"] + row["missed"] == samples
        for prefix in ("echo_", "mavsdk_", "mavsdk_asyncio_"):
            assert 0 <= row[f"{prefix}missed"] <= samples
        for prefix in ("", "echo_", "mavsdk_", "mavsdk_asyncio_"):
            if row[f"{prefix}missed"] < samples:  # percentiles of what was answered, in order
                assert row[f"{prefix}p50_us"] <= row[f"{prefix}p99_us"] <= row[f"{prefix}max_us"]
        assert 0.0 <= row["mavsdk_set_actuator_control_on_wire_percent"] <= 100.0 + 1e-9

    assert set(SIM_KEYS) <= set(results["sim"])
    for key in SIM_KEYS:
        assert math.isfinite(results["sim"][key]) and results["sim"][key] > 0.0

    assert results["machine"]["fastcrc_used_by_pymavlink"] is True
