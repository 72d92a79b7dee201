"""The PX4 DDS peer in one process: command answers as commander gives them, and its option checks.

The two-process flight against it is tests/ddsio/test_px4_peer_e2e.py.
"""

from __future__ import annotations

import asyncio
import random

import pytest

from ddsio import DdsLink, loopback_config
from ddsio.errors import DdsConfigError
from ddsio.px4_msgs import OffboardControlMode, VehicleCommand, VehicleCommandAck
from sitl_stub.px4.peer import PeerConfig, Px4Peer, main

WAIT_S = 5.0


def test_offboard_needs_a_fresh_heartbeat_and_arming_is_acked():
    domain_id = random.SystemRandom().randint(100, 230)

    async def main_():
        config = loopback_config()
        async with DdsLink(domain_id=domain_id, release="1.17", config=config) as px4_link, \
                DdsLink(domain_id=domain_id, release="1.17", config=config) as companion:
            peer = Px4Peer(px4_link, PeerConfig(release="1.17", domain_id=domain_id,
                                                rates_hz={"vehicle_status": 20.0}))
            acks = await companion.open_reader("vehicle_command_ack", timeout_s=WAIT_S)
            commands = await companion.open_writer("vehicle_command", timeout_s=WAIT_S)
            heartbeat = await companion.open_writer("offboard_control_mode", timeout_s=WAIT_S)
            async with asyncio.timeout(WAIT_S):
                while not (acks.matched and commands.matched and heartbeat.matched):
                    await asyncio.sleep(0.01)
            offboard = VehicleCommand(command=VehicleCommand.VEHICLE_CMD_DO_SET_MODE, param1=1.0, param2=6.0)
            commands.write(offboard)  # no heartbeat yet
            first = await acks.receive(timeout_s=WAIT_S)
            heartbeat.write(OffboardControlMode(direct_actuator=True))
            await asyncio.sleep(0.05)
            commands.write(offboard)
            second = await acks.receive(timeout_s=WAIT_S)
            commands.write(VehicleCommand(command=VehicleCommand.VEHICLE_CMD_COMPONENT_ARM_DISARM, param1=1.0))
            third = await acks.receive(timeout_s=WAIT_S)
            commands.write(VehicleCommand(command=22))  # takeoff: not offered
            fourth = await acks.receive(timeout_s=WAIT_S)
            return peer, [first.result, second.result, third.result, fourth.result]

    peer, results = asyncio.run(main_())
    assert results == [VehicleCommandAck.VEHICLE_CMD_RESULT_TEMPORARILY_REJECTED,
                       VehicleCommandAck.VEHICLE_CMD_RESULT_ACCEPTED, VehicleCommandAck.VEHICLE_CMD_RESULT_ACCEPTED,
                       VehicleCommandAck.VEHICLE_CMD_RESULT_UNSUPPORTED]
    assert peer.armed and peer.offboard
    assert peer.topics()["vehicle_status"] == "rt/fmu/out/vehicle_status_v1"


def test_bad_rates_are_named():
    with pytest.raises(DdsConfigError, match=r"rates_hz\['vehicle_odometry'\] = 5000"):
        PeerConfig(release="1.16", domain_id=0, rates_hz={"vehicle_odometry": 5000.0})
    with pytest.raises(DdsConfigError, match="rates_hz key 'sensor_combined'"):
        PeerConfig(release="1.16", domain_id=0, rates_hz={"sensor_combined": 10.0})


@pytest.mark.parametrize(("argv", "message"), [
    (["--release", "1.14"], "release '1.14' is not supported"),
    (["--release", "1.16", "--domain-id", "300"], "domain_id 300"),
    (["--release", "1.16", "--duration", "0"], "--duration 0.0"),
    (["--release", "1.16", "--odometry-hz", "-1"], "rates_hz['vehicle_odometry'] = -1.0"),
])
def test_command_line_errors_exit_2_with_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
