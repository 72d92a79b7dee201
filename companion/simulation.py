"""Offline closed-loop simulation: the live service's control chain against a plant model.

At each step k = 0..N-1 (t = k / rate_hz) the plant's measured rates go, as the rate-sample
message the autopilot would send (HIGHRES_IMU with the body-z specific force on the rigid body,
ATTITUDE on the linear model), into the same :class:`companion.loop.ControlLoop` and output the
service runs: sample validation, the sample gate, the controller, the adaptation monitor and its
fall-back, the projection radius. The command the loop answers with drives the plant over the
period, with Lambda(t_k) (initial degradation plus scheduled faults); a sample the loop does not
answer leaves the last command in force, as an autopilot holds it. Messages are handed over
in-process, unpacked, so the numbers are the controller's doubles (the wire's float32 rounding is
the demo's, :mod:`companion.demo`).

``live_chain=False`` steps the controller directly, without the gate and the monitor (what the
campaign engine's batches do); the summary says which ran.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavio.codec import stamp_source
from mixers.allocation.oracle import OracleAllocator
from mixers.controller import RateController
from mixers.design import Design
from mixers.feedback.base import handover_law
from mixers.plants import RatePlant, make_plant
from mixers.safe_adaptation import AdaptState
from mixers.scenario import AXES, Scenario

from .config import ServiceConfig
from .loop import ControlLoop, build_loop
from .outputs.px4_actuator_control import Px4ActuatorControl
from .trajectory import Trajectory

#: The autopilot the offline chain pretends to be (the config's default ids).
_AUTOPILOT = (1, 1)


def offline_config(scenario: Scenario) -> ServiceConfig:
    """The service config of an offline run: the SITL stub's link, HIGHRES_IMU where the plant has an
    accelerometer (its ``zacc`` feeds ``EFF_i``), ATTITUDE otherwise."""
    return ServiceConfig(scenario=scenario.name, telemetry="highres_imu" if scenario.model == "rigid_body"
                         else "attitude")


def offline_loop(scenario: Scenario, controller: RateController | None = None) -> tuple[ControlLoop, RateController]:
    """The loop (and its controller) that :func:`simulate` feeds, locked onto the simulated autopilot.

    With ``controller`` given, the loop's output wraps it instead of building the scenario's own
    (its projection radius is then whatever that controller's allocator has)."""
    config = offline_config(scenario)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=config.component_id)
    if controller is None:
        loop, _ = build_loop(config, scenario, mav)
        assert isinstance(loop.output, Px4ActuatorControl)  # the default output
        controller = loop.output.controller
    else:
        command_map = scenario.command_map()
        if command_map is None:
            raise ValueError(f"frame '{scenario.frame.name}': mass_kg is needed to map commands to rotor speeds")
        output = Px4ActuatorControl(controller=controller, command_map=command_map, telemetry=config.telemetry,
                                    actuator_group=config.actuator_group, frame=scenario.frame,
                                    rate_hz=scenario.rate_hz)
        loop = ControlLoop(config=config, scenario=scenario, output=output, mav=mav)
    heartbeat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                                  mavlink.MAV_STATE_ACTIVE, 3)
    loop.handle(stamp_source(heartbeat, *_AUTOPILOT), 0.0)
    return loop, controller


def _sample(t_s: float, rates: np.ndarray, plant: RatePlant, highres: bool) -> mavlink.MAVLink_message:
    p, q, r = (float(v) for v in rates)
    if highres:
        force = plant.specific_force_z_m_s2
        msg = mavlink.MAVLink_highres_imu_message(round(t_s * 1e6), 0.0, 0.0, math.nan if force is None else force,
                                                  p, q, r, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0b111100)
    else:
        roll, pitch, yaw = getattr(plant, "euler_angles", (0.0, 0.0, 0.0))
        msg = mavlink.MAVLink_attitude_message(round(t_s * 1e3), roll, pitch, yaw, p, q, r)
    return stamp_source(msg, *_AUTOPILOT)


