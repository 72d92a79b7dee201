"""End to end between two processes on loopback: the PX4 peer (``python -m sitl_stub.px4``) and a DdsLink.

Real DDS bytes over real sockets: the companion side discovers the peer's names (with the
release's suffixes), reads telemetry, sends the offboard heartbeat, motor commands and the
offboard and arm commands, gets their acks, and the peer exits cleanly with what it received.
"""

from __future__ import annotations

import asyncio
import json
import math
import signal
import subprocess
import sys

import pytest

from ddsio import DdsLink, DdsRecorder, decode_record, read_records
from ddsio.px4_msgs import ActuatorMotors, OffboardControlMode, VehicleCommand, VehicleCommandAck

pytestmark = pytest.mark.slow

DISCOVERY_S = 20.0  # a loaded 2-core machine: the peer's interpreter start is most of it
RATE_HZ = 100.0
MOTORS = [0.25, 0.5, 0.75, 0.125] + [math.nan] * 8


def _start_peer(release: str, domain_id: int, namespace: str, record) -> subprocess.Popen:
    args = [sys.executable, "-m", "sitl_stub.px4", "--release", release, "--domain-id", str(domain_id),
            "--loopback", "--angular-velocity-hz", "100", "--record", str(record)]
    if namespace:
        args += ["--namespace", namespace]
    return subprocess.Popen(args, stdout=subprocess.PIPE, text=True)  # stderr: pytest's capture


async def _fly(release: str, domain_id: int, namespace: str, loopback: str, record) -> dict:
    with DdsRecorder(record) as recorder:
        async with DdsLink(domain_id=domain_id, namespace=namespace, release=release, config=loopback,
                           recorder=recorder) as link:
            status = await link.open_reader("vehicle_status", timeout_s=DISCOVERY_S)
            odometry = await link.open_reader("vehicle_odometry", timeout_s=DISCOVERY_S)
            rates = await link.open_reader("vehicle_angular_velocity", timeout_s=DISCOVERY_S)
            acks = await link.open_reader("vehicle_command_ack", timeout_s=DISCOVERY_S)
            motors = await link.open_writer("actuator_motors", timeout_s=DISCOVERY_S)
            heartbeat = await link.open_writer("offboard_control_mode", timeout_s=DISCOVERY_S)
            commands = await link.open_writer("vehicle_command", timeout_s=DISCOVERY_S)
            # The heartbeat streams for over a second before the mode switch, as PX4 wants.
            for i in range(int(1.5 * RATE_HZ)):
                heartbeat.write(OffboardControlMode(direct_actuator=True))
                motors.write(ActuatorMotors(control=MOTORS))
                if i == int(1.2 * RATE_HZ):
                    commands.write(VehicleCommand(command=VehicleCommand.VEHICLE_CMD_DO_SET_MODE, param1=1.0,
                                                  param2=6.0))
                if i == int(1.3 * RATE_HZ):
                    commands.write(VehicleCommand(command=VehicleCommand.VEHICLE_CMD_COMPONENT_ARM_DISARM, param1=1.0))
                await asyncio.sleep(1.0 / RATE_HZ)
            answers = [await acks.receive(timeout_s=5.0) for _ in range(2)]
            latest = await status.receive(timeout_s=5.0)
            while latest.nav_state != 14:  # until offboard shows (the vehicle starts armed), bounded
                latest = await status.receive(timeout_s=5.0)
            return {"topics": (status.topic, acks.topic, motors.topic), "answers": answers, "status": latest,
                    "odometry": odometry.received, "rates": rates.received, "sent": motors.sent}


def _stop(peer: subprocess.Popen) -> tuple[int, str]:
    """SIGTERM, then the exit code and the rest of stdout (SIGKILL after 15 s)."""
    peer.send_signal(signal.SIGTERM)
    try:
        rest, _ = peer.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        peer.kill()
        rest, _ = peer.communicate(timeout=5)
    return peer.returncode, rest


@pytest.mark.parametrize(("release", "namespace", "topics"), [
    ("1.16", "", ("rt/fmu/out/vehicle_status_v1", "rt/fmu/out/vehicle_command_ack", "rt/fmu/in/actuator_motors")),
    ("1.18", "uav7", ("rt/uav7/fmu/out/vehicle_status_v4", "rt/uav7/fmu/out/vehicle_command_ack_v1",
                      "rt/uav7/fmu/in/actuator_motors")),
])
def test_companion_and_px4_peer_in_two_processes(release, namespace, topics, domain_id, loopback, tmp_path, processes):
    peer = _start_peer(release, domain_id, namespace, tmp_path / "peer.ddsrec")
    try:
        ready = processes.wait_for_line(peer, "ready", timeout_s=DISCOVERY_S)
        flown = asyncio.run(_fly(release, domain_id, namespace, loopback, tmp_path / "companion.ddsrec"))
    finally:
        code, rest = _stop(peer)
    assert code == 0
    assert json.loads(ready)["topics"]["vehicle_status"] == topics[0]
    assert flown["topics"] == topics
    assert [(a.command, a.result) for a in flown["answers"]] == [
        (VehicleCommand.VEHICLE_CMD_DO_SET_MODE, VehicleCommandAck.VEHICLE_CMD_RESULT_ACCEPTED),
        (VehicleCommand.VEHICLE_CMD_COMPONENT_ARM_DISARM, VehicleCommandAck.VEHICLE_CMD_RESULT_ACCEPTED)]
    assert (flown["status"].nav_state, flown["status"].arming_state) == (14, 2)
    assert flown["odometry"] > 0 and flown["rates"] > 0

    summary = _summary(rest)
    assert summary["counts"]["actuator_motors"] > 0 and summary["counts"]["vehicle_command"] == 2
    assert summary["last_motors"] == [None if math.isnan(c) else c for c in MOTORS]
    # What the peer recorded receiving is, byte for byte, what the companion recorded sending, plus
    # the bytes Cyclone pads a serialised sample with to a multiple of 4 on the wire (not cleared:
    # their values are whatever the sender's buffer held, so only their count is checked).
    sent = {r.payload for r in read_records(tmp_path / "companion.ddsrec") if r.direction == "out"}
    received = [r for r in read_records(tmp_path / "peer.ddsrec") if r.direction == "in"]
    assert {r.topic.rsplit("/", 1)[1] for r in received} == {"actuator_motors", "offboard_control_mode",
                                                            "vehicle_command"}
    for record in received:
        replayed = decode_record(record, release).serialize()
        assert replayed in sent
        assert record.payload[:len(replayed)] == replayed
        assert len(record.payload) == len(replayed) + -len(replayed) % 4


def _summary(stdout: str) -> dict:
    for line in stdout.splitlines():
        if line.startswith("summary "):
            return json.loads(line.removeprefix("summary "))
    raise AssertionError("the peer printed no summary")
