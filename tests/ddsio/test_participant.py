"""DdsLink in one process: two participants on a loopback-only domain, one with PX4's names and QoS.

The two-process version (real sockets between processes) is tests/ddsio/test_px4_peer_e2e.py.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from ddsio import DdsLink, DdsRecorder, read_records
from ddsio.errors import (
    DdsConfigError,
    DdsLinkClosedError,
    DdsPeerLostError,
    DdsTimeoutError,
    TopicNotFoundError,
    TopicVersionMismatchError,
)
from ddsio.px4_msgs import ActuatorMotors, OffboardControlMode, VehicleStatusV1, VehicleStatusV4
from ddsio.qos import PX4_READER, PX4_WRITER, EndpointQos

WAIT_S = 5.0  # bound on every wait that should succeed at once


async def _until(condition, timeout_s=WAIT_S):
    """Wait (polling the test's own condition, not DDS) until ``condition()`` or fail."""
    async with asyncio.timeout(timeout_s):
        while not condition():
            await asyncio.sleep(0.01)


def test_constructor_checks_arguments_and_opens_nothing():
    link = DdsLink(domain_id=5, namespace="uav1", release="1.18")
    assert (link.domain_id, link.namespace, link.release) == (5, "uav1", "1.18")
    assert link._dp is None and not link.closed  # no participant before __aenter__
    for kwargs, message in [({"release": "2.0"}, "release '2.0'"), ({"domain_id": 233}, "domain_id 233"),
                            ({"domain_id": True}, "domain_id True"), ({"namespace": "a b"}, "namespace 'a b'")]:
        with pytest.raises(DdsConfigError, match=message):
            DdsLink(**kwargs)


def test_discovered_names_and_samples_both_ways(domain_id, loopback, tmp_path):
    async def main():
        with DdsRecorder(tmp_path / "companion.ddsrec") as recorder:
            async with DdsLink(domain_id=domain_id, release="1.18", config=loopback) as px4, \
                    DdsLink(domain_id=domain_id, release="1.18", config=loopback, recorder=recorder) as companion:
                status_out = px4.writer("vehicle_status", qos=PX4_WRITER)
                motors_in = px4.reader("actuator_motors", qos=PX4_READER)
                status = await companion.open_reader("vehicle_status", timeout_s=WAIT_S)
                motors = await companion.open_writer("actuator_motors", timeout_s=WAIT_S)
                assert (status.topic, motors.topic) == ("rt/fmu/out/vehicle_status_v4", "rt/fmu/in/actuator_motors")
                await _until(lambda: status.matched and motors.matched)
                sent = ActuatorMotors(control=[0.5, 0.25, 0.0, 1.0] + [math.nan] * 8)
                motors.write(sent)
                status_out.write(VehicleStatusV4(timestamp=42, arming_state=2, nav_state=14))
                got_status = await status.receive(timeout_s=WAIT_S)
                got_motors = await motors_in.receive(timeout_s=WAIT_S)
        assert (got_status.timestamp, got_status.arming_state, got_status.nav_state) == (42, 2, 14)
        assert got_motors.serialize() == sent.serialize()
        records = list(read_records(tmp_path / "companion.ddsrec"))
        assert [(r.direction, r.topic) for r in records] == [("out", "rt/fmu/in/actuator_motors"),
                                                            ("in", "rt/fmu/out/vehicle_status_v4")]
        assert records[0].payload == sent.serialize() and records[0].payload[:4] == b"\x00\x01\x00\x00"

    asyncio.run(main())


def test_on_sample_runs_in_the_event_loop_for_every_sample(domain_id, loopback):
    async def main():
        loop = asyncio.get_running_loop()
        seen = []
        async with DdsLink(domain_id=domain_id, release="1.16", config=loopback) as px4, \
                DdsLink(domain_id=domain_id, release="1.16", config=loopback) as companion:
            heartbeat = companion.writer("offboard_control_mode")
            px4.reader("offboard_control_mode", qos=PX4_READER,
                       on_sample=lambda s: seen.append((s.timestamp, asyncio.get_running_loop() is loop)))
            await _until(lambda: heartbeat.matched)
            for i in range(20):
                heartbeat.write(OffboardControlMode(timestamp=i, direct_actuator=True))
                await asyncio.sleep(0.002)
            await _until(lambda: len(seen) == 20)
        assert seen == [(i, True) for i in range(20)]

    asyncio.run(main())


def test_a_reliable_reader_never_matches_px4s_best_effort_writer(domain_id, loopback):
    async def main():
        async with DdsLink(domain_id=domain_id, release="1.16", config=loopback) as px4, \
                DdsLink(domain_id=domain_id, release="1.16", config=loopback) as companion:
            odometry_out = px4.writer("vehicle_odometry", qos=PX4_WRITER)
            best_effort = companion.reader("vehicle_odometry")
            await _until(lambda: best_effort.matched)
            reliable = companion.reader("vehicle_odometry", qos=EndpointQos(reliable=True, transient_local=False,
                                                                            depth=4))
            for _ in range(5):
                odometry_out.write(odometry_out.message_type())
                await asyncio.sleep(0.01)
            await best_effort.receive(timeout_s=WAIT_S)
            assert reliable.matched == 0 and reliable.received == 0  # and nothing said why
            with pytest.raises(DdsTimeoutError):
                await reliable.receive(timeout_s=0.2)

    asyncio.run(main())


def test_losing_the_peer_is_raised_on_both_sides(domain_id, loopback):
    async def main():
        async with DdsLink(domain_id=domain_id, release="1.16", config=loopback) as companion:
            px4 = DdsLink(domain_id=domain_id, release="1.16", config=loopback)
            await px4.__aenter__()
            px4.writer("vehicle_status", qos=PX4_WRITER)
            px4.reader("actuator_motors", qos=PX4_READER)
            status = await companion.open_reader("vehicle_status", timeout_s=WAIT_S)
            motors = await companion.open_writer("actuator_motors", timeout_s=WAIT_S)
            await _until(lambda: status.matched and motors.matched)
            px4.close()
            with pytest.raises(DdsPeerLostError, match="rt/fmu/out/vehicle_status_v1: every remote writer went away"):
                await status.receive(timeout_s=WAIT_S)
            await _until(lambda: not motors.matched)
            with pytest.raises(DdsPeerLostError, match="rt/fmu/in/actuator_motors: every remote reader went away"):
                motors.write(ActuatorMotors())

    asyncio.run(main())


def test_waits_are_bounded_and_name_what_was_missing(domain_id, loopback):
    async def main():
        async with DdsLink(domain_id=domain_id, release="1.17", config=loopback) as companion:
            with pytest.raises(TopicNotFoundError, match=r"no remote publisher of .*vehicle_odometry.* \(PX4 1\.17, "
                                                         rf"domain {domain_id}\) within 0\.2 s"):
                await companion.discover("vehicle_odometry", timeout_s=0.2)
            reader = companion.reader("vehicle_odometry")
            with pytest.raises(DdsTimeoutError, match=r"rt/fmu/out/vehicle_odometry: no sample within 0\.1 s"):
                await reader.receive(timeout_s=0.1)
            assert issubclass(DdsTimeoutError, TimeoutError) and issubclass(DdsTimeoutError, ConnectionError)

    asyncio.run(main())


def test_a_peer_of_another_release_is_refused(domain_id, loopback):
    async def main():
        async with DdsLink(domain_id=domain_id, release="1.16", config=loopback) as px4_116, \
                DdsLink(domain_id=domain_id, release="1.18", config=loopback) as companion:
            px4_116.writer("vehicle_status", qos=PX4_WRITER)
            with pytest.raises(TopicVersionMismatchError,
                               match=r"rt/fmu/out/vehicle_status_v1 \(v1\) but release 1\.18 uses message version 4"):
                await companion.discover("vehicle_status", timeout_s=WAIT_S)

    asyncio.run(main())


def test_namespaces_keep_vehicles_apart(domain_id, loopback):
    async def main():
        async with DdsLink(domain_id=domain_id, namespace="uav1", release="1.16", config=loopback) as uav1, \
                DdsLink(domain_id=domain_id, namespace="uav2", release="1.16", config=loopback) as uav2, \
                DdsLink(domain_id=domain_id, namespace="uav2", release="1.16", config=loopback) as companion:
            uav1.writer("vehicle_status", qos=PX4_WRITER)
            uav2.writer("vehicle_status", qos=PX4_WRITER)
            assert (await companion.discover("vehicle_status", timeout_s=WAIT_S)).name == \
                "rt/uav2/fmu/out/vehicle_status_v1"

    asyncio.run(main())


def test_a_closed_link_refuses_use(domain_id, loopback):
    async def main():
        link = DdsLink(domain_id=domain_id, release="1.16", config=loopback)
        async with link:
            writer = link.writer("actuator_motors")
            reader = link.reader("vehicle_status")
        link.close()  # idempotent
        with pytest.raises(DdsLinkClosedError):
            writer.write(ActuatorMotors())
        with pytest.raises(DdsLinkClosedError):
            await reader.receive(timeout_s=0.1)
        with pytest.raises(DdsLinkClosedError):
            await link.__aenter__()
        with pytest.raises(TypeError, match="takes ActuatorMotors, not VehicleStatusV1"):
            writer.write(VehicleStatusV1())

    asyncio.run(main())


def test_one_config_per_domain_in_a_process(domain_id, loopback):
    async def main():
        async with DdsLink(domain_id=domain_id, release="1.16", config=loopback):
            with pytest.raises(DdsConfigError, match=f"domain_id {domain_id} already runs in this process"):
                async with DdsLink(domain_id=domain_id, release="1.16", config=loopback.replace("31", "30")):
                    pass

    asyncio.run(main())


def test_an_on_sample_error_closes_the_link_and_is_raised_later(domain_id, loopback, caplog):
    def broken(_sample):
        raise ValueError("allocation diverged")

    async def main():
        async with DdsLink(domain_id=domain_id, release="1.16", config=loopback) as px4, \
                DdsLink(domain_id=domain_id, release="1.16", config=loopback) as companion:
            odometry_out = px4.writer("vehicle_odometry", qos=PX4_WRITER)
            odometry = companion.reader("vehicle_odometry", on_sample=broken)
            heartbeat = companion.writer("offboard_control_mode")
            await _until(lambda: odometry.matched)
            odometry_out.write(odometry_out.message_type())
            await _until(lambda: companion.closed)
            with pytest.raises(DdsLinkClosedError, match="on_sample of rt/fmu/out/vehicle_odometry raised "
                                                         "ValueError: allocation diverged") as raised:
                heartbeat.write(OffboardControlMode(direct_actuator=True))
            assert isinstance(raised.value.__cause__, ValueError)

    asyncio.run(main())
    assert "allocation diverged" in caplog.text


def test_closing_wakes_a_pending_receive_at_once(domain_id, loopback):
    async def main():
        async with DdsLink(domain_id=domain_id, release="1.16", config=loopback) as link:
            reader = link.reader("vehicle_status")
            pending = asyncio.create_task(reader.receive(timeout_s=60.0))
            await asyncio.sleep(0.05)
            with pytest.raises(RuntimeError, match="already being awaited"):
                await reader.receive(timeout_s=0.1)
            link.close()
            async with asyncio.timeout(WAIT_S):  # not the 60 s of the receive
                with pytest.raises(DdsLinkClosedError):
                    await pending

    asyncio.run(main())


_OPEN_WITH_ENV_CONFIG = """
import asyncio, sys
from ddsio import DdsLink
from ddsio.errors import DdsConfigError

async def main():
    try:
        async with DdsLink(domain_id=int(sys.argv[1]), release="1.16") as link:
            link.writer("actuator_motors")
    except DdsConfigError as exc:
        print("refused:", exc)
    else:
        print("opened")

asyncio.run(main())
"""


def test_without_a_config_cyclone_reads_cyclonedds_uri(domain_id, loopback):
    import os
    import subprocess
    import sys

    def run(uri: str) -> str:
        env = {**os.environ, "CYCLONEDDS_URI": uri}
        result = subprocess.run([sys.executable, "-c", _OPEN_WITH_ENV_CONFIG, str(domain_id)], capture_output=True,
                                text=True, timeout=60, env=env)
        assert result.returncode == 0, result.stderr
        return result.stdout.strip()

    assert run(loopback) == "opened"
    broken = loopback.replace('<NetworkInterface name="lo"/>', '<NetworkInterface name="no-such-interface"/>')
    assert run(broken).startswith(f"refused: domain_id {domain_id}: Cyclone could not create a participant")
