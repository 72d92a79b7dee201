"""MAVProxy 1.8.75 with the same passphrase talks to the signed stub both ways."""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavio.codec import MavlinkCodec
from mavio.signing import SigningGuard
from mavio.transport import open_link
from mixers.scenario import load_scenario
from sitl_stub.endpoint import StubEndpoint
from sitl_stub.vehicle import Vehicle, VehicleConfig

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
PASSPHRASE = "shared-secret-for-the-test"


def free_udp_port() -> int:
    """A port free right now (MAVProxy needs a number to listen on)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.timeout(60)
@pytest.mark.slow
def test_mavproxy_with_the_same_passphrase_interoperates_with_the_signed_stub(tmp_path: Path) -> None:
    if not MAVPROXY.exists():
        pytest.fail(f"{MAVPROXY} not installed: pip install --no-deps MAVProxy && pip install pynmeagps defusedxml")
    key = hashlib.sha256(PASSPHRASE.encode()).digest()  # what `signing key PASSPHRASE` derives

    async def scenario_run() -> None:
        ground = MavlinkCodec(255, 190)  # unsigned, behind MAVProxy's --out
        received: list[Any] = []
        arrived = asyncio.Event()

        def on_bytes(data: bytes, source: object) -> None:
            received.extend(ground.parse(data))
            arrived.set()

        async def wait_for(kind: str, timeout_s: float) -> Any:
            async with asyncio.timeout(timeout_s):
                while True:
                    for msg in received:
                        if msg.get_type() == kind:
                            return msg
                    assert proxy.returncode is None, f"mavproxy.py exited with {proxy.returncode}"
                    arrived.clear()
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(arrived.wait(), 0.5)

        master_port = free_udp_port()
        async with await open_link("udpin://127.0.0.1:0", on_bytes=on_bytes) as client:
            proxy = await asyncio.create_subprocess_exec(
                str(MAVPROXY), f"--master=udpin:127.0.0.1:{master_port}",
                f"--out=udpout:127.0.0.1:{client.local_address[1]}", f"--cmd=signing key {PASSPHRASE}",
                "--non-interactive", f"--state-basedir={tmp_path}",
                cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                env={**os.environ, "MAVLINK20": "1"},
            )
            vehicle = Vehicle(load_scenario("paper"), VehicleConfig())
            guard = SigningGuard(key)
            endpoint = await StubEndpoint.open(vehicle, f"udpout://127.0.0.1:{master_port}", signing=guard)
            task = asyncio.create_task(endpoint.run())
            try:
                attitude = await wait_for("ATTITUDE", 20.0)  # MAVProxy accepted the stub's signed packets
                assert attitude.get_srcSystem() == 1
                received.clear()
                client.send(ground.encode(mavlink.MAVLink_param_set_message(
                    1, 1, b"SIM_MOT2_EFF", 0.25, mavlink.MAV_PARAM_TYPE_REAL32)))
                reply = await wait_for("PARAM_VALUE", 5.0)  # MAVProxy signed what it forwarded
                assert (reply.param_id, reply.param_value) == ("SIM_MOT2_EFF", 0.25)
                assert vehicle.effectiveness[1] == 0.25
                assert guard.refused["bad_signature"] == 0 and guard.refused["replay"] == 0
            finally:
                endpoint.stop()
                await task
                await endpoint.close()
                if proxy.returncode is None:
                    proxy.terminate()
                try:
                    await asyncio.wait_for(proxy.wait(), 10.0)
                except TimeoutError:
                    proxy.kill()
                    await proxy.wait()

    asyncio.run(asyncio.wait_for(scenario_run(), 45.0))
