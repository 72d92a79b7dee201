"""Run the control loop yourself: a minimal companion in one file.

Builds the service's pure message handler (:func:`companion.loop.build_loop`) from a
configuration and a scenario, feeds it every message a link receives and sends back the
actuator commands it answers with, and says who it is with a 1 Hz HEARTBEAT (the vehicle
waits for one). The vehicle is the SITL stub in lockstep (it advances one control period per
command), started as a separate process; after ``STEPS`` answered samples the script prints
the tracking error and stops.

    python examples/run_loop.py
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import ServiceConfig
from companion.loop import build_loop
from mavio import MavlinkCodec, open_link
from mixers.scenario import load_scenario

STEPS = 100
TIMEOUT_S = 60.0


async def main() -> None:
    config = ServiceConfig(scenario="paper", connect="udpin://127.0.0.1:0")
    scenario = load_scenario(config.scenario)
    codec = MavlinkCodec(system_id=1, component_id=config.component_id, dialect="ardupilotmega")
    loop, design = build_loop(config, scenario, codec.mav)
    print(f"eta0 bound (19) for this scenario: {design.eta0_max:.4g}")
    done = asyncio.Event()

    async with await open_link(config.connect) as link:

        def on_bytes(data: bytes, source: object) -> None:
            # Answer inside the receive callback: no queue, no task switch.
            for msg in codec.parse(data, source, datagram=link.datagrams):
                for command in loop.handle(msg, time.monotonic()):
                    link.send(codec.encode(command))
                if loop.counters.commands >= STEPS:
                    done.set()

        async def heartbeat() -> None:
            while True:
                link.send(codec.encode(codec.mav.heartbeat_encode(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                    mavlink.MAV_STATE_ACTIVE)))
                await asyncio.sleep(1.0)

        link.set_receiver(on_bytes)
        assert link.local_address is not None
        stub = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--scenario", config.scenario, "--lockstep",
                                 "--connect", f"udpout://127.0.0.1:{link.local_address[1]}"],
                                stdout=subprocess.DEVNULL)
        beating = asyncio.create_task(heartbeat())
        try:
            async with asyncio.timeout(TIMEOUT_S):
                await done.wait()
        finally:
            beating.cancel()
            stub.terminate()
            stub.wait(timeout=10)
    print(f"autopilot {loop.autopilot}, {loop.counters.commands} commands, "
          f"||x - x_r|| = {loop.last_error_norm_rad_s:.3e} rad/s")


if __name__ == "__main__":
    asyncio.run(main())
