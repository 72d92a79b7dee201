"""ControlLoop as a pure message handler: lock-on, validation, safety, health (no sockets)."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import ServiceConfig, config_from_mapping
from companion.loop import LoopState, build_loop
from mixers.errors import DesignError
from mixers.health import THRUST_FIT_BLOCK_S, THRUST_FIT_WINDOW_S
from mixers.scenario import load_scenario


class Autopilot:
    """Builds the messages a vehicle (system 1, component 1) would send."""

    def __init__(self, system=1, component=1):
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)

    def stamp(self, msg):
        msg.pack(self.mav)  # sets the source ids as a received message would have them
        return msg

    def heartbeat(self, type_=mavlink.MAV_TYPE_HEXAROTOR, autopilot=mavlink.MAV_AUTOPILOT_PX4):
        return self.stamp(self.mav.heartbeat_encode(type_, autopilot, 0, 0, mavlink.MAV_STATE_ACTIVE))

    def attitude(self, t_ms, p=0.0, q=0.0, r=0.0):
        return self.stamp(self.mav.attitude_encode(t_ms, 0, 0, 0, p, q, r))


def make_loop(scenario_name="paper", **config):
    scenario = load_scenario(scenario_name)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    loop, design = build_loop(config_from_mapping(config) if config else ServiceConfig(), scenario, mav)
    return loop, design


def locked_loop(scenario_name="paper", **config):
    loop, _ = make_loop(scenario_name, **config)
    vehicle = Autopilot()
    loop.handle(vehicle.heartbeat(), 0.0)
    return loop, vehicle


def test_waits_for_an_autopilot_heartbeat_and_ignores_others():
    loop, _ = make_loop()
    gcs, companion, vehicle = Autopilot(255, 190), Autopilot(1, 191), Autopilot(1, 1)
    assert loop.handle(vehicle.attitude(0), 0.0) == [], "no command before the autopilot is known"
    loop.handle(gcs.heartbeat(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID), 0.0)
    loop.handle(companion.heartbeat(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID), 0.0)
    assert loop.autopilot is None and loop.state is LoopState.WAITING
    loop.handle(vehicle.heartbeat(), 0.0)
    assert loop.autopilot == (1, 1) and loop.state is LoopState.ACTIVE
    # A spoofed vehicle on another system id cannot drive the loop.
    spoof = Autopilot(7, 1)
    assert loop.handle(spoof.attitude(100, 1.0, 1.0, 1.0), 0.1) == []
    assert loop.counters.foreign_messages == 1
    [command] = loop.handle(vehicle.attitude(100), 0.1)
    assert command.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
    assert (command.target_system, command.target_component) == (1, 1)
    assert command.time_usec == 100_000


def test_autopilot_system_id_can_be_pinned():
    loop, _ = make_loop(autopilot={"system_id": 3})
    loop.handle(Autopilot(1, 1).heartbeat(), 0.0)
    assert loop.autopilot is None
    loop.handle(Autopilot(3, 1).heartbeat(), 0.0)
    assert loop.autopilot == (3, 1)
    assert loop.mav.srcSystem == 3, "the companion speaks as part of the vehicle it serves"


def test_first_command_is_the_offline_controllers():
    loop, vehicle = locked_loop()
    [command] = loop.handle(vehicle.attitude(0), 0.0)
    scenario = load_scenario("paper")
    controller = scenario.controller(scenario.design())
    output = controller.step(np.zeros(3), np.deg2rad([5.0, 5.0, 5.0]))
    expected = scenario.command_map().to_normalised(output.u, np.empty(6), output.speeds)
    assert_allclose(command.controls[:6], expected, rtol=1e-7)  # float32 on the wire
    assert command.controls[6:] == [0.0, 0.0]


@pytest.mark.parametrize(
    ("rates", "counter"),
    [((math.nan, 0.0, 0.0), "skipped_non_finite"), ((0.0, math.inf, 0.0), "skipped_non_finite"),
     ((0.0, 0.0, 40.0), "skipped_implausible"), ((-1e30, 0.0, 0.0), "skipped_implausible")],
)
def test_bad_samples_are_skipped_and_counted(rates, counter):
    loop, vehicle = locked_loop()
    assert loop.handle(vehicle.attitude(0), 0.0) != []
    assert loop.handle(vehicle.attitude(100, *rates), 0.1) == []
    assert getattr(loop.counters, counter) == 1
    assert loop.handle(vehicle.attitude(200), 0.2) != [], "the loop goes on after a bad sample"


def test_old_and_duplicate_samples_are_skipped_and_reboot_restarts():
    loop, vehicle = locked_loop()
    loop.handle(vehicle.attitude(5000), 0.0)
    assert loop.handle(vehicle.attitude(5000), 0.1) == []  # duplicate (lockstep re-send)
    assert loop.handle(vehicle.attitude(4900), 0.1) == []  # older
    assert loop.counters.skipped_not_newer == 2
    assert loop.handle(vehicle.attitude(100, 0.01, 0.0, 0.0), 0.2) != []  # 4.9 s back: a reboot
    assert loop.counters.reboots == 1
    assert any("reboot" in text for _, text in loop.events)


def test_gap_resynchronises_without_touching_theta():
    loop, vehicle = locked_loop()
    for k in range(20):
        loop.handle(vehicle.attitude(100 * k, 0.001 * k), 0.1 * k)
    theta = loop.output.controller.theta_hat
    assert np.abs(theta).max() > 0
    loop.check_stale(2.0 + 0.6)  # 5 periods of 0.1 s without a valid sample
    assert loop.state is LoopState.STALE
    assert any("actuator commands stopped" in text for _, text in loop.events)
    [command] = loop.handle(vehicle.attitude(5000, 0.05, 0.0, 0.0), 5.0)
    assert command is not None and loop.state is LoopState.ACTIVE
    assert loop.counters.resyncs == 1
    assert np.array_equal(loop.output.controller.theta_hat, theta), "no jump in theta_hat on resume"
    assert_allclose(loop.output.controller.output.e, 0.0, atol=0), "tracking restarts from the measured state"


def test_operator_rate_commands_drive_the_reference():
    loop, vehicle = locked_loop("sine", reference_source="mavlink", max_command_rate_deg_s=20,
                                operators=[{"system_id": 255, "component_id": 190}])
    stranger = Autopilot(254, 190)
    stray = stranger.stamp(stranger.mav.set_attitude_target_encode(0, 1, 191, 0, [1, 0, 0, 0], 0.1, 0, 0, 0.5))
    loop.handle(stray, 0.0)
    assert (loop.counters.operator_commands, loop.counters.operator_unauthorised) == (0, 1), "not a configured operator"
    operator = Autopilot(255, 190)
    target = operator.stamp(operator.mav.set_attitude_target_encode(0, 1, 191, 0, [1, 0, 0, 0], 0.1, -0.2, 0.05, 0.5))
    loop.handle(target, 0.0)
    assert loop.counters.operator_commands == 1
    loop.handle(vehicle.attitude(0), 0.0)
    assert_allclose(loop._r, [0.1, -0.2, 0.05], rtol=1e-6)
    too_fast = operator.stamp(operator.mav.set_attitude_target_encode(0, 1, 191, 0, [1, 0, 0, 0], 1.0, 0, 0, 0.5))
    loop.handle(too_fast, 0.1)
    assert loop.counters.operator_rejected == 1
    assert any("refused" in text for _, text in loop.events)
    elsewhere = operator.stamp(operator.mav.set_attitude_target_encode(0, 1, 1, 0, [1, 0, 0, 0], 0.1, 0, 0, 0.5))
    loop.handle(elsewhere, 0.2)
    assert loop.counters.operator_commands == 1, "a rate target for another component is not ours"


def test_live_envelope_design_checks_the_bound_for_the_command_limit():
    _, design = make_loop("sine", reference_source="mavlink", max_command_rate_deg_s=5)
    # x_r* bounded for *any* command within 5 deg/s per axis exceeds x_r* along the paper's constant
    # command, so the bound (19) for live commands is tighter than the paper's 8.349e5.
    assert design.x_r_star > 0.182673
    assert design.eta0_max < 8.349e5
    # The paper's override (0.11 % above its own bound) does not stretch to this envelope.
    with pytest.raises(DesignError, match=r"eta0_override admits at most 1.01 times the bound"):
        make_loop("paper", reference_source="mavlink", max_command_rate_deg_s=5)


def test_health_messages_have_the_documented_names():
    loop, vehicle = locked_loop()
    for k in range(5):
        loop.handle(vehicle.attitude(100 * k), 0.1 * k)
    messages = loop.health_messages(1234)
    names = [(m.get_type(), m.name) for m in messages]
    floats = {name for kind, name in names if kind == "NAMED_VALUE_FLOAT"}
    vectors = [name for kind, name in names if kind == "DEBUG_VECT"]
    assert {"ERR_NORM", "LOOP_STATE", "ADAPT", "SKIPPED", *(f"EFF_{i}" for i in range(1, 7))} == floats
    assert vectors == [f"THETA_{i}" for i in range(1, 7)]
    theta = loop.output.controller.theta_hat
    vect = messages[-1]
    assert_allclose([vect.x, vect.y, vect.z], theta[5], rtol=0)
    for msg in messages:
        msg.pack(loop.mav)  # every health message encodes


def test_a_law_that_hands_over_reports_which_flies_and_its_quiet_weight():
    """The rigid body's default (indi_on_demand) adds INDI_ON and INDI_EASE; noise-free, any departure hands
    over to INDI once the detector's warm-up is over, with the quiet phase not eased."""
    loop, vehicle = locked_loop("hover_motor_fault", telemetry="highres_imu")
    g = 9.80665

    def floats():
        return {m.name: m.value for m in loop.health_messages(0) if m.get_type() == "NAMED_VALUE_FLOAT"}

    loop.handle(highres(vehicle, 0, -g), 0.0)
    assert floats()["INDI_ON"] == 0.0 and floats()["INDI_EASE"] == 0.0
    for k in range(1, 20):
        loop.handle(highres(vehicle, 10_000 * k, -g, p=0.01 * k), 0.01 * k)
    assert floats()["INDI_ON"] == 1.0 and floats()["INDI_EASE"] == 0.0
    assert any("indi flies from" in text for _, text in loop.events)


