"""Open a MAVLink link with mavio and read what a vehicle sends.

Starts the SITL stub as a separate process pointed at a UDP port this script listens on
(port 0: the system picks a free one), prints the first HEARTBEAT and a few ATTITUDE rates,
and stops. Everything stays on loopback; the script ends by itself within ``TIMEOUT_S``.

    python examples/open_link.py
"""

from __future__ import annotations

import asyncio
import subprocess
import sys

from mavio import MavlinkCodec, open_link

TIMEOUT_S = 20.0
ATTITUDE_SAMPLES = 5


async def main() -> None:
    codec = MavlinkCodec(system_id=255, component_id=190)  # a ground station's ids
    received: asyncio.Queue = asyncio.Queue()

    def on_bytes(data: bytes, source: object) -> None:
        # Called from the event loop for every datagram: parse, never block.
        for msg in codec.parse(data, source, datagram=True):
            received.put_nowait(msg)

    async with await open_link("udpin://127.0.0.1:0", on_bytes=on_bytes) as link:
        assert link.local_address is not None
        port = link.local_address[1]
        print(f"listening on udp port {port}")
        stub = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--scenario", "paper",
                                 "--connect", f"udpout://127.0.0.1:{port}"], stdout=subprocess.DEVNULL)
        try:
            async with asyncio.timeout(TIMEOUT_S):
                attitudes = 0
                seen_heartbeat = False
                while attitudes < ATTITUDE_SAMPLES:
                    msg = await received.get()
                    if msg.get_type() == "HEARTBEAT" and not seen_heartbeat:
                        seen_heartbeat = True
                        print(f"HEARTBEAT from {msg.get_srcSystem()}/{msg.get_srcComponent()}: type {msg.type}")
                    elif msg.get_type() == "ATTITUDE":
                        attitudes += 1
                        print(f"ATTITUDE t={msg.time_boot_ms} ms rates [{msg.rollspeed:.4f}, "
                              f"{msg.pitchspeed:.4f}, {msg.yawspeed:.4f}] rad/s")
        finally:
            stub.terminate()
            stub.wait(timeout=10)
    print(f"bad packets: {codec.bad_packets}")


if __name__ == "__main__":
    asyncio.run(main())
