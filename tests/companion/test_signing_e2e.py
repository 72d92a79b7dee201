"""Signed flight against the signed stub (separate process, loopback UDP) while a spoofer attacks."""

from __future__ import annotations

import asyncio
import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import AutopilotSelector, ServiceConfig, SigningConfig
from companion.service import RunLimits, Service
from mavio.codec import MavlinkCodec
from mavio.signing import SigningGuard
from mavio.transport import open_link
from mixers.scenario import load_scenario

PYTHON = sys.executable
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
PASSPHRASE = b"correct horse battery staple"


def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "mavlink.key"
    path.write_bytes(PASSPHRASE + b"\n")
    path.chmod(0o600)
    return path


def autopilot_packets(codec: MavlinkCodec, k: int) -> list[bytes]:
    """A heartbeat and a wild ATTITUDE with the autopilot's ids 1/1, newer than any real sample."""
    return [codec.encode(codec.mav.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)),
            codec.encode(codec.mav.attitude_encode(10_000_000 + k, 0, 0, 0, 20.0, -20.0, 20.0))]


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_with_signing_the_spoofer_gets_nothing_and_every_forgery_is_refused(tmp_path: Path) -> None:
    key = key_file(tmp_path)
    scenario = load_scenario("paper")
    # No autopilot.system_id: with signing required, the first *signed* heartbeat locks.
    config = ServiceConfig(scenario="paper", connect="udpin://127.0.0.1:0",
                           autopilot=AutopilotSelector(system_id=None),
                           signing=SigningConfig(key_file=key))
    service = Service(config, scenario, limits=RunLimits(duration_s=30.0))
    to_spoofer: list[bytes] = []
    real_key = hashlib.sha256(PASSPHRASE).digest()

    async def body() -> None:
        while service.link is None or service.link.local_address is None:
            await asyncio.sleep(0.01)
        port = service.link.local_address[1]
        unsigned = MavlinkCodec(1, 1, dialect="ardupilotmega")
        wrong_key = MavlinkCodec(1, 1, dialect="ardupilotmega",
                                 signing=SigningGuard(hashlib.sha256(b"guess").digest()))
        # captured a second ago on the autopilot's link id 9 (e.g. its telemetry radio)
        other_link = MavlinkCodec(1, 1, dialect="ardupilotmega",
                                  signing=SigningGuard(real_key, link_id=9, clock=lambda: time.time() - 1.0))
        stale = MavlinkCodec(1, 1, dialect="ardupilotmega",
                             signing=SigningGuard(real_key, link_id=3, clock=lambda: 1_700_000_000.0))
        spoofer = await open_link(f"udpout://127.0.0.1:{port}", on_bytes=lambda data, _: to_spoofer.append(data))
        # The spoofer is there first, before the real autopilot's first heartbeat ...
        for k in range(50):
            for packet in autopilot_packets(unsigned, k) + autopilot_packets(wrong_key, k):
                spoofer.send(packet)
            await asyncio.sleep(0.002)
        stub = await asyncio.create_subprocess_exec(
            PYTHON, "-m", "sitl_stub", "--scenario", "paper", "--connect", f"udpout://127.0.0.1:{port}",
            "--lockstep", "--signing-key", str(key), stdout=asyncio.subprocess.DEVNULL, env=ENV)
        try:
            # ... and keeps going while the vehicle flies, and after it falls silent.
            k = 50
            while service.loop.counters.commands < 300:
                for packet in autopilot_packets(unsigned, k) + autopilot_packets(wrong_key, k):
                    spoofer.send(packet)
                k += 1
                await asyncio.sleep(0.005)
            # A genuine-key packet stolen from another link of the autopilot, and one from the past
            # (a minute behind the companion's clock): both refused; neither gets the stream.
            spoofer.send(other_link.encode(other_link.mav.heartbeat_encode(
                mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)))
            spoofer.send(stale.encode(stale.mav.heartbeat_encode(
                mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)))
            stub.send_signal(signal.SIGTERM)
            await stub.wait()
            silent_since = asyncio.get_running_loop().time()
            while asyncio.get_running_loop().time() - silent_since < 4.0:  # beyond the relock window
                for packet in autopilot_packets(unsigned, k) + autopilot_packets(wrong_key, k):
                    spoofer.send(packet)
                k += 1
                await asyncio.sleep(0.005)
        finally:
            if stub.returncode is None:
                stub.send_signal(signal.SIGTERM)
                await stub.wait()
            await spoofer.close()
            service.stop()

    async def main() -> None:
        task = asyncio.create_task(service.run())
        await body()
        await task

    asyncio.run(main())
    summary = service.summary()
    refused = summary["refused_packets"]
    assert to_spoofer == [], "not one packet (heartbeat, health, command) to the spoofer"
    assert service.loop.autopilot == (1, 1) and service.identity.relocks == 0
    assert service.loop.counters.commands >= 300
    assert service.loop.counters.skipped == 0, "no spoofed sample reached the loop"
    assert refused["unsigned"] > 300 and refused["bad_signature"] > 300
    assert refused["cross_link"] == 1 and refused["too_old"] == 1
    print(f"refused by kind: {refused}; commands {service.loop.counters.commands}")