def simulate(scenario: Scenario, *, design: Design | None = None, controller: RateController | None = None,
             plant: RatePlant | None = None, live_chain: bool = True,
             loop: tuple[ControlLoop, RateController] | None = None) -> Trajectory:
    """Run ``scenario`` offline; builds the design, controller, plant and (``live_chain``) the loop it names
    unless given (``loop``: from :func:`offline_loop`)."""
    design = scenario.design() if design is None else design
    chain: ControlLoop | None = None
    if loop is not None:
        chain, controller = loop
    elif live_chain:
        chain, controller = offline_loop(scenario, controller)
    elif controller is None:
        controller = scenario.controller(design)
    plant = make_plant(scenario) if plant is None else plant
    schedule = scenario.fault_schedule()
    steps, l = scenario.step_count, scenario.frame.motor_count
    t_s = scenario.times_s()
    r = scenario.reference_samples()
    x = np.empty((steps, AXES))
    x_r = np.empty((steps, AXES))
    u = np.empty((steps, l))
    theta = np.empty((steps, l, controller.allocator.axis_count))
    effectiveness = np.empty((steps, l))
    specific_force = np.full(steps, np.nan)
    tilt = np.full(steps, np.nan)
    true_rates = np.full((steps, AXES), np.nan)
    saturated = np.zeros(steps, dtype=bool)
    command = np.zeros(l) if controller.inputs.speeds.value == "about_hover" else _hover(scenario)
    highres = chain is not None and chain.config.telemetry == "highres_imu"
    oracle = controller.allocator if isinstance(controller.allocator, OracleAllocator) else None
    quiet_weight = np.full(steps, np.nan)  # NaN while no law that hands over flies its second law
    hands_over = False  # some feedback flown was a law that hands over
    stuck_at_s = scenario.simulation.gyro_stuck_at_s
    reported = np.zeros(AXES)  # what the rate sensor says: frozen from gyro_stuck_at_s on
    for k in range(steps):
        effectiveness[k] = schedule.effectiveness_at(t_s[k])
        if oracle is not None:
            oracle.set_effectiveness(effectiveness[k])
        x[k] = plant.rates_rad_s
        if stuck_at_s is None or t_s[k] < stuck_at_s:
            reported = x[k]
        force, angle = plant.specific_force_z_m_s2, plant.tilt_rad
        if force is not None:
            specific_force[k] = force
        if angle is not None:
            tilt[k] = angle
        if hasattr(plant, "true_rates_rad_s"):
            true_rates[k] = plant.true_rates_rad_s
        if chain is None:
            if k == 0:
                controller.resync(x[k])  # as the live loop: tracking starts from the first measured rates
            output = controller.step(reported, r[k])
            command = output.u
        else:
            answered = chain.counters.commands
            chain.check_stale(float(t_s[k]))
            chain.handle(_sample(float(t_s[k]), reported, plant, highres), float(t_s[k]))
            output = controller.output
            if chain.counters.commands > answered:
                command = output.u.copy()
        x_r[k] = output.x_r
        u[k] = command
        saturated[k] = bool(output.saturated)
        theta[k] = controller.theta_hat
        handover = handover_law(controller.feedback)  # each step: a fall-back swaps the feedback
        hands_over |= handover is not None
        if handover is not None and not math.isnan(float(handover.switch_time_s)):
            quiet_weight[k] = float(handover.quiet_weight)
        plant.step(u[k], effectiveness[k], output.speeds)
    return Trajectory(t_s=t_s, x=x, x_r=x_r, r=r, u=u, theta_hat=theta, effectiveness=effectiveness,
                      speeds=controller.inputs.speeds, specific_force_z_m_s2=specific_force, tilt_rad=tilt,
                      true_rates_rad_s=true_rates, saturated=saturated,
                      quiet_weight=quiet_weight if hands_over else None,
                      chain=None if chain is None else _chain_summary(chain, steps / scenario.rate_hz))


def _hover(scenario: Scenario) -> np.ndarray:
    command_map = scenario.command_map()
    return np.zeros(scenario.frame.motor_count) if command_map is None else command_map.hover_speed_squared.copy()


def _chain_summary(loop: ControlLoop, end_s: float) -> dict[str, object]:
    """What the live chain did offline: its counters, the share of the run in each adaptation state
    (:class:`mixers.safe_adaptation.AdaptState`, by simulated time) and the events it would have
    sent as STATUSTEXT."""
    counters = loop.counters
    return {
        "samples": counters.samples, "commands": counters.commands, "skipped": counters.skipped,
        "skipped_unpredicted": counters.skipped_unpredicted, "reanchors": counters.reanchors,
        "fallbacks": counters.fallbacks, "resyncs": counters.resyncs, "saturated_steps": counters.saturated_steps,
        "repeated": counters.repeated, "frozen_sensor": counters.frozen_sensor,
        "adapt_shares": {state.name.lower(): round(share, 6) for state, share in
                         zip(AdaptState, loop.adapt_shares.total_shares(end_s), strict=True)},
        "events": [text for _, text in loop.events][1:],  # the first names the output
    }
