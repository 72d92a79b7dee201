"""The vehicle core without sockets: eq. (20) step by step, faults, parameters, commands, fallback."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pymavlink.dialects.v20 import common as mavlink

from mixers.actuation import MotorCommandMap
from mixers.design import plant_matrices
from mixers.errors import ConfigError
from mixers.geometry import effectiveness_matrix
from mixers.plants import RigidBodyPlant
from mixers.scenario import load_scenario, scenario_from_mapping
from sitl_stub.vehicle import Vehicle, VehicleConfig, parameter_names

GCS_SYSTEM, GCS_COMPONENT = 255, 190
_sender = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
_parser = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def wire(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """``msg`` as the vehicle receives it: packed by a ground station and parsed back."""
    (decoded,) = _parser.parse_buffer(msg.pack(_sender))
    return decoded


def scenario_mapping(**overrides: object) -> dict:
    mapping = {
        "vehicle": "paper_hexacopter",
        "model": "linear",
        "rate_hz": 10,
        "duration_s": 5,
        "reference_model": {"continuous_A": [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]},
        "reference": {"type": "constant", "value_deg_s": [5, 5, 5]},
        "effectiveness": [1, 0.8, 0.7, 0.9, 1, 0.9],
        "adaptation": {"enabled": False},
    }
    mapping.update(overrides)
    return mapping


def make_vehicle(*, lockstep: bool = True, **overrides: object) -> Vehicle:
    config_keys = {"start_armed", "telemetry_hz", "highres_imu", "fallback_timeout_s"}
    config = {k: overrides.pop(k) for k in list(overrides) if k in config_keys}
    scenario = scenario_from_mapping(scenario_mapping(**overrides))
    return Vehicle(scenario, VehicleConfig(lockstep=lockstep, **config))


def actuator(controls: list[float], target_system: int = 1) -> mavlink.MAVLink_message:
    padded = list(controls) + [0.0] * (8 - len(controls))
    return wire(mavlink.MAVLink_set_actuator_control_target_message(0, 0, target_system, 1, padded))


def command(cmd: int, *params: float, target_system: int = 1) -> mavlink.MAVLink_message:
    values = list(params) + [0.0] * (7 - len(params))
    return wire(mavlink.MAVLink_command_long_message(target_system, 1, cmd, 0, *values))


def param_set(name: str, value: float) -> mavlink.MAVLink_message:
    return wire(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))


def of_type(msgs: list, name: str) -> list:
    return [m for m in msgs if m.get_type() == name]


def texts(msgs: list) -> list[str]:
    """STATUSTEXT texts, MAVLink 2 chunks (same non-zero id) joined."""
    joined: list[str] = []
    for m in of_type(msgs, "STATUSTEXT"):
        if m.id != 0 and m.chunk_seq > 0:
            joined[-1] += m.text
        else:
            joined.append(m.text)
    return joined


def ack_result(msgs: list, cmd: int) -> int:
    (ack,) = of_type(msgs, "COMMAND_ACK")
    assert ack.command == cmd
    assert (ack.target_system, ack.target_component) == (GCS_SYSTEM, GCS_COMPONENT)
    return ack.result


def float32_commands(rng: np.random.Generator, motors: int) -> list[float]:
    """Commands exactly representable in float32, so the wire does not round them."""
    return np.float32(rng.uniform(0.3, 0.7, motors)).astype(float).tolist()


def test_lockstep_linear_reproduces_eq_20_step_by_step() -> None:
    vehicle = make_vehicle()
    scenario = vehicle.scenario
    A, B = plant_matrices(scenario.frame.inertia_kg_m2, scenario.period_s)
    M = effectiveness_matrix(scenario.frame)
    command_map = MotorCommandMap.for_frame(scenario.frame)
    lam = scenario.effectiveness
    rng = np.random.default_rng(1)
    x = np.zeros(3)
    for k in range(30):
        c = float32_commands(rng, 6)
        out = vehicle.receive(actuator(c))
        u = np.array(c) * command_map.max_speed_squared - command_map.hover_speed_squared
        x = A @ x + B @ M @ (lam * u)  # eq. (20)
        (att,) = of_type(out, "ATTITUDE")
        # Same arithmetic in a different order: agreement to rounding, rates ~1e-2 rad/s.
        assert_allclose([att.rollspeed, att.pitchspeed, att.yawspeed], x, rtol=0, atol=1e-12)
        assert att.time_boot_ms == (k + 1) * 100
    assert vehicle.step_index == 30
    assert vehicle.counters.actuator_commands == 30
    assert np.linalg.norm(x) > 1e-3  # the commands did move the plant


def test_scheduled_step_fault_acts_at_first_step_with_t_at_or_after_time() -> None:
    vehicle = make_vehicle(faults=[{"time_s": 1.0, "motor": 3, "effectiveness": 0.5}])
    hover = [float(np.float32(c)) for c in vehicle.applied_commands_norm]
    announced_at = []
    for k in range(15):
        before = vehicle.effectiveness[2]
        out = vehicle.receive(actuator(hover))
        if texts(out):
            announced_at.append((k, texts(out)))
        expected_in_step = 0.5 if k >= 10 else 0.7  # step k spans [k/10, (k+1)/10)
        assert vehicle.effectiveness[2] == expected_in_step, k
        assert before == (0.5 if k > 10 else 0.7)
    assert announced_at == [(10, ["motor 3 effectiveness 0.70 -> 0.50 (schedule)"])]


def test_scheduled_ramp_moves_linearly_and_is_announced_once() -> None:
    vehicle = make_vehicle(faults=[{"time_s": 0.5, "motor": 1, "effectiveness": 0.0, "ramp_s": 1.0}])
    hover = vehicle.applied_commands_norm.tolist()
    values, announcements = [], []
    for _ in range(20):
        announcements += texts(vehicle.receive(actuator(hover)))
        values.append(vehicle.effectiveness[0])
    t_s = np.arange(20) / 10.0
    expected = np.clip(1.0 - (t_s - 0.5), 0.0, 1.0)
    assert_allclose(values, expected, rtol=0, atol=1e-12)
    assert announcements == ["motor 1 effectiveness 1.00 -> 0.00 (schedule, ramp 1 s)"]


def test_actuator_commands_map_through_motor_command_map_and_bad_values_are_clipped() -> None:
    vehicle = make_vehicle()
    controls = [math.nan, math.inf, -math.inf, -0.5, 2.0, 0.25]
    out = vehicle.receive(actuator(controls))
    assert vehicle.counters.rejected_values == 5
    assert_allclose(vehicle.applied_commands_norm, [0.0, 1.0, 0.0, 0.0, 1.0, 0.25], rtol=0, atol=1e-15)
    assert np.all(np.isfinite(vehicle.rates_rad_s))
    assert of_type(out, "ATTITUDE")


def test_valid_commands_map_bit_for_bit_as_the_ufunc_formula() -> None:
    """The float path of valid commands gives u = c w_max^2 - w_h^2 exactly as the NumPy ufuncs
    (the same two IEEE operations per motor), including the bounds 0 and 1 and subnormals."""
    vehicle = make_vehicle()
    command_map = vehicle.command_map
    rng = np.random.default_rng(7)
    cases = [rng.uniform(0.0, 1.0, 6) for _ in range(500)]
    cases += [np.array([0.0, 1.0, 5e-324, 1.0 - 2**-53, 0.5, 0.0]), np.zeros(6), np.ones(6)]
    for c in cases:
        controls = np.float32(c).astype(float).tolist()  # what #139 carries
        vehicle.receive(actuator(controls))
        expected = np.array(controls) * command_map.max_speed_squared - command_map.hover_speed_squared
        assert vehicle._commanded_u.tobytes() == expected.tobytes()
    assert vehicle.counters.rejected_values == 0


def test_actuator_output_status_reports_applied_commands_at_most_50_hz() -> None:
    vehicle = make_vehicle(rate_hz=200)
    assert vehicle.actuator_status_decimation == 4
    statuses = []
    for k in range(8):
        c = [0.1 * (k % 5)] * 6
        replies = vehicle.receive(actuator(c))
        assert of_type(replies, "ATTITUDE") and not of_type(replies, "ACTUATOR_OUTPUT_STATUS")  # the sample alone
        statuses += [(k, m) for m in of_type(vehicle.deferred_messages(), "ACTUATOR_OUTPUT_STATUS")]
        assert vehicle.deferred_messages() == []  # taken once
    assert [k for k, _ in statuses] == [3, 7]
    k, status = statuses[-1]
    assert status.active == 0b111111
    assert status.time_usec == k * 5000  # start of the step the command acted over
    assert_allclose(status.actuator[:6], [0.1 * (k % 5)] * 6, rtol=1e-7, atol=0)  # float32 controls
    assert status.actuator[6:] == [0.0] * 26


def test_a_deferred_status_reports_the_step_it_belongs_to_when_taken_late() -> None:
    """Built when taken, from what its own step applied, not from later commands."""
    vehicle = make_vehicle(rate_hz=200)
    for _ in range(4):
        vehicle.receive(actuator([0.25] * 6))
    vehicle.receive(actuator([0.75] * 6))  # step 4: no status due, the one of step 3 still waits
    (status,) = vehicle.deferred_messages()
    assert status.time_usec == 3 * 5000
    assert_allclose(status.actuator[:6], [0.25] * 6, rtol=1e-7, atol=0)


def test_messages_for_other_systems_and_unknown_messages_are_ignored() -> None:
    vehicle = make_vehicle()
    assert vehicle.receive(actuator([0.5] * 6, target_system=7)) == []
    assert vehicle.receive(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, target_system=7)) == []
    assert vehicle.receive(wire(mavlink.MAVLink_system_time_message(0, 0))) == []
    assert vehicle.counters.ignored_not_for_us == 2
    assert vehicle.counters.ignored_messages == 1
    assert vehicle.step_index == 0 and vehicle.armed


def test_heartbeat_reports_frame_type_px4_and_arming() -> None:
    vehicle = make_vehicle()
    heartbeat, sys_status = vehicle.heartbeat_messages()
    assert heartbeat.type == mavlink.MAV_TYPE_HEXAROTOR
    assert heartbeat.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert heartbeat.system_status == mavlink.MAV_STATE_ACTIVE
    assert sys_status.get_type() == "SYS_STATUS"
    out = vehicle.receive(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0))
    assert ack_result(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED
    heartbeat, _ = vehicle.heartbeat_messages()
    assert not heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert heartbeat.system_status == mavlink.MAV_STATE_STANDBY


@pytest.mark.parametrize(("frame", "mav_type"), [("quad_x", mavlink.MAV_TYPE_QUADROTOR),
                                                  ("octo_x", mavlink.MAV_TYPE_OCTOROTOR)])
def test_heartbeat_type_follows_motor_count(frame: str, mav_type: int) -> None:
    motors = 4 if frame == "quad_x" else 8
    vehicle = make_vehicle(vehicle=frame, effectiveness=[1.0] * motors)
    assert vehicle.heartbeat_messages()[0].type == mav_type
    assert len(parameter_names(motors)) == motors + 4


def test_disarmed_ignores_commands_and_holds_hover_trim() -> None:
    vehicle = make_vehicle(start_armed=False)
    out = vehicle.receive(actuator([1.0] * 6))
    assert vehicle.counters.ignored_disarmed == 1
    assert vehicle.step_index == 1  # lockstep keeps stepping
    assert_allclose(vehicle.rates_rad_s, 0.0, rtol=0, atol=1e-15)
    assert of_type(out, "ATTITUDE")
    assert vehicle.receive(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 2))[0].result == mavlink.MAV_RESULT_DENIED
    out = vehicle.receive(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    assert ack_result(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED
    assert texts(out) == ["armed"]
    vehicle.receive(actuator([1.0, 0.0, 0.0, 1.0, 1.0, 0.0]))
    assert np.linalg.norm(vehicle.rates_rad_s) > 0.0


def test_param_set_motor_effectiveness_overrides_the_schedule() -> None:
    vehicle = make_vehicle(faults=[{"time_s": 0.2, "motor": 3, "effectiveness": 0.1}])
    out = vehicle.receive(param_set("SIM_MOT3_EFF", 0.5))
    (value,) = of_type(out, "PARAM_VALUE")
    assert (value.param_id, value.param_value, value.param_index, value.param_count) == ("SIM_MOT3_EFF", 0.5, 2, 10)
    assert value.param_type == mavlink.MAV_PARAM_TYPE_REAL32
    assert texts(out) == ["motor 3 effectiveness 0.70 -> 0.50 (param)"]
    hover = vehicle.applied_commands_norm.tolist()
    for _ in range(5):
        assert texts(vehicle.receive(actuator(hover))) == []
    assert vehicle.effectiveness[2] == 0.5


@pytest.mark.parametrize(("name", "value"), [("SIM_MOT3_EFF", 1.5), ("SIM_MOT1_EFF", -0.1), ("SIM_MOT2_EFF", math.nan),
                                             ("SIM_TELEM_EN", 0.5), ("SIM_FALLBACK_S", 0.0), ("SYS_FAILURE_EN", 2.0),
                                             ("SIM_GYRO_STUCK", 0.5)])
def test_param_set_out_of_range_is_refused_with_the_unchanged_value(name: str, value: float) -> None:
    vehicle = make_vehicle()
    before = {m.param_id: m.param_value for m in vehicle.receive(
        wire(mavlink.MAVLink_param_request_list_message(1, 1)))}
    out = vehicle.receive(param_set(name, value))
    (reply,) = of_type(out, "PARAM_VALUE")
    assert reply.param_id == name
    assert reply.param_value == pytest.approx(before[name], abs=0)
    (text,) = texts(out)
    assert text.startswith(f"param {name}: ")
    assert vehicle.counters.params_refused == 1


def test_param_set_unknown_name_gets_a_statustext_only() -> None:
    vehicle = make_vehicle()
    out = vehicle.receive(param_set("NO_SUCH_PARAM", 1.0))
    assert texts(out) == ["param set: unknown parameter 'NO_SUCH_PARAM'"]
    assert not of_type(out, "PARAM_VALUE")


def test_param_list_and_read_by_id_and_index() -> None:
    vehicle = make_vehicle()
    listing = vehicle.receive(wire(mavlink.MAVLink_param_request_list_message(1, 1)))
    names = parameter_names(6)
    assert [m.param_id for m in listing] == names
    assert [m.param_index for m in listing] == list(range(10))
    assert {m.param_count for m in listing} == {10}
    assert_allclose([m.param_value for m in listing], [1, 0.8, 0.7, 0.9, 1, 0.9, 1, 0.5, 1, 0], rtol=1e-7)
    (by_id,) = vehicle.receive(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_FALLBACK_S", -1)))
    assert (by_id.param_index, by_id.param_value) == (7, 0.5)
    (by_index,) = vehicle.receive(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"", 8)))
    assert by_index.param_id == "SYS_FAILURE_EN"
    assert vehicle.receive(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"", 99))) == []
    assert vehicle.receive(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"NOPE", -1))) == []


def test_inject_failure_off_and_ok() -> None:
    vehicle = make_vehicle(faults=[{"time_s": 0.0, "motor": 2, "effectiveness": 0.6}])
    vehicle.receive(actuator([0.5] * 6))  # t = 0 fault applied: motor 2 at 0.6
    inject = mavlink.MAV_CMD_INJECT_FAILURE
    unit = mavlink.FAILURE_UNIT_SYSTEM_MOTOR
    out = vehicle.receive(command(inject, unit, mavlink.FAILURE_TYPE_OFF, 2))
    assert ack_result(out, inject) == mavlink.MAV_RESULT_ACCEPTED
    assert texts(out) == ["motor 2 effectiveness 0.60 -> 0.00 (inject off)"]
    assert vehicle.effectiveness[1] == 0.0
    out = vehicle.receive(command(inject, unit, mavlink.FAILURE_TYPE_OK, 2))
    assert ack_result(out, inject) == mavlink.MAV_RESULT_ACCEPTED
    assert vehicle.effectiveness[1] == 0.6  # back to the scenario's value now
    out = vehicle.receive(command(inject, unit, mavlink.FAILURE_TYPE_OFF, 0))
    assert ack_result(out, inject) == mavlink.MAV_RESULT_ACCEPTED
    assert_allclose(vehicle.effectiveness, 0.0, rtol=0, atol=0)
    assert len(texts(out)) == 6
    out = vehicle.receive(command(inject, unit, mavlink.FAILURE_TYPE_OK, 0))
    assert_allclose(vehicle.effectiveness, [1, 0.6, 0.7, 0.9, 1, 0.9], rtol=0, atol=0)


@pytest.mark.parametrize(("params", "result"), [
    ((mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF, 7), mavlink.MAV_RESULT_DENIED),
    ((mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF, 1.5), mavlink.MAV_RESULT_DENIED),
    ((mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF, -1), mavlink.MAV_RESULT_DENIED),
    ((mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_STUCK, 1), mavlink.MAV_RESULT_UNSUPPORTED),
    ((mavlink.FAILURE_UNIT_SENSOR_GYRO, mavlink.FAILURE_TYPE_OFF, 1), mavlink.MAV_RESULT_UNSUPPORTED),
])
def test_inject_failure_refusals(params: tuple[float, ...], result: int) -> None:
    vehicle = make_vehicle()
    out = vehicle.receive(command(mavlink.MAV_CMD_INJECT_FAILURE, *params))
    assert ack_result(out, mavlink.MAV_CMD_INJECT_FAILURE) == result
    assert_allclose(vehicle.effectiveness, vehicle.scenario.effectiveness, rtol=0, atol=0)


def test_inject_failure_denied_when_sys_failure_en_is_0() -> None:
    vehicle = make_vehicle()
    vehicle.receive(param_set("SYS_FAILURE_EN", 0))
    out = vehicle.receive(command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_MOTOR,
                                  mavlink.FAILURE_TYPE_OFF, 1))
    assert ack_result(out, mavlink.MAV_CMD_INJECT_FAILURE) == mavlink.MAV_RESULT_DENIED
    assert vehicle.effectiveness[0] == 1.0


def test_command_int_is_handled_like_command_long() -> None:
    vehicle = make_vehicle()
    msg = wire(mavlink.MAVLink_command_int_message(1, 1, 0, mavlink.MAV_CMD_INJECT_FAILURE, 0, 0,
                                                   mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF,
                                                   4, 0, 0, 0, 0))
    assert ack_result(vehicle.receive(msg), mavlink.MAV_CMD_INJECT_FAILURE) == mavlink.MAV_RESULT_ACCEPTED
    assert vehicle.effectiveness[3] == 0.0


def test_unknown_command_is_unsupported_and_requests_are_answered() -> None:
    vehicle = make_vehicle()
    out = vehicle.receive(command(mavlink.MAV_CMD_NAV_TAKEOFF))
    assert ack_result(out, mavlink.MAV_CMD_NAV_TAKEOFF) == mavlink.MAV_RESULT_UNSUPPORTED
    out = vehicle.receive(command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert ack_result(out, mavlink.MAV_CMD_REQUEST_MESSAGE) == mavlink.MAV_RESULT_ACCEPTED
    (version,) = of_type(out, "AUTOPILOT_VERSION")
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert out[0].get_type() == "COMMAND_ACK"  # the ACK goes first
    out = vehicle.receive(command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1))
    assert of_type(out, "AUTOPILOT_VERSION")
    out = vehicle.receive(command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999))
    assert ack_result(out, mavlink.MAV_CMD_REQUEST_MESSAGE) == mavlink.MAV_RESULT_DENIED
    out = vehicle.receive(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0))
    assert ack_result(out, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) == mavlink.MAV_RESULT_ACCEPTED
    out = vehicle.receive(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1000))
    assert ack_result(out, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) == mavlink.MAV_RESULT_UNSUPPORTED
    assert vehicle.counters.commands == 6 and vehicle.counters.commands_refused == 3


def test_lockstep_first_sample_on_first_peer_heartbeat() -> None:
    vehicle = make_vehicle(highres_imu=True)
    heartbeat = wire(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3))
    first = vehicle.receive(heartbeat)
    assert [m.get_type() for m in first] == ["HEARTBEAT", "SYS_STATUS", "ATTITUDE", "HIGHRES_IMU"]
    assert first[2].time_boot_ms == 0 and first[3].time_usec == 0
    assert vehicle.receive(heartbeat) == []
    assert vehicle.peer_seen


def test_telemetry_decimation_and_sim_telem_en() -> None:
    vehicle = make_vehicle(lockstep=False, rate_hz=100, telemetry_hz=25)
    assert vehicle.telemetry_decimation == 4
    samples = [m.time_boot_ms for k in range(12) for m in of_type(vehicle.step(), "ATTITUDE")]
    assert samples == [40, 80, 120]
    vehicle.receive(param_set("SIM_TELEM_EN", 0))
    assert not any(of_type(vehicle.step(), "ATTITUDE") for _ in range(12))


def test_telemetry_faster_than_the_control_rate_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="telemetry_hz"):
        make_vehicle(lockstep=False, telemetry_hz=20)


def test_fallback_engages_after_timeout_and_releases_on_commands() -> None:
    vehicle = make_vehicle(lockstep=False, rate_hz=50, fallback_timeout_s=0.1)
    # A command that spins the vehicle up, then silence.
    vehicle.receive(actuator([0.6, 0.4, 0.6, 0.4, 0.6, 0.4]))
    engaged = []
    for k in range(40):
        engaged += [(k, t) for t in texts(vehicle.step()) if t.startswith("fallback")]
    (k, _), = engaged
    assert k == 6  # first step with t_k - t_last > 0.1 s: t_k = 0.12 s
    assert vehicle.mode == "fallback" and vehicle.counters.fallback_engagements == 1
    norms = [np.linalg.norm(vehicle.rates_rad_s)]
    for _ in range(200):
        vehicle.step()
        norms.append(np.linalg.norm(vehicle.rates_rad_s))
    # PX4's rate controller and allocator (stock gains) towards zero rates: over these 4 s the rates fall to
    # 0.38 of the start (measured 0.0275 -> 0.0105 rad/s; 0.29 at 1 s, 0.25 at 2 s, the PID's slow yaw tail
    # after that), below exp(-0.1 t) of the pseudo-inverse this replaced (0.67).
    assert norms[-1] < math.exp(-0.1 * 4.0) * norms[0]
    assert min(norms[:60]) < 0.5 * norms[0]
    out = vehicle.receive(actuator(vehicle.applied_commands_norm.tolist()))
    assert vehicle.mode == "offboard" and vehicle.counters.fallback_releases == 1
    assert any(t.startswith("offboard: actuator commands resumed") for t in texts(out))


def test_lockstep_never_falls_back() -> None:
    vehicle = make_vehicle(fallback_timeout_s=0.01)
    for _ in range(20):
        vehicle.step()
    assert vehicle.mode == "offboard"


def test_long_statustext_is_sent_in_chunks() -> None:
    vehicle = make_vehicle()
    text = "x" * 49 + "yz" + "w" * 49
    chunks = vehicle.statustext(text)
    assert [c.chunk_seq for c in chunks] == [0, 1, 2]
    assert len({c.id for c in chunks}) == 1 and chunks[0].id != 0
    assert "".join(c.text for c in chunks) == text
    exact = vehicle.statustext("a" * 100)
    assert [len(c.text) for c in exact] == [50, 50, 0]


def test_rigid_body_scenario_flies_at_hover(tmp_path: Path) -> None:
    scenario = scenario_from_mapping(scenario_mapping(vehicle="hex_x", model="rigid_body", rate_hz=250,
                                                      effectiveness=[1.0] * 6))
    vehicle = Vehicle(scenario, VehicleConfig(lockstep=True))
    hover = vehicle.applied_commands_norm.tolist()
    for _ in range(50):
        (att,) = of_type(vehicle.receive(actuator(hover)), "ATTITUDE")
    # float32 hover commands: residual moment ~1e-7 of full scale over 0.2 s.
    assert_allclose([att.rollspeed, att.pitchspeed, att.yawspeed], 0.0, rtol=0, atol=1e-3)


def test_the_scenario_environment_reaches_the_attitude_rates() -> None:
    """outdoor_hover through the scenario: ATTITUDE carries the plant's filtered, vibrating, turbulence-driven
    rates, sample for sample those of the plant the scenario builds on its own (same seed)."""
    mapping = scenario_mapping(vehicle="hex_x", model="rigid_body", rate_hz=250, effectiveness=[1.0] * 6,
                               simulation={"environment": "outdoor_hover", "seed": 5})
    scenario = scenario_from_mapping(mapping)
    vehicle = Vehicle(scenario, VehicleConfig(lockstep=True))
    plant = RigidBodyPlant.from_scenario(scenario)
    hover = vehicle.applied_commands_norm.tolist()
    u = MotorCommandMap.for_frame(scenario.frame).from_normalised(np.array(hover, dtype=np.float32).astype(float))
    for _ in range(100):
        (att,) = of_type(vehicle.receive(actuator(hover)), "ATTITUDE")
        plant.step(u, np.ones(6))
        assert [att.rollspeed, att.pitchspeed, att.yawspeed] == pytest.approx(plant.rates_rad_s, rel=1e-6, abs=1e-7)
    assert np.linalg.norm(plant.rates_rad_s - plant.true_rates_rad_s) > 1e-4  # the gyro is not the body


def test_frame_without_enough_motors_support_is_refused() -> None:
    scenario = load_scenario("paper")
    with pytest.raises(ConfigError, match="system_id"):
        Vehicle(scenario, VehicleConfig(system_id=0))


def test_highres_imu_zacc_is_minus_thrust_over_mass_on_the_rigid_body() -> None:
    vehicle = make_vehicle(highres_imu=True, model="rigid_body", rate_hz=100, effectiveness=[1, 1, 1, 1, 0.5, 1],
                           simulation={"accel_noise_m_s2": 0.05, "seed": 3})
    zacc = []
    for _ in range(200):
        (imu,) = of_type(vehicle.step(), "HIGHRES_IMU")
        assert imu.fields_updated & 0b100, "zacc marked as updated"
        zacc.append(imu.zacc)
    # Hover trim with motor 5 at half effectiveness: T = (5.5 / 6) m g, so f_z = -(5.5 / 6) g;
    # 200 samples of 0.05 m/s^2 noise: the mean within 4 sigma = 0.014 m/s^2.
    assert abs(np.mean(zacc) + 5.5 / 6 * 9.80665) < 4 * 0.05 / math.sqrt(200)
    assert 0.03 < np.std(zacc) < 0.07
    # The linear model has no thrust: zacc stays 0 and only the gyro fields are marked.
    (linear,) = of_type(make_vehicle(highres_imu=True).step(), "HIGHRES_IMU")
    assert linear.zacc == 0.0 and not linear.fields_updated & 0b100


def test_fallback_uses_the_scenarios_axes() -> None:
    vehicle = make_vehicle(lockstep=False, model="rigid_body", rate_hz=100, fallback_timeout_s=0.05,
                           allocation={"axes": "moments_and_thrust"})
    for _ in range(10):
        vehicle.step()
    assert vehicle.mode == "fallback"
    # The pseudo-inverse of M_T allocates the hover thrust as well as the moments: the commanded
    # absolute squared speeds produce exactly m g (the moments form would leave it to the trim).
    k_l, mass_kg = 8.0e-5, 30.0
    thrust_N = k_l * 1200.0**2 * float(np.sum(vehicle.applied_commands_norm))
    assert thrust_N == pytest.approx(mass_kg * 9.80665, rel=1e-9)
    assert not np.allclose(vehicle.applied_commands_norm, vehicle.applied_commands_norm[0])  # moments too


def test_gyro_stuck_freezes_the_reported_rates_while_the_plant_moves() -> None:
    """SIM_GYRO_STUCK 1: ATTITUDE and HIGHRES_IMU repeat the last rates sent; the plant goes on; 0 releases."""
    vehicle = make_vehicle(highres_imu=True)
    out = vehicle.receive(actuator([0.6, 0.4, 0.5, 0.6, 0.4, 0.5]))
    (last,) = of_type(out, "ATTITUDE")
    out = vehicle.receive(param_set("SIM_GYRO_STUCK", 1))
    assert texts(out) == ["rate sensor frozen at its last value (param)"]
    for _ in range(3):
        out = vehicle.receive(actuator([0.6, 0.4, 0.5, 0.6, 0.4, 0.5]))
        (attitude,) = of_type(out, "ATTITUDE")
        (imu,) = of_type(out, "HIGHRES_IMU")
        assert (attitude.rollspeed, attitude.pitchspeed, attitude.yawspeed) == (
            last.rollspeed, last.pitchspeed, last.yawspeed)
        assert (imu.xgyro, imu.ygyro, imu.zgyro) == (last.rollspeed, last.pitchspeed, last.yawspeed)
    assert abs(vehicle.rates_rad_s[0] - last.rollspeed) > 1e-3, "the plant kept moving"
    assert texts(vehicle.receive(param_set("SIM_GYRO_STUCK", 0))) == ["rate sensor live again (param)"]
    (attitude,) = of_type(vehicle.receive(actuator([0.5] * 6)), "ATTITUDE")
    assert attitude.rollspeed == pytest.approx(vehicle.rates_rad_s[0], rel=1e-6)


def test_gyro_stuck_from_the_scenario_time_on() -> None:
    vehicle = make_vehicle(simulation={"gyro_stuck_at_s": 0.3})
    rolls, announced = [], []
    for _ in range(6):
        out = vehicle.receive(actuator([0.6, 0.4, 0.5, 0.6, 0.4, 0.5]))
        announced += texts(out)
        rolls.append(of_type(out, "ATTITUDE")[0].rollspeed)
    assert announced == ["rate sensor frozen at its last value (schedule)"]
    assert rolls[2] == rolls[3] == rolls[4] == rolls[5] != rolls[1], "frozen at its reading at 0.3 s"


def test_rigid_body_reports_position_and_attitude_quaternion_with_the_status() -> None:
    """Translation beside the rigid body: hover trim holds the start point, no thrust falls (NED z grows)."""
    vehicle = make_vehicle(model="rigid_body", rate_hz=100, effectiveness=[1.0] * 6)
    hover = (vehicle.command_map.hover_speed_squared / vehicle.command_map.max_speed_squared).tolist()
    reports = []
    for _ in range(50):
        vehicle.receive(actuator(hover))
        reports += vehicle.deferred_messages()
    position, quaternion = of_type(reports, "LOCAL_POSITION_NED"), of_type(reports, "ATTITUDE_QUATERNION")
    assert len(position) == len(quaternion) == 25  # with every ACTUATOR_OUTPUT_STATUS: 50 Hz of 100
    # Hover trim is m g but for the float32 controls' rounding: measured 1.5e-8 m from the start point.
    assert max(abs(m.z) for m in position) < 1e-6 and position[-1].time_boot_ms == 500
    assert quaternion[-1].q1 == pytest.approx(1.0) and quaternion[-1].time_boot_ms == 500
    for _ in range(50):
        vehicle.receive(actuator([0.0] * 6))
        reports += vehicle.deferred_messages()
    falling = of_type(reports, "LOCAL_POSITION_NED")[25:]
    # Rotors spinning down (25 ms lag) and the drag take little off free fall: 0.5 s of it gives
    # g t^2 / 2 = 1.23 m; measured 1.096 m, 4.48 m/s.
    assert 0.9 < falling[-1].z < 1.23 and falling[-1].vz > 4.0
