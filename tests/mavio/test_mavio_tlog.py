"""Tests for mavio.tlog: round trips through our reader, pymavlink and mavlogdump."""

from __future__ import annotations

import collections
import gc
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from pymavlink import mavutil

import mavio.tlog
from mavio.codec import MavlinkCodec
from mavio.errors import TlogPathError
from mavio.tlog import FLUSH_INTERVAL_S, TlogWriter, read_tlog

REPO_ROOT = Path(__file__).resolve().parents[2]
FLIGHTS = REPO_ROOT / "tests" / "data" / "flights"  # provenance in tests/data/README.md
ARDUCOPTER_LOGS = ("arducopter-quad-2018-09-17.tlog", "arducopter-quad-2018-09-25.tlog")
T0_US = 1_700_000_000_123_456


def sample_packets() -> list[bytes]:
    codec = MavlinkCodec(1, 1)
    mav = codec.mav
    return [
        codec.encode(mav.heartbeat_encode(2, 3, 81, 4, 3)),
        codec.encode(mav.attitude_encode(1000, 0.1, -0.2, 1.5, 0.01, 0.02, 0.03)),
        codec.encode(mav.statustext_encode(6, b"armed")),
        codec.encode(mav.attitude_encode(1020, 0.2, -0.1, 1.4, 0.0, 0.0, 0.0)),
    ]


def write_sample(path: Path) -> tuple[list[bytes], list[int]]:
    packets = sample_packets()
    times_us = [T0_US + 20_000 * i for i in range(len(packets))]
    with TlogWriter(path) as writer:
        for packet, time_us in zip(packets, times_us, strict=True):
            writer.write(packet, time_us)
    return packets, times_us


def flight_log(name: str) -> Path:
    path = FLIGHTS / name
    if not path.is_file():
        pytest.fail(f"test log {path} is missing from the checkout")
    return path


