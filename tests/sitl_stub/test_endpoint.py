"""The stub over real loopback sockets: a mavio client plays the companion."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
from collections.abc import AsyncIterator, Callable, Coroutine
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pymavlink.dialects.v20 import common as mavlink

from mavio.codec import MavlinkCodec
from mavio.transport import ADAPTIVE_POLL, LOCKSTEP_POLL, Link, open_link
from mixers.actuation import MotorCommandMap
from mixers.design import plant_matrices
from mixers.geometry import effectiveness_matrix
from mixers.scenario import load_scenario, scenario_from_mapping
from sitl_stub.endpoint import LOCKSTEP_RESEND_S, StubEndpoint
from sitl_stub.vehicle import Vehicle, VehicleConfig

ASYNC_TIMEOUT_S = 15.0  # per test, inside asyncio.run; pytest-timeout is the backstop
REPLY_TIMEOUT_S = 2.0

SCENARIO_YAML = """\
vehicle: paper_hexacopter
model: linear
rate_hz: {rate_hz}
duration_s: 10
reference_model:
  continuous_A: [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]
reference: {{type: constant, value_deg_s: [5, 5, 5]}}
effectiveness: [1, 0.8, 0.7, 0.9, 1, 0.9]
faults:
{faults}
adaptation: {{enabled: false}}
"""


def run(coro: Coroutine[Any, Any, None]) -> None:
    asyncio.run(asyncio.wait_for(coro, ASYNC_TIMEOUT_S))


def write_scenario(tmp_path: Path, *, rate_hz: float = 10, faults: str = "  []") -> Path:
    path = tmp_path / "stub.yaml"
    path.write_text(SCENARIO_YAML.format(rate_hz=rate_hz, faults=faults))
    return path


def paper_scenario(rate_hz: float = 10):
    return scenario_from_mapping({
        "vehicle": "paper_hexacopter", "model": "linear", "rate_hz": rate_hz, "duration_s": 10,
        "reference_model": {"continuous_A": [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]},
        "reference": {"type": "constant", "value_deg_s": [5, 5, 5]},
        "effectiveness": [1, 0.8, 0.7, 0.9, 1, 0.9], "adaptation": {"enabled": False},
    })


class Client:
    """A companion-like peer: sends messages, collects what the stub sends, in order per type."""

    def __init__(self, link: Link, codec: MavlinkCodec) -> None:
        self.link = link
        self.codec = codec
        self.inbox: dict[str, list[Any]] = {}
        self.changed = asyncio.Event()
        link.set_receiver(self._on_bytes)

    @classmethod
    async def connect(cls, url: str) -> Client:
        return cls(await open_link(url), MavlinkCodec(255, 190))

    def _on_bytes(self, data: bytes, source: object) -> None:
        for msg in self.codec.parse(data):
            self.inbox.setdefault(msg.get_type(), []).append(msg)
        self.changed.set()

    def send(self, msg: Any) -> None:
        self.link.send(self.codec.encode(msg))

    def send_raw(self, data: bytes) -> None:
        self.link.send(data)

    async def take(self, kind: str, where: Callable[[Any], bool] = lambda m: True,
                   timeout_s: float = REPLY_TIMEOUT_S) -> Any:
        """The first message of ``kind`` matching ``where``; it and those before it are consumed."""
        async with asyncio.timeout(timeout_s):
            while True:
                queue = self.inbox.get(kind, [])
                for i, msg in enumerate(queue):
                    if where(msg):
                        del queue[: i + 1]
                        return msg
                queue.clear()
                self.changed.clear()
                await self.changed.wait()

    async def statustext(self, prefix: str, timeout_s: float = REPLY_TIMEOUT_S) -> str:
        """The next STATUSTEXT (chunks joined) starting with ``prefix``."""
        async with asyncio.timeout(timeout_s):
            while True:
                first = await self.take("STATUSTEXT", timeout_s=timeout_s)
                text = first.text
                if first.id != 0 and len(first.text) == 50:
                    while True:
                        chunk = await self.take("STATUSTEXT", lambda m, i=first.id: m.id == i, timeout_s)
                        text += chunk.text
                        if len(chunk.text) < 50:
                            break
                if text.startswith(prefix):
                    return text

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                    mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def actuator(self, controls: list[float]) -> None:
        padded = list(controls) + [0.0] * (8 - len(controls))
        self.send(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, padded))

    def command(self, cmd: int, *params: float) -> None:
        values = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *values))

    async def ack(self, cmd: int) -> int:
        return (await self.take("COMMAND_ACK", lambda m: m.command == cmd)).result

    def param_set(self, name: str, value: float) -> None:
        self.send(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))

    async def param(self, name: str) -> float:
        self.send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        return (await self.take("PARAM_VALUE", lambda m: m.param_id == name)).param_value


@contextlib.asynccontextmanager
async def serving(vehicle: Vehicle, url: str = "udpin://127.0.0.1:0",
                  duration_s: float | None = None) -> AsyncIterator[tuple[StubEndpoint, Client]]:
    """The stub running on ``url`` and a client linked to it; both closed on exit."""
    endpoint = await StubEndpoint.open(vehicle, url)
    task = asyncio.create_task(endpoint.run(duration_s), name="stub")
    client_url = endpoint.local_url.replace("udpin://", "udpout://").replace("tcpin://", "tcp://")
    client = await Client.connect(client_url)
    try:
        yield endpoint, client
    finally:
        endpoint.stop()
        await task
        await client.link.close()
        await endpoint.close()


def float32(values: np.ndarray) -> list[float]:
    return np.float32(values).astype(float).tolist()


@pytest.mark.timeout(30)
def test_lockstep_fault_takes_effect_at_the_scheduled_step(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, faults="  - {time_s: 1.0, motor: 3, effectiveness: 0.5}")
    scenario = load_scenario(path)
    A, B = plant_matrices(scenario.frame.inertia_kg_m2, scenario.period_s)
    BM = B @ effectiveness_matrix(scenario.frame)
    command_map = MotorCommandMap.for_frame(scenario.frame)
    hover = command_map.hover_speed_squared / command_map.max_speed_squared
    rng = np.random.default_rng(3)

    async def scenario_run() -> None:
        async with serving(Vehicle(scenario, VehicleConfig(lockstep=True))) as (endpoint, client):
            client.heartbeat()
            att = await client.take("ATTITUDE")
            assert att.time_boot_ms == 0
            for k in range(15):
                x = np.array([att.rollspeed, att.pitchspeed, att.yawspeed])
                c = float32(hover + rng.uniform(-0.05, 0.05, 6))
                client.actuator(c)
                att = await client.take("ATTITUDE", lambda m, t=(k + 1) * 100: m.time_boot_ms == t)
                u = np.array(c) * command_map.max_speed_squared - command_map.hover_speed_squared
                lam = scenario.effectiveness.copy()
                if k >= 10:  # t_k = k / 10 >= 1.0
                    lam[2] = 0.5
                x_next = A @ x + BM @ (lam * u)  # eq. (20) from the float32 sample
                measured = np.array([att.rollspeed, att.pitchspeed, att.yawspeed])
                # float32 rates ~0.1 rad/s on the wire: 1e-8 resolution; 1e-6 leaves margin.
                assert_allclose(measured, x_next, rtol=0, atol=1e-6, err_msg=f"step {k}")
                lam_other = lam.copy()
                lam_other[2] = 0.5 if k < 10 else 0.7
                assert np.max(np.abs(A @ x + BM @ (lam_other * u) - measured)) > 1e-5  # test can tell
            assert await client.statustext("motor 3") == "motor 3 effectiveness 0.70 -> 0.50 (schedule)"
            assert await client.param("SIM_MOT3_EFF") == 0.5
            status = await client.take("ACTUATOR_OUTPUT_STATUS")
            assert status.active == 0b111111
            assert endpoint.vehicle.step_index == 15

    run(scenario_run())


@pytest.mark.timeout(30)
def test_param_set_and_inject_failure_over_udp() -> None:
    async def scenario_run() -> None:
        vehicle = Vehicle(paper_scenario(), VehicleConfig(lockstep=True))
        async with serving(vehicle) as (_, client):
            client.param_set("SIM_MOT3_EFF", 0.5)
            reply = await client.take("PARAM_VALUE")
            fields = (reply.param_id, reply.param_value, reply.param_index, reply.param_count)
            assert fields == ("SIM_MOT3_EFF", 0.5, 2, 10)
            assert await client.statustext("motor 3") == "motor 3 effectiveness 0.70 -> 0.50 (param)"
            assert vehicle.effectiveness[2] == 0.5

            client.param_set("SIM_MOT3_EFF", 1.5)
            reply = await client.take("PARAM_VALUE")
            assert reply.param_value == 0.5
            assert "outside [0, 1]" in await client.statustext("param SIM_MOT3_EFF")

            inject = mavlink.MAV_CMD_INJECT_FAILURE
            client.command(inject, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF, 5)
            assert await client.ack(inject) == mavlink.MAV_RESULT_ACCEPTED
            assert vehicle.effectiveness[4] == 0.0
            assert await client.param("SIM_MOT5_EFF") == 0.0
            client.command(inject, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OK, 5)
            assert await client.ack(inject) == mavlink.MAV_RESULT_ACCEPTED
            assert await client.param("SIM_MOT5_EFF") == 1.0

    run(scenario_run())


@pytest.mark.timeout(30)
def test_bad_input_is_survived_and_refused() -> None:
    async def scenario_run() -> None:
        vehicle = Vehicle(paper_scenario(), VehicleConfig(lockstep=True))
        async with serving(vehicle) as (endpoint, client):
            client.send_raw(os.urandom(300))
            good = client.codec.encode(mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_MOT1_EFF", -1))
            corrupt = bytearray(good)
            corrupt[-1] ^= 0xFF  # bad CRC
            client.send_raw(bytes(corrupt))
            client.send_raw(good[:7])  # truncated
            # The stub's parser keeps a partial frame across datagrams (as MAVLink stream parsers
            # do), so garbage may swallow the next packet: ask until a reply shows it resynced.
            for _ in range(10):
                client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_MOT1_EFF", -1))
                with contextlib.suppress(TimeoutError):
                    await client.take("PARAM_VALUE", timeout_s=0.2)
                    break
            else:
                pytest.fail("the stub never answered after the garbage")
            client.actuator([math.nan, math.inf, -math.inf, 0.5, 0.5, 0.5])
            att = await client.take("ATTITUDE", lambda m: m.time_boot_ms == 100)
            assert all(math.isfinite(v) for v in (att.rollspeed, att.pitchspeed, att.yawspeed))
            assert vehicle.counters.rejected_values == 3

            client.command(31999)
            assert await client.ack(31999) == mavlink.MAV_RESULT_UNSUPPORTED
            client.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_MOTOR,
                           mavlink.FAILURE_TYPE_OFF, 42)
            assert await client.ack(mavlink.MAV_CMD_INJECT_FAILURE) == mavlink.MAV_RESULT_DENIED
            client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, math.nan)
            assert await client.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_DENIED
            client.send(mavlink.MAVLink_system_time_message(1, 2))

            # Still simulating and answering.
            assert await client.param("SIM_MOT1_EFF") == 1.0
            client.actuator([0.5] * 6)
            await client.take("ATTITUDE", lambda m: m.time_boot_ms == 200)
            assert endpoint.codec.bad_packets >= 1
            assert endpoint.handler_errors == 0
            assert vehicle.counters.ignored_messages >= 1

    run(scenario_run())


@pytest.mark.timeout(30)
def test_lockstep_resends_the_current_sample_while_no_command_arrives() -> None:
    async def scenario_run() -> None:
        vehicle = Vehicle(paper_scenario(), VehicleConfig(lockstep=True))
        async with serving(vehicle) as (endpoint, client):
            assert endpoint.resends == 0
            client.heartbeat()
            first = await client.take("ATTITUDE")
            again = await client.take("ATTITUDE", timeout_s=LOCKSTEP_RESEND_S + 1.0)
            assert again.time_boot_ms == first.time_boot_ms == 0
            assert endpoint.resends >= 1
            assert vehicle.step_index == 0
            client.actuator([0.5] * 6)
            assert (await client.take("ATTITUDE")).time_boot_ms == 100

    run(scenario_run())


@pytest.mark.timeout(30)
def test_lockstep_duration_counts_simulated_seconds() -> None:
    async def scenario_run() -> None:
        vehicle = Vehicle(paper_scenario(), VehicleConfig(lockstep=True))
        endpoint = await StubEndpoint.open(vehicle, "udpin://127.0.0.1:0")
        client = await Client.connect(endpoint.local_url.replace("udpin", "udpout"))
        async with endpoint:
            task = asyncio.create_task(endpoint.run(duration_s=0.5))
            client.heartbeat()
            for k in range(5):
                await client.take("ATTITUDE", lambda m, t=k * 100: m.time_boot_ms == t)
                client.actuator([0.5] * 6)
            await asyncio.wait_for(task, REPLY_TIMEOUT_S)
            assert vehicle.time_s == 0.5
            # Lockstep over UDP: the stub polls its socket after every sample it sends (the first
            # one and the answers to the five commands), bounded by LOCKSTEP_POLL's 1 ms.
            assert endpoint.link.answer_poll is LOCKSTEP_POLL
            assert endpoint.link.spins == 6  # type: ignore[attr-defined]
        await client.link.close()

    run(scenario_run())


@pytest.mark.timeout(30)
def test_real_time_fallback_engages_and_hands_back() -> None:
    async def scenario_run() -> None:
        vehicle = Vehicle(paper_scenario(rate_hz=100), VehicleConfig(fallback_timeout_s=0.2, telemetry_hz=50))
        async with serving(vehicle) as (endpoint, client):
            client.heartbeat()
            hover = vehicle.applied_commands_norm.tolist()
            # Answer every sample for 0.4 s: offboard all along.
            loop = asyncio.get_running_loop()
            start = loop.time()
            samples = 0
            while loop.time() - start < 0.4:
                await client.take("ATTITUDE")
                samples += 1
                client.actuator(hover)
            assert vehicle.mode == "offboard"
            assert 10 <= samples <= 30  # 50 Hz for 0.4 s, loose for a loaded machine
            text = await client.statustext("fallback", timeout_s=1.5)
            assert text.startswith("fallback: no actuator commands for 0.2")
            assert text.endswith("autopilot rate controller engaged")
            assert vehicle.mode == "fallback"
            heartbeat = await client.take("HEARTBEAT", lambda m: m.custom_mode == 5 << 16)
            assert heartbeat.autopilot == mavlink.MAV_AUTOPILOT_PX4
            client.actuator(hover)
            assert (await client.statustext("offboard")).startswith("offboard: actuator commands resumed")
            assert vehicle.mode == "offboard" and vehicle.counters.fallback_engagements == 1
            assert endpoint.overruns <= 5
            assert endpoint.link.answer_poll is ADAPTIVE_POLL  # real time: the links' default rule

    run(scenario_run())


@pytest.mark.timeout(30)
def test_real_time_sim_telem_en_stops_and_restarts_attitude() -> None:
    async def scenario_run() -> None:
        vehicle = Vehicle(paper_scenario(rate_hz=50), VehicleConfig(highres_imu=True))
        async with serving(vehicle) as (_, client):
            client.heartbeat()
            imu = await client.take("HIGHRES_IMU")
            att = await client.take("ATTITUDE", lambda m: m.time_boot_ms * 1000 == imu.time_usec)
            assert att.rollspeed == imu.xgyro
            client.param_set("SIM_TELEM_EN", 0)
            assert (await client.take("PARAM_VALUE")).param_value == 0.0
            # The stub acknowledged after the change: any ATTITUDE still to come was sent before the
            # ack and, on one loopback socket pair, arrived before it.
            client.inbox.pop("ATTITUDE", None)
            await asyncio.sleep(0.3)  # a window in which no ATTITUDE may arrive
            assert "ATTITUDE" not in client.inbox
            assert client.inbox.get("ACTUATOR_OUTPUT_STATUS")  # only the rate telemetry stops
            client.param_set("SIM_TELEM_EN", 1)
            await client.take("ATTITUDE")

    run(scenario_run())


@pytest.mark.timeout(30)
def test_tcpin_transport_serves_heartbeats_and_parameters() -> None:
    async def scenario_run() -> None:
        vehicle = Vehicle(paper_scenario(), VehicleConfig(lockstep=True))
        async with serving(vehicle, "tcpin://127.0.0.1:0") as (endpoint, client):
            assert endpoint.local_url.startswith("tcpin://127.0.0.1:")
            heartbeat = await client.take("HEARTBEAT")
            assert heartbeat.type == mavlink.MAV_TYPE_HEXAROTOR
            assert await client.param("SIM_FALLBACK_S") == 0.5

    run(scenario_run())
