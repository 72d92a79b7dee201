"""Real MAVLink peers against the stub: MAVSDK-Python 4.x as a ground station, MAVProxy as a router."""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import os
import socket
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pymavlink.dialects.v20 import common as mavlink

from mavio.codec import MavlinkCodec
from mavio.signing import SigningGuard
from mavio.transport import open_link
from mixers.design import plant_matrices
from mixers.geometry import effectiveness_matrix
from mixers.plants import LinearRatePlant
from mixers.scenario import load_scenario
from sitl_stub.endpoint import StubEndpoint
from sitl_stub.vehicle import Vehicle, VehicleConfig

MAVPROXY_START_TIMEOUT_S = 20.0  # it imports its default modules first (~0.4 s here)
INITIAL_RATES_RAD_S = (0.1, -0.2, 0.05)


def held_rates_vehicle() -> Vehicle:
    """Paper scenario, real time, disarmed: A = I and u = 0 hold the initial rates exactly."""
    scenario = load_scenario("paper")
    A, B = plant_matrices(scenario.frame.inertia_kg_m2, scenario.period_s)
    plant = LinearRatePlant(A=A, B=B, M=effectiveness_matrix(scenario.frame), x0=np.array(INITIAL_RATES_RAD_S))
    return Vehicle(scenario, VehicleConfig(start_armed=False), plant=plant)


@pytest.mark.timeout(60)
def test_mavsdk_finds_reads_arms_and_injects_a_motor_failure() -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.failure import FailureAsync, FailureType, FailureUnit
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async def scenario_run() -> None:
        vehicle = held_rates_vehicle()
        endpoint = await StubEndpoint.open(vehicle, "udpin://127.0.0.1:0")
        task = asyncio.create_task(endpoint.run())
        port = endpoint.link.local_address[1]
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        try:
            async with Mavsdk(config) as sdk:
                await sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
                system = await sdk.first_autopilot(timeout_s=5.0)
                assert system is not None
                telemetry, action, failure = TelemetryAsync(system), ActionAsync(system), FailureAsync(system)
                try:
                    async with asyncio.timeout(5.0):
                        rates = await anext(telemetry.subscribe_attitude_angular_velocity_body())
                    measured = [rates.roll_rad_s, rates.pitch_rad_s, rates.yaw_rad_s]
                    assert_allclose(measured, INITIAL_RATES_RAD_S, rtol=1e-7)  # float32 on the wire
                    assert not vehicle.armed
                    await asyncio.wait_for(action.arm(), 5.0)
                    assert vehicle.armed
                    await asyncio.wait_for(failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 3), 5.0)
                    assert vehicle.effectiveness[2] == 0.0
                    await asyncio.wait_for(failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OK, 3), 5.0)
                    assert vehicle.effectiveness[2] == 0.7  # the paper scenario's value
                finally:
                    for plugin in (telemetry, action, failure):
                        plugin.destroy()
        finally:
            endpoint.stop()
            await task
            await endpoint.close()

    asyncio.run(asyncio.wait_for(scenario_run(), 40.0))


def free_udp_port() -> int:
    """A port free right now (MAVProxy needs a number to listen on)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


#: MAVProxy's `signing key PASSPHRASE` derives the key sha256(PASSPHRASE), as mavio.signing does.
PASSPHRASE = "shared-secret-for-the-test"


@pytest.mark.timeout(60)
@pytest.mark.slow
@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_mavproxy_routes_telemetry_out_and_parameters_both_ways(tmp_path: Path, mavproxy: list[str],
                                                                signed: bool) -> None:
    """MAVProxy between the stub and a ground client (unsigned behind its --out). Signed: the stub
    signs with the key of MAVProxy's passphrase, so telemetry arriving means MAVProxy accepted the
    stub's signatures, and the PARAM_SET reaching the vehicle means it signed what it forwarded."""

    async def scenario_run() -> None:
        codec = MavlinkCodec(255, 190)
        received: list[Any] = []
        arrived = asyncio.Event()

        def on_bytes(data: bytes, source: object) -> None:
            received.extend(codec.parse(data))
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
        guard = SigningGuard(hashlib.sha256(PASSPHRASE.encode()).digest()) if signed else None
        async with await open_link("udpin://127.0.0.1:0", on_bytes=on_bytes) as client:
            proxy = await asyncio.create_subprocess_exec(
                *mavproxy, f"--master=udpin:127.0.0.1:{master_port}",
                f"--out=udpout:127.0.0.1:{client.local_address[1]}",
                *([f"--cmd=signing key {PASSPHRASE}"] if signed else []),
                "--non-interactive", f"--state-basedir={tmp_path}",
                cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                env={**os.environ, "MAVLINK20": "1"},
            )
            vehicle = Vehicle(load_scenario("paper"), VehicleConfig())
            endpoint = await StubEndpoint.open(vehicle, f"udpout://127.0.0.1:{master_port}", signing=guard)
            task = asyncio.create_task(endpoint.run())
            try:
                attitude = await wait_for("ATTITUDE", MAVPROXY_START_TIMEOUT_S)
                assert attitude.get_srcSystem() == 1
                received.clear()
                client.send(codec.encode(mavlink.MAVLink_param_set_message(
                    1, 1, b"SIM_MOT2_EFF", 0.25, mavlink.MAV_PARAM_TYPE_REAL32)))
                reply = await wait_for("PARAM_VALUE", 5.0)
                assert (reply.param_id, reply.param_value) == ("SIM_MOT2_EFF", 0.25)
                assert vehicle.effectiveness[1] == 0.25
                if guard is not None:
                    assert guard.refused["bad_signature"] == 0 and guard.refused["replay"] == 0
            finally:
                endpoint.stop()
                await task
                await endpoint.close()
                await stop_process(proxy)

    asyncio.run(asyncio.wait_for(scenario_run(), 45.0))


async def stop_process(proc: asyncio.subprocess.Process) -> None:
    """SIGTERM, then SIGKILL after 10 s; always reaped."""
    if proc.returncode is None:
        proc.terminate()
    try:
        await asyncio.wait_for(proc.wait(), 10.0)
    except TimeoutError:
        proc.kill()
        await proc.wait()
