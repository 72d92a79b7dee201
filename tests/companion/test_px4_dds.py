"""The px4-dds output in-process: config, what it sends when, setpoints, engage, replay's keys.

The companion's ControlLoop fed with DDS samples as the link hands them over
(:meth:`ControlLoop.handle_input`), against the stub's PX4 vehicle model (pure, no DDS here: the
two-process flights are test_px4_dds_e2e.py).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import companion.config
import companion.outputs.px4_dds
from companion.config import config_from_mapping
from companion.loop import build_loop
from ddsio.config import MAX_DOMAIN_ID
from ddsio.px4_msgs import RELEASES, message_types
from mixers.errors import ConfigError
from mixers.scenario import load_scenario
from sitl_stub.px4 import peer
from sitl_stub.px4.flight import tilt_cosine
from sitl_stub.px4.vehicle import Px4Vehicle, Px4VehicleConfig

RELEASE = "1.16"
TYPES = {base: cls for base, (cls, _) in message_types(RELEASE).items()}
BOOT_US = 10_000_000


def test_the_companion_knows_what_ddsio_and_the_stub_know():
    # The base install cannot import ddsio (cyclonedds): the config and the output keep copies.
    assert companion.config.PX4_RELEASES == RELEASES
    assert companion.config.MAX_DOMAIN_ID == MAX_DOMAIN_ID
    assert companion.outputs.px4_dds.SETPOINT_TOPIC == peer.SETPOINT_TOPIC


def test_px4_dds_section_defaults_and_contract_keys():
    config = config_from_mapping({"output": "px4-dds"}).px4_dds
    assert (config.domain_id, config.namespace, config.release, config.rates_topic, config.engage) == \
        (0, "", "1.16", "vehicle_odometry", False)
    config = config_from_mapping({"output": "px4-dds", "px4_dds": {
        "domain_id": 7, "namespace": "/uav1/", "release": "1.18", "rates_topic": "vehicle_angular_velocity",
        "engage": True}}).px4_dds
    assert (config.domain_id, config.namespace, config.release, config.rates_topic, config.engage) == \
        (7, "uav1", "1.18", "vehicle_angular_velocity", True)
    assert config_from_mapping({"output": "px4-dds", "px4_dds": {"release": 1.17}}).px4_dds.release == "1.17"


@pytest.mark.parametrize(("mapping", "message"), [
    ({"px4_dds": {"release": "1.14"}}, r"config\.px4_dds\.release: expected one of 1\.15, 1\.16, 1\.17, 1\.18, "
                                       r"found '1\.14'"),
    ({"px4_dds": {"domain_id": 233}}, r"config\.px4_dds\.domain_id: must be <= 232, found 233"),
    ({"px4_dds": {"namespace": "a b"}}, r"config\.px4_dds\.namespace: expected letters, digits"),
    ({"px4_dds": {"rates_topic": "sensor_combined"}}, r"config\.px4_dds\.rates_topic: 'sensor_combined' is not one"),
    ({"px4_dds": {"engage": "yes"}}, r"config\.px4_dds\.engage"),
    ({"px4_dds": {"domain": 1}}, r"config\.px4_dds: unknown key 'domain'"),
    ({"telemetry": "highres_imu"}, r"config\.telemetry: 'highres_imu' cannot be used with output px4-dds "
                                   r"\(read by px4-actuator-control only\)"),
    ({"actuator_group": 2}, r"config\.actuator_group: 2 cannot be used with output px4-dds"),
])
def test_px4_dds_config_errors_name_the_key(mapping, message):
    with pytest.raises(ConfigError, match=message):
        config_from_mapping({"output": "px4-dds", **mapping})


def test_another_outputs_keys_are_refused_with_the_readers_named():
    with pytest.raises(ConfigError, match=r"config\.px4_dds: a section cannot be used with output "
                                          r"px4-actuator-control \(read by px4-dds only\)"):
        config_from_mapping({"px4_dds": {"engage": True}})
    with pytest.raises(ConfigError, match=r"operators: \[\{'system_id': 255, 'component_id': 190\}\] cannot be "
                                          r"used with output ardupilot-lua \(read by px4-actuator-control, px4-dds"):
        config_from_mapping({"output": "ardupilot-lua", "operators": [{"system_id": 255, "component_id": 190}]})
    config_from_mapping({"output": "ardupilot-lua", "telemetry": "attitude"})  # its default: nothing is lost


def test_scenarios_the_output_cannot_fly_are_refused():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    with pytest.raises(ConfigError, match=r"allocation\.axes: 'moments' cannot be used with output px4-dds"):
        build_loop(config_from_mapping({"output": "px4-dds"}), load_scenario("paper"), mav)
    with pytest.raises(ConfigError, match=r"vehicle_odometry comes at 100 Hz at most, scenario "
                                          r"'hover_motor_fault_hex_x' runs at 400 Hz"):
        build_loop(config_from_mapping({"output": "px4-dds"}), load_scenario("hover_motor_fault_hex_x"), mav)
    build_loop(config_from_mapping({"output": "px4-dds", "px4_dds": {"rates_topic": "vehicle_angular_velocity"}}),
               load_scenario("hover_motor_fault_hex_x"), mav)


class Bench:
    """The loop and the stub's vehicle, wired as the DDS link wires them (PX4's stamps: BOOT_US + t)."""

    def __init__(self, *, engage: bool = False, pilot: bool = True, planner: bool = True, **px4) -> None:
        self.scenario = load_scenario("px4_hover_fault")
        self.config = config_from_mapping({"output": "px4-dds", "px4_dds": {"engage": engage, **px4},
                                           "operators": [{"system_id": 255, "component_id": 190}]})
        self.loop, _ = build_loop(self.config, self.scenario, mavlink.MAVLink(None, srcSystem=1, srcComponent=191))
        self.vehicle = Px4Vehicle(self.scenario, Px4VehicleConfig(release=RELEASE, pilot_offboard=pilot))
        self.planner = self.vehicle.planner(self.scenario.period_s) if planner else None
        self.sent: list[tuple[float, object]] = []
        self.events: list[str] = []

    def feed(self, sample: object) -> list[object]:
        answers = self.loop.handle_input(sample, self.vehicle.time_s)
        for message in answers:
            self.sent.append((self.vehicle.time_s, message))
            name = type(message).__name__
            if name == "ActuatorMotors":
                self.vehicle.motors(message.control)
            elif name == "OffboardControlMode":
                self.vehicle.heartbeat(message.direct_actuator)
            elif name == "VehicleThrustSetpoint":
                self.vehicle.thrust_setpoint(message.xyz)
            elif name == "VehicleCommand":
                result = self.vehicle.command(message.command, message.param1, message.param2)
                self.loop.handle_input(TYPES["vehicle_command_ack"](command=message.command, result=result), 0.0)
        self.events += [text for _, text in self.loop.events]
        self.loop.events.clear()
        return answers

    def fly(self, seconds: float) -> None:
        vehicle = self.vehicle
        for k in range(round(seconds * self.scenario.rate_hz)):
            vehicle.step()
            stamp = BOOT_US + round(vehicle.time_s * 1e6)
            if k % 10 == 0:
                self.feed(TYPES["vehicle_status"](timestamp=stamp, arming_state=2 if vehicle.armed else 1,
                                                  nav_state=vehicle.nav_state))
            if self.planner is not None and k % 2 == 0:
                q_d, thrust = self.planner.setpoint(float(vehicle.position_m[2]), float(vehicle.velocity_m_s[2]),
                                                    tilt_cosine(vehicle.attitude_quaternion))
                self.feed(TYPES["vehicle_attitude_setpoint"](q_d=q_d.tolist(), thrust_body=[0.0, 0.0, -thrust]))
            self.feed(TYPES["vehicle_odometry"](timestamp=stamp, timestamp_sample=stamp,
                                                q=vehicle.attitude_quaternion.tolist(),
                                                angular_velocity=list(vehicle.measured_rates)))

    def sent_types(self, since_s: float = 0.0) -> set[str]:
        return {type(m).__name__ for t, m in self.sent if t >= since_s}


def test_heartbeat_only_until_px4_is_armed_in_offboard_then_motors_and_thrust_setpoint():
    bench = Bench()
    bench.fly(1.0)
    assert bench.sent_types() == {"OffboardControlMode"}  # PX4 flies itself; no mode or arm command
    assert not bench.loop.output.owns_actuators
    bench.fly(1.0)  # the pilot switches at 1.2 s of heartbeat
    switched_s = bench.vehicle.events.offboard_s[0]
    assert bench.sent_types(switched_s + 0.2) == {"ActuatorMotors", "OffboardControlMode", "VehicleThrustSetpoint"}
    heartbeats = [m for _, m in bench.sent if type(m).__name__ == "OffboardControlMode"]
    flags = {(m.position, m.velocity, m.acceleration, m.attitude, m.body_rate, m.thrust_and_torque,
              m.direct_actuator) for m in heartbeats}
    assert flags == {(False,) * 6 + (True,)} and len(heartbeats) == 200  # one per rate sample
    motors = [m for _, m in bench.sent if type(m).__name__ == "ActuatorMotors"]
    first = motors[0]
    assert first.timestamp == 0 and first.timestamp_sample > BOOT_US
    assert all(0.0 <= c <= 1.0 for m in motors for c in m.control[:6])
    assert all(math.isnan(c) for m in motors for c in m.control[6:])
    assert "companion: PX4 armed in offboard: the companion flies the motors (attitude and thrust)" in bench.events


def test_the_fault_is_flown_through_level_at_the_planners_altitude():
    bench = Bench()
    bench.fly(10.0)
    flight = bench.vehicle.statistics.as_dict()
    # outdoor_hover, motor 1 at 65 % from 5 s, in-process (no transport): measured 0.94 deg, 0.113 m.
    assert flight["max_tilt_after_fault_deg"] < 2.0 and flight["max_altitude_error_after_fault_m"] < 0.3
    assert bench.loop.counters.commands == bench.loop.output.report()["motor_samples"]


def test_without_a_setpoint_it_holds_level_at_the_last_thrust_and_says_so():
    bench = Bench()
    bench.fly(2.0)
    thrust = bench.loop.output.report()["thrust_norm"]
    bench.planner = None
    bench.fly(3.0)
    report = bench.loop.output.report()
    assert report["setpoint"] == "holding" and report["thrust_norm"] == thrust
    assert [e for e in bench.events if "holding level" in e] == \
        [f"companion: no attitude setpoint for 0.5 s: holding level at thrust {thrust:.3f}"]
    assert bench.vehicle.plant.tilt_rad < math.radians(1.0)  # measured 0.0007 rad
    assert bench.sent_types(4.9) == {"ActuatorMotors", "OffboardControlMode", "VehicleThrustSetpoint"}


def test_engage_requests_offboard_then_arms_once_each():
    bench = Bench(engage=True, pilot=False)
    bench.fly(3.0)
    commands = [(t, m) for t, m in bench.sent if type(m).__name__ == "VehicleCommand"]
    assert [(m.command, m.param1, m.param2) for _, m in commands][:1] == [(176, 1.0, 6.0)]
    assert [(m.command, m.param1) for _, m in commands][1:] == [(400, 1.0)]
    assert 1.2 <= commands[0][0] < 1.3  # once the heartbeat ran 1.2 s
    first = commands[0][1]
    assert (first.target_system, first.target_component, first.source_system, first.source_component,
            first.from_external, first.timestamp) == (1, 1, 1, 191, True, 0)
    assert bench.loop.output.report()["engage"] == "done" and bench.loop.output.owns_actuators


def test_engage_gives_up_after_five_refusals():
    bench = Bench(engage=True, pilot=False)
    bench.vehicle.command = lambda command, param1, param2: 1  # always refused
    bench.fly(8.0)
    commands = [m for _, m in bench.sent if type(m).__name__ == "VehicleCommand"]
    assert [m.command for m in commands] == [176] * 5  # one a second
    assert any(e.startswith("companion: engage given up") for e in bench.events)
    assert sum(e == "companion: PX4 answered VehicleCommand 176 with result 1" for e in bench.events) == 5


def test_mavlink_attitude_setpoints_from_an_operator():
    bench = Bench(planner=False)
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    heartbeat = vehicle.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)
    heartbeat.pack(vehicle)
    bench.loop.handle(heartbeat, 0.0)  # PX4's MAVLink link: operators are addressed through it
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    stranger = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)

    def setpoint(sender, q, thrust, type_mask=0):
        msg = sender.set_attitude_target_encode(0, 1, 191, type_mask, q, 0.0, 0.0, 0.0, thrust)
        msg.pack(sender)
        return bench.loop.handle(msg, 0.0)

    level = [1.0, 0.0, 0.0, 0.0]
    setpoint(gcs, level, 0.5)
    setpoint(stranger, level, 0.9)
    setpoint(gcs, [2.0, 0.0, 0.0, 0.0], 0.5)  # not a unit quaternion
    setpoint(gcs, level, 0.5, type_mask=mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
    counters, report = bench.loop.counters, bench.loop.output.report()
    assert (counters.operator_commands, counters.operator_unauthorised) == (3, 1)
    assert (report["setpoints"], report["setpoints_refused"]) == (1, 2)
    refusals = [e for e in bench.loop.events if "refused" in e[1] or "without an attitude" in e[1]]
    assert len(refusals) == 2


def test_replay_keys_and_carried_commands():
    output = Bench().loop.output
    motors = TYPES["actuator_motors"](timestamp_sample=123, control=[0.25] * 6 + [math.nan] * 6)
    key, bits = output.compared(motors)
    assert key == (123, 0) and bits.dtype == np.uint32 and bits.size == 12
    assert output.compared(TYPES["vehicle_thrust_setpoint"](timestamp_sample=123, xyz=[0, 0, -0.4]))[0] == (123, 1)
    assert output.compared(TYPES["offboard_control_mode"](direct_actuator=True)) is None
    sample, first, values = output.motor_commands(motors)
    assert (sample, first) == (123, 0) and values.tolist()[:6] == [0.25] * 6


def test_the_service_counts_only_owned_samples_for_its_watchdog():
    from companion.service import Service

    config = config_from_mapping({"output": "px4-dds", "connect": "udpin://127.0.0.1:0"})
    service = Service(config, load_scenario("px4_hover_fault"))
    sent: list[object] = []
    service.output_link.send = sent.append  # the DDS link's writers are not opened here
    service.link = SimpleNamespace(send=lambda packet: None, closed=False)  # nor the MAVLink link (STATUSTEXT)

    def odometry(k):
        stamp = BOOT_US + 10_000 * k
        return TYPES["vehicle_odometry"](timestamp=stamp, timestamp_sample=stamp, q=[1.0, 0.0, 0.0, 0.0],
                                         angular_velocity=[0.0, 0.0, 0.0])  # NaN by default: skipped

    for k in range(5):
        service.on_output_input(odometry(k))
    assert service.samples_arrived == 0 and len(sent) == 5  # heartbeats, not answers the watchdog waits for
    service.on_output_input(TYPES["vehicle_status"](arming_state=2, nav_state=14))
    for k in range(5, 10):
        service.on_output_input(odometry(k))
    assert service.samples_arrived == 5 == service.loop.counters.commands
    assert [type(m).__name__ for m in sent[-3:]] == ["ActuatorMotors", "OffboardControlMode", "VehicleThrustSetpoint"]


def test_replay_of_a_record_with_its_tlog_reproduces_a_run_flown_from_mavlink_setpoints(tmp_path):
    """What the service writes: DDS samples to the record, MAVLink to the .tlog, one clock; the record
    alone lacks the operator's setpoints, with the .tlog merged in every command comes back bit for bit."""
    from companion.replay import replay_log
    from ddsio import DdsRecorder
    from ddsio.px4_msgs import dds_type_name
    from ddsio.topics import topic_name
    from mavio.tlog import TlogWriter

    bench = Bench(planner=False)
    px4 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    clock = [1_800_000_000_000_000]

    def stamp() -> int:
        clock[0] += 37
        return clock[0]

    versions = {base: version for base, (_, version) in message_types(RELEASE).items()}
    with DdsRecorder(tmp_path / "run.ddsrec") as record, TlogWriter(tmp_path / "run.tlog") as tlog:

        def dds(direction: str, sample: object) -> None:
            base = next(base for base, cls in TYPES.items() if type(sample) is cls and base != "vehicle_attitude")
            record.write(direction, topic_name(base, versions[base]), dds_type_name(type(sample)),
                         sample.serialize(), stamp())

        def mav(sender: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> None:
            packet = msg.pack(sender)
            tlog.write(packet, stamp())
            bench.loop.handle(sender.decode(bytearray(packet)), clock[0] * 1e-6)

        mav(px4, px4.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4))
        original_feed = bench.feed

        def recorded_feed(sample: object) -> list[object]:
            dds("in", sample)
            answers = original_feed(type(sample).deserialize(sample.serialize()))  # float32, as DDS hands it over
            for answer in answers:
                dds("out", answer)
            return answers

        bench.feed = recorded_feed
        for second in range(4):
            bench.fly(0.5)
            thrust = 0.44 + 0.01 * second  # the operator's setpoints, over MAVLink only
            mav(gcs, gcs.set_attitude_target_encode(0, 1, 191, 0, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust))
            bench.fly(0.5)
    config = bench.config
    alone = replay_log(tmp_path / "run.ddsrec", config, bench.scenario)
    merged = replay_log(tmp_path / "run.ddsrec", config, bench.scenario, tlog=tmp_path / "run.tlog")
    assert merged.mismatches == 0 and merged.commands_compared == merged.commands_recorded > 400
    assert alone.mismatches > 0  # the record alone flies the hover thrust where the operator asked for more
    with pytest.raises(ConfigError, match=r"--tlog .*: only beside a DDS record"):
        replay_log(tmp_path / "run.tlog", config, bench.scenario, tlog=tmp_path / "run.tlog")