@pytest.mark.timeout(20)
def test_round_trip_with_read_tlog(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    packets, times_us = write_sample(path)
    assert path.stat().st_size == sum(8 + len(p) for p in packets)

    records = list(read_tlog(path))
    assert [t for t, _ in records] == times_us
    assert [m.get_type() for _, m in records] == ["HEARTBEAT", "ATTITUDE", "STATUSTEXT", "ATTITUDE"]
    heartbeat, attitude = records[0][1], records[1][1]
    assert (heartbeat.type, heartbeat.autopilot, heartbeat.base_mode) == (2, 3, 81)
    assert attitude.time_boot_ms == 1000
    assert attitude.yaw == pytest.approx(1.5)
    assert records[2][1].text == "armed"
    assert [bytes(m.get_msgbuf()) for _, m in records] == packets  # the stored bytes, unchanged


@pytest.mark.timeout(20)
def test_round_trip_with_pymavlink(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    _, times_us = write_sample(path)
    connection = mavutil.mavlink_connection(str(path))
    try:
        msgs = []
        while (msg := connection.recv_match()) is not None:
            msgs.append(msg)
    finally:
        connection.close()
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "ATTITUDE", "STATUSTEXT", "ATTITUDE"]
    assert [round(m._timestamp * 1e6) for m in msgs] == times_us
    assert msgs[3].roll == pytest.approx(0.2)


@pytest.mark.timeout(60)
def test_mavlogdump_reads_our_log(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    write_sample(path)
    script = shutil.which("mavlogdump.py") or str(Path(sys.executable).parent / "mavlogdump.py")
    result = subprocess.run(
        [sys.executable, script, str(path)], capture_output=True, text=True, timeout=50, check=True
    )
    lines = result.stdout.splitlines()
    assert sum("ATTITUDE {" in line for line in lines) == 2
    assert sum("HEARTBEAT {" in line for line in lines) == 1
    assert any("STATUSTEXT {" in line and "armed" in line for line in lines)
    assert time.strftime("%Y-%m-%d", time.localtime(T0_US / 1e6)) in result.stdout


@pytest.mark.timeout(20)
def test_reader_skips_bad_data(tmp_path: Path) -> None:
    packets = sample_packets()
    corrupted = bytearray(packets[1])
    corrupted[-2] ^= 0xFF  # CRC
    stamp = (T0_US).to_bytes(8, "big")
    path = tmp_path / "damaged.tlog"
    path.write_bytes(
        stamp + packets[0]
        + b"\x00\xfd\xfe garbage \xfd"
        + stamp + bytes(corrupted)
        + stamp + packets[2]
        + stamp + packets[3][:-5]  # truncated tail
    )
    assert [m.get_type() for _, m in read_tlog(path)] == ["HEARTBEAT", "STATUSTEXT"]
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    assert list(read_tlog(empty)) == []


@pytest.mark.timeout(20)
@pytest.mark.filterwarnings("ignore::ResourceWarning")  # pymavlink leaves the file open when it fails
def test_pymavlink_cannot_read_damaged_logs(tmp_path: Path) -> None:
    """The reason read_tlog exists (its docstring). When this test fails, pymavlink may read
    damaged logs now: reconsider mavio.tlog.read_tlog."""
    packets = sample_packets()
    stamp = (T0_US).to_bytes(8, "big")
    truncated = tmp_path / "truncated.tlog"  # what a power cut leaves
    truncated.write_bytes(stamp + packets[0] + stamp + packets[2] + stamp + packets[3][:-5])
    garbage = tmp_path / "garbage.tlog"
    garbage.write_bytes(stamp + packets[0] + b"\x00\xfd\xfe garbage \xfd" + stamp + packets[2])
    for path in (truncated, garbage):
        assert [m.get_type() for _, m in read_tlog(path)] == ["HEARTBEAT", "STATUSTEXT"]
    with pytest.raises(AttributeError):
        mavutil.mavlink_connection(str(truncated))
    connection = mavutil.mavlink_connection(str(garbage))
    types = []
    while (msg := connection.recv_match()) is not None:
        types.append(msg.get_type())
    connection.close()
    assert "STATUSTEXT" not in types, "pymavlink now resynchronises after stray bytes"
    gc.collect()  # the file pymavlink leaked is closed here, under this test's warning filter


@pytest.mark.timeout(20)
def test_writer_default_time_flush_and_append(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    clock = SimpleNamespace(monotonic_s=100.0)
    fake_time = SimpleNamespace(time_ns=lambda: T0_US * 1000 + 789, monotonic=lambda: clock.monotonic_s)
    monkeypatch.setattr(mavio.tlog, "time", fake_time)
    packet = sample_packets()[0]
    path = tmp_path / "live.tlog"

    writer = TlogWriter(path)
    writer.write(packet)
    assert path.stat().st_size == 0  # buffered, interval not elapsed
    clock.monotonic_s += FLUSH_INTERVAL_S
    writer.write(packet)
    assert path.stat().st_size == 2 * (8 + len(packet))
    writer.write(packet)
    writer.flush()
    assert path.stat().st_size == 3 * (8 + len(packet))
    writer.close()
    writer.close()  # idempotent

    with TlogWriter(path) as again:
        again.write(packet, T0_US + 1)
    assert [t for t, _ in read_tlog(path)] == [T0_US] * 3 + [T0_US + 1]


def test_writer_missing_directory_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "no" / "such" / "dir" / "x.tlog"
    with pytest.raises(TlogPathError, match="no/such/dir") as info:
        TlogWriter(path)
    assert isinstance(info.value, ValueError)
    assert str(path) in str(info.value)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ARDUCOPTER_LOGS)
def test_arducopter_logs_match_pymavlink(name: str) -> None:
    path = flight_log(name)
    ours = collections.Counter()
    times_us = []
    for time_us, msg in read_tlog(path):
        ours[msg.get_type()] += 1
        times_us.append(time_us)
    assert ours["ATTITUDE"] > 0
    assert times_us == sorted(times_us) and times_us[0] > 1_500_000_000_000_000

    reference = collections.Counter()
    connection = mavutil.mavlink_connection(str(path))
    try:
        while (msg := connection.recv_match()) is not None:
            reference[msg.get_type()] += 1
    finally:
        connection.close()
    assert ours == reference
