"""Lockstep throughput of the SITL stub: simulated seconds per wall second.

Scenario: hex_x, rigid_body model, 250 Hz control and telemetry, 1 kHz physics
(4 RK4 substeps per step). Three figures:

- ``core``: :meth:`Vehicle.receive` of a decoded hover command, no codec, no sockets;
- ``core+codec``: the same with the stub's side of the codec (command decoded,
  ATTITUDE/ACTUATOR_OUTPUT_STATUS encoded), still without sockets;
- ``udp``: the stub's :class:`StubEndpoint` on udpin loopback and, in the same
  process and event loop, a client that answers every ATTITUDE with a hover
  ``SET_ACTUATOR_CONTROL_TARGET``. The client only reads the message id from the
  MAVLink 2 header and sends a pre-encoded command, so the figure is the stub's
  (a pymavlink client adds its own parse + encode, ~10 us per step here).

The UDP figure runs on mavio.eventloop (uvloop where installed), as the stub does.

Target: >= 50x real time over UDP. Run: ``python benchmarks/bench_stub.py [--seconds S]``.
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from mavio import eventloop
from mavio.codec import MavlinkCodec
from mavio.transport import open_link
from mixers.scenario import Scenario, load_scenario
from sitl_stub.endpoint import StubEndpoint
from sitl_stub.vehicle import Vehicle, VehicleConfig

TARGET_REAL_TIME_FACTOR = 50.0
_MAVLINK2_MAGIC = 0xFD
SCENARIO_YAML = """\
vehicle: hex_x
model: rigid_body
rate_hz: 250
duration_s: 60
reference_model:
  continuous_A: [[-5.0, 0.0, 0.0], [0.0, -5.0, 0.0], [0.0, 0.0, -2.0]]
reference: {type: constant, value_deg_s: [2, -2, 1]}
adaptation: {enabled: false}
simulation: {physics_rate_hz: 1000}
"""


def bench_scenario(folder: Path) -> Scenario:
    path = folder / "bench_rigid_body.yaml"
    path.write_text(SCENARIO_YAML)
    return load_scenario(path)


def hover_command(vehicle: Vehicle, codec: MavlinkCodec) -> bytes:
    controls = vehicle.applied_commands_norm.tolist() + [0.0] * (8 - vehicle.motor_count)
    return codec.encode(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, controls))


def bench_core(scenario: Scenario, steps: int, *, with_codec: bool) -> float:
    """Simulated seconds per wall second of the vehicle core (optionally with the stub's codec)."""
    vehicle = Vehicle(scenario, VehicleConfig(lockstep=True))
    stub = MavlinkCodec(1, 1)
    packet = hover_command(vehicle, MavlinkCodec(255, 190))
    (decoded,) = stub.parse(packet)
    start = time.perf_counter()
    if with_codec:
        for _ in range(steps):
            for msg in stub.parse(packet):
                for out in vehicle.receive(msg):
                    stub.encode(out)
    else:
        for _ in range(steps):
            vehicle.receive(decoded)
    wall_s = time.perf_counter() - start
    return vehicle.time_s / wall_s


async def bench_udp(scenario: Scenario, steps: int) -> tuple[float, int]:
    """Simulated seconds per wall second over UDP loopback, and the stub's bad packet count."""
    vehicle = Vehicle(scenario, VehicleConfig(lockstep=True))
    endpoint = await StubEndpoint.open(vehicle, "udpin://127.0.0.1:0")
    codec = MavlinkCodec(255, 190)
    command = hover_command(vehicle, codec)
    done = asyncio.Event()
    link = await open_link(endpoint.local_url.replace("udpin://", "udpout://"))

    def on_bytes(data: bytes, source: object) -> None:
        # One packet per datagram; MAVLink 2 header: magic 0xFD, message id in bytes 7-9.
        if data[0] == _MAVLINK2_MAGIC and int.from_bytes(data[7:10], "little") == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            if vehicle.step_index >= steps:
                done.set()
                return
            link.send(command)

    link.set_receiver(on_bytes)
    task = asyncio.create_task(endpoint.run())
    start = time.perf_counter()
    link.send(codec.encode(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3)))
    await asyncio.wait_for(done.wait(), timeout=600.0)
    wall_s = time.perf_counter() - start
    endpoint.stop()
    await task
    await link.close()
    await endpoint.close()
    return vehicle.time_s / wall_s, endpoint.codec.bad_packets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=40.0, help="simulated seconds per figure (default 40)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        scenario = bench_scenario(Path(folder))
    steps = round(args.seconds * scenario.rate_hz)
    print(f"rigid_body hex_x, {scenario.rate_hz:g} Hz control/telemetry, "
          f"{scenario.simulation.physics_rate_hz:g} Hz physics, lockstep, {steps} steps")
    core = bench_core(scenario, steps, with_codec=False)
    print(f"core (no codec, no sockets): {core:8.1f} x real time ({1e6 / (core * scenario.rate_hz):6.1f} us/step)")
    codec = bench_core(scenario, steps, with_codec=True)
    print(f"core + codec (no sockets):   {codec:8.1f} x real time ({1e6 / (codec * scenario.rate_hz):6.1f} us/step)")
    udp, bad = eventloop.run(bench_udp(scenario, steps))
    verdict = "meets" if udp >= TARGET_REAL_TIME_FACTOR else "MISSES"
    print(f"udp loopback, in-process client: {udp:8.1f} x real time ({1e6 / (udp * scenario.rate_hz):6.1f} us/step), "
          f"{verdict} the {TARGET_REAL_TIME_FACTOR:g}x target; {bad} bad packets")


if __name__ == "__main__":
    main()