def test_saturation_is_counted_and_commands_stay_in_range():
    loop, vehicle = locked_loop()
    [command] = loop.handle(vehicle.attitude(0, 30.0, -30.0, 30.0), 0.0)  # implausibly fast but below 2000 deg/s
    assert loop.counters.saturated_steps == 1
    assert all(0.0 <= c <= 1.0 for c in command.controls)


def highres(vehicle, t_us, zacc, *, p=0.0, q=0.0, r=0.0):
    return vehicle.stamp(vehicle.mav.highres_imu_encode(t_us, 0.0, 0.0, zacc, p, q, r, 0, 0, 0, 0, 0, 0, 0,
                                                        0b111100))


def test_thrust_form_commands_absolute_speeds_and_eff_uses_zacc():
    loop, vehicle = locked_loop("hover_motor_fault", telemetry="highres_imu")
    scenario = load_scenario("hover_motor_fault")
    controller = scenario.controller(scenario.design())
    g, mass_kg = 9.80665, scenario.frame.mass_kg
    (command,) = loop.handle(highres(vehicle, 0, -g), 0.0)
    output = controller.step(np.zeros(3), np.zeros(3))
    assert output.speeds.value == "absolute"
    expected = scenario.command_map().to_normalised(output.u, np.empty(6), output.speeds)
    assert_allclose(command.controls[:6], expected, rtol=1e-7)  # float32 on the wire
    for k in range(1, 100):
        loop.handle(highres(vehicle, 10_000 * k, -g), 0.01 * k)
    assert_allclose(loop.output.effectiveness_estimate(), np.ones(6), rtol=0, atol=1e-9)
    # 10 % less thrust than commanded: once the thrust fit's window has left the full thrust behind (its
    # length and a block more), the estimate must explain exactly that thrust.
    settled = 100 + round((THRUST_FIT_WINDOW_S + 2.0 * THRUST_FIT_BLOCK_S) * 100)
    for k in range(100, settled):
        loop.handle(highres(vehicle, 10_000 * k, -0.9 * g), 0.01 * k)
    estimate = loop.output.effectiveness_estimate()
    speed_squared = np.array(command.controls[:6]) * scenario.frame.max_rotor_speed_rad_s**2
    thrust_N = float(np.sum(estimate * 8.0e-5 * speed_squared))
    assert thrust_N == pytest.approx(0.9 * mass_kg * g, rel=1e-5)
    names = {m.name: m.value for m in loop.health_messages(settled * 10) if m.get_type() == "NAMED_VALUE_FLOAT"}
    assert_allclose([names[f"EFF_{i}"] for i in range(1, 7)], estimate, rtol=1e-6)