def udp_port_bound(port: int) -> bool:
    """Whether some process has a UDP socket bound to ``port`` (Linux /proc/net/udp)."""
    wanted = f":{port:04X}"
    return any(line.split()[1].endswith(wanted) for line in Path("/proc/net/udp").read_text().splitlines()[1:])


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_signed_flight_through_mavproxy_with_the_same_passphrase(tmp_path: Path) -> None:
    key = key_file(tmp_path)
    summary_path = tmp_path / "summary.json"
    companion = subprocess.Popen(
        [PYTHON, "-m", "companion", "run", "--scenario", "paper", "--connect", "udpin://127.0.0.1:0",
         "--max-steps", "600", "--summary-json", str(summary_path), "--signing-key", str(key)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    started: list[subprocess.Popen] = [companion]
    try:
        assert companion.stdout is not None
        line = companion.stdout.readline()
        assert "listening on" in line, line
        companion_port = int(line.rsplit(":", 1)[1])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            master_port = probe.getsockname()[1]
        proxy = subprocess.Popen(
            [str(Path(PYTHON).parent / "mavproxy.py"), f"--master=udpin:127.0.0.1:{master_port}",
             f"--out=udpout:127.0.0.1:{companion_port}", "--non-interactive", "--nowait",
             f"--state-basedir={tmp_path}", "--default-modules=signing", "--streamrate=-1",
             f"--cmd=signing key {PASSPHRASE.decode()}"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, cwd=tmp_path,
            env={**ENV, "MAVLINK20": "1"})
        started.append(proxy)
        deadline = time.monotonic() + 30.0
        while not udp_port_bound(master_port):  # MAVProxy's master socket, bound after its start-up
            assert proxy.poll() is None and time.monotonic() < deadline, "MAVProxy did not bind its master port"
            time.sleep(0.05)
        stub = subprocess.Popen(
            [PYTHON, "-m", "sitl_stub", "--scenario", "paper", "--connect", f"udpout://127.0.0.1:{master_port}",
             "--lockstep", "--signing-key", str(key)], stdout=subprocess.DEVNULL, env=ENV)
        started.append(stub)
        assert companion.wait(timeout=120) == 0, companion.stderr.read() if companion.stderr else ""
    finally:
        for process in reversed(started):
            if process.poll() is None:
                process.terminate()
                try:
                    process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()
        for stream in (companion.stdout, companion.stderr):
            if stream is not None:
                stream.close()
    summary = json.loads(summary_path.read_text())
    # Lockstep: the stub stepped only on commands it accepted, signed by the companion and
    # passed on by MAVProxy; the companion accepted the stub's signatures MAVProxy forwarded.
    # (MAVProxy forwards already-signed packets as they are; that its own key agrees with ours
    # is shown by tests/sitl_stub/test_peers.py (signed), where it signs what it forwards.)
    assert summary["counters"]["commands"] == 600
    assert summary["refused_packets"]["bad_signature"] == 0 and summary["refused_packets"]["replay"] == 0
    print(f"through MAVProxy, signed: refused {summary['refused_packets']}")
