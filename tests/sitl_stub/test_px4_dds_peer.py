"""The PX4 personality in one process: command answers as commander gives them, and its option checks.

The two-process flights against it are tests/ddsio/test_px4_peer_e2e.py (a bare DdsLink) and
tests/companion/test_px4_dds_e2e.py (companion run --output px4-dds).
"""

from __future__ import annotations

import asyncio
import random

import pytest

from ddsio import DdsLink, loopback_config
from ddsio.errors import DdsConfigError
from ddsio.px4_msgs import OffboardControlMode, VehicleCommand, VehicleCommandAck
from mixers.scenario import load_scenario
from sitl_stub.cli import main
from sitl_stub.px4.peer import PeerConfig, Px4Peer
from sitl_stub.px4.vehicle import Px4Vehicle, Px4VehicleConfig

WAIT_S = 5.0


@pytest.mark.timeout(60)
def test_offboard_needs_a_second_of_heartbeat_and_arming_is_acked():
    domain_id = random.SystemRandom().randint(100, 230)
    vehicle = Px4Vehicle(load_scenario("px4_hover_fault"), Px4VehicleConfig(release="1.17"))

    async def main_():
        config = loopback_config()
        async with DdsLink(domain_id=domain_id, release="1.17", config=config) as px4_link, \
                DdsLink(domain_id=domain_id, release="1.17", config=config) as companion:
            peer = Px4Peer(px4_link, PeerConfig(release="1.17", domain_id=domain_id, rates_hz={"vehicle_status": 20.0}),
                           vehicle)
            stop = asyncio.Event()
            flying = asyncio.create_task(peer.run(stop))
            acks = await companion.open_reader("vehicle_command_ack", timeout_s=WAIT_S)
            commands = await companion.open_writer("vehicle_command", timeout_s=WAIT_S)
            heartbeat = await companion.open_writer("offboard_control_mode", timeout_s=WAIT_S)
            async with asyncio.timeout(WAIT_S):
                while not (acks.matched and commands.matched and heartbeat.matched):
                    await asyncio.sleep(0.01)
            offboard = VehicleCommand(command=VehicleCommand.VEHICLE_CMD_DO_SET_MODE, param1=1.0, param2=6.0)
            commands.write(offboard)  # no heartbeat yet
            results = [(await acks.receive(timeout_s=WAIT_S)).result]
            heartbeat.write(OffboardControlMode(direct_actuator=True))
            await asyncio.sleep(0.3)
            commands.write(offboard)  # a heartbeat run of 0.3 s: too short for commander
            results.append((await acks.receive(timeout_s=WAIT_S)).result)
            for _ in range(12):  # the run reaches 1.2 s (simulated time follows the wall clock)
                heartbeat.write(OffboardControlMode(direct_actuator=True))
                await asyncio.sleep(0.1)
            commands.write(offboard)
            results.append((await acks.receive(timeout_s=WAIT_S)).result)
            commands.write(VehicleCommand(command=VehicleCommand.VEHICLE_CMD_COMPONENT_ARM_DISARM, param1=1.0))
            results.append((await acks.receive(timeout_s=WAIT_S)).result)
            commands.write(VehicleCommand(command=22))  # takeoff: not offered
            results.append((await acks.receive(timeout_s=WAIT_S)).result)
            stop.set()
            await flying
            return peer, results

    peer, results = asyncio.run(main_())
    rejected, accepted = (VehicleCommandAck.VEHICLE_CMD_RESULT_TEMPORARILY_REJECTED,
                          VehicleCommandAck.VEHICLE_CMD_RESULT_ACCEPTED)
    assert results == [rejected, rejected, accepted, accepted, VehicleCommandAck.VEHICLE_CMD_RESULT_UNSUPPORTED]
    assert peer.vehicle.armed and peer.vehicle.offboard
    assert peer.topics()["vehicle_status"] == "rt/fmu/out/vehicle_status_v1"


def test_bad_rates_are_named():
    with pytest.raises(DdsConfigError, match=r"rates_hz\['vehicle_odometry'\] = 5000"):
        PeerConfig(release="1.16", domain_id=0, rates_hz={"vehicle_odometry": 5000.0}).check(100.0)
    with pytest.raises(DdsConfigError, match=r"rates_hz\['vehicle_angular_velocity'\] = 400.0: use a number in 0..100"):
        PeerConfig(release="1.16", domain_id=0, rates_hz={"vehicle_angular_velocity": 400.0}).check(100.0)
    with pytest.raises(DdsConfigError, match="rates_hz key 'sensor_combined'"):
        PeerConfig(release="1.16", domain_id=0, rates_hz={"sensor_combined": 10.0}).check(100.0)


@pytest.mark.parametrize(("argv", "message"), [
    (["--release", "1.14"], "release '1.14' is not supported"),
    (["--release", "1.16", "--domain-id", "300"], "domain_id 300"),
    (["--release", "1.16", "--odometry-hz", "-1"], "rates_hz['vehicle_odometry'] = -1.0"),
    (["--altitude-m", "0"], "altitude_m: expected a number > 0, found 0.0"),
    (["--highres-imu"], "--highres-imu is not supported with --autopilot px4"),
    (["--scenario", "paper"], "the PX4 personality flies the rigid body, found model linear"),
])
def test_command_line_errors_exit_2_with_one_line(argv, message, capsys):
    if "--scenario" not in argv:
        argv = ["--scenario", "px4_hover_fault", *argv]
    assert main(["--autopilot", "px4", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
