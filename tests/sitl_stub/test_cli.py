"""The ``sitl-stub`` console script, run as a subprocess."""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

SITL_STUB = Path(sys.executable).parent / "sitl-stub"
START_TIMEOUT_S = 15.0
OPTIONS = ("--scenario", "--connect", "--lockstep", "--duration", "--telemetry-hz", "--highres-imu",
           "--fallback-timeout", "--system-id", "--start-disarmed", "--log-level")


def run_stub(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(SITL_STUB), *args], capture_output=True, text=True, timeout=timeout_s)


@contextmanager
def started_stub(*args: str) -> Iterator[tuple[subprocess.Popen[str], int]]:
    """The stub on udpin port 0 and the port it printed; killed if still running at the end."""
    proc = subprocess.Popen([str(SITL_STUB), "--connect", "udpin://127.0.0.1:0", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # printed and flushed once the socket is bound
        match = re.fullmatch(r"sitl-stub: listening on udpin://127\.0\.0\.1:(\d+)\n", line)
        assert match, f"unexpected first line {line!r}"
        yield proc, int(match.group(1))
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10.0)


class Peer:
    """A blocking UDP MAVLink peer with a receive timeout (the test is not asyncio)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(2.0)
        self.address = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.address)

    def receive(self, kind: str, deadline_s: float = 5.0) -> mavlink.MAVLink_message:
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            for msg in self.mav.parse_buffer(self.sock.recv(4096)) or []:
                if msg.get_type() == kind:
                    return msg
        raise AssertionError(f"no {kind} within {deadline_s} s")


@contextmanager
def peer(port: int) -> Iterator[Peer]:
    p = Peer(port)
    try:
        yield p
    finally:
        p.close()


@pytest.mark.timeout(60)
def test_help_documents_every_option() -> None:
    result = run_stub("--help")
    assert result.returncode == 0
    for option in OPTIONS:
        assert option in result.stdout, option


@pytest.mark.timeout(60)
def test_bad_scenario_key_exits_2_naming_the_key(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("vehicle: paper_hexacopter\nrate_hz: 10\nduration_s: 1\ncolour: red\n"
                    "reference_model: {continuous_A: [[-1, 0, 0], [0, -1, 0], [0, 0, -1]]}\n"
                    "reference: {type: constant, value_deg_s: [1, 1, 1]}\nadaptation: {enabled: false}\n")
    result = run_stub("--scenario", str(path), "--connect", "udpin://127.0.0.1:0")
    assert result.returncode == 2
    assert "'colour'" in result.stderr


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("args", "named"), [
    (("--scenario", "no_such_scenario"), "no_such_scenario"),
    (("--scenario", "paper", "--telemetry-hz", "0"), "--telemetry-hz"),
    (("--scenario", "paper", "--telemetry-hz", "50"), "telemetry_hz"),
    (("--scenario", "paper", "--fallback-timeout", "-1"), "--fallback-timeout"),
    (("--scenario", "paper", "--system-id", "300"), "--system-id"),
    (("--scenario", "paper", "--connect", "udp://127.0.0.1:1"), "--connect"),
])
def test_bad_options_exit_2_naming_them(args: tuple[str, ...], named: str) -> None:
    result = run_stub(*args)
    assert result.returncode == 2
    assert named in result.stderr


@pytest.mark.timeout(60)
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_cleanly_with_exit_0(signum: int) -> None:
    with started_stub("--scenario", "paper", "--highres-imu") as (proc, port), peer(port) as p:
        p.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3))
        assert p.receive("HEARTBEAT").autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert p.receive("HIGHRES_IMU").fields_updated
        proc.send_signal(signum)
        assert proc.wait(timeout=10.0) == 0


@pytest.mark.timeout(60)
def test_lockstep_duration_counts_simulated_seconds_and_exits_0() -> None:
    with started_stub("--scenario", "paper", "--lockstep", "--duration", "0.3", "--system-id", "7") as (proc, port), \
            peer(port) as p:
        p.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3))
        for k in range(3):
            att = p.receive("ATTITUDE")
            assert att.time_boot_ms == k * 100 and att.get_srcSystem() == 7
            p.send(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 7, 1, [0.5] * 8))
        assert proc.wait(timeout=10.0) == 0


@pytest.mark.timeout(60)
def test_real_time_duration_counts_wall_seconds() -> None:
    with started_stub("--scenario", "paper", "--duration", "0.5") as (proc, _):
        start = time.monotonic()
        assert proc.wait(timeout=10.0) == 0
        assert 0.4 < time.monotonic() - start < 5.0
