"""The stub on udpin sends to the peer whose heartbeat came first, not to whoever sent last."""

from __future__ import annotations

import asyncio

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavio.codec import MavlinkCodec
from mavio.transport import open_link
from mixers.scenario import load_scenario
from sitl_stub.endpoint import StubEndpoint
from sitl_stub.vehicle import Vehicle, VehicleConfig


@pytest.mark.timeout(30)
def test_a_stranger_does_not_take_the_stubs_telemetry() -> None:
    async def scenario_run() -> tuple[int, int]:
        endpoint = await StubEndpoint.open(Vehicle(load_scenario("paper"), VehicleConfig()), "udpin://127.0.0.1:0")
        task = asyncio.create_task(endpoint.run())
        port = endpoint.link.local_address[1]
        received = {"companion": 0, "stranger": 0}

        def counter(name: str):
            return lambda data, source: received.__setitem__(name, received[name] + 1)

        companion = await open_link(f"udpout://127.0.0.1:{port}", on_bytes=counter("companion"))
        stranger = await open_link(f"udpout://127.0.0.1:{port}", on_bytes=counter("stranger"))
        ours, theirs = MavlinkCodec(1, 191), MavlinkCodec(1, 190)
        try:
            for _ in range(10):  # 1 s: both send heartbeats, the stranger last each time
                companion.send(ours.encode(ours.mav.heartbeat_encode(18, 8, 0, 0, 4)))
                await asyncio.sleep(0.05)
                stranger.send(theirs.encode(theirs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 4)))
                stranger.send(theirs.encode(theirs.mav.param_request_list_encode(1, 1)))
                await asyncio.sleep(0.05)
        finally:
            endpoint.stop()
            await task
            await companion.close()
            await stranger.close()
            await endpoint.close()
        return received["companion"], received["stranger"]

    to_companion, to_stranger = asyncio.run(asyncio.wait_for(scenario_run(), 20.0))
    assert to_stranger == 0
    assert to_companion > 50  # ATTITUDE at 10 Hz... and parameter replies, heartbeats
