"""Write your own output: a new autopilot behind the output protocol, flown by the companion's own loop.

docs/outputs.md describes the protocol (:class:`companion.outputs.base.AutopilotOutput`) member by
member. This file implements it for a made-up autopilot, ``pwm-servo``, that takes each motor's
command as a pulse width in SERVO_OUTPUT_RAW (1000 us stopped, 2000 us full thrust; servo i is
motor i; ``time_usec`` the rate sample's, which replay matches on), registers it in
:data:`companion.outputs.OUTPUTS` (one entry: that is all the CLI help, config validation and
replay need), and flies it with the service's message handler (:func:`companion.loop.build_loop`)
against the scenario's own plant: ATTITUDE in, SERVO_OUTPUT_RAW out, its pulses applied to the
plant, one JSON line per control period.

    python examples/custom_output.py [OUT.jsonl]    # default: standard output

Everything the rate control needs comes from the scenario's controller; the output only says which
message carries the samples, what answers them, and what replay compares.
"""

from __future__ import annotations

import json
import math
import sys
from collections import deque
from typing import Any, ClassVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import ServiceConfig
from companion.loop import build_loop
from companion.outputs import OUTPUTS, OutputEntry
from companion.outputs.base import EstimateJob, MavlinkOutput, TrajectoryRecorder, float32_bits
from mixers.actuation import MotorCommandMap
from mixers.controller import RateController
from mixers.design import Design
from mixers.estimation import effectiveness_from_theta
from mixers.plants import make_plant
from mixers.safe_adaptation import default_theta_radius
from mixers.scenario import Scenario, load_scenario

PWM_MIN_US, PWM_MAX_US = 1000, 2000
_SERVOS = 16  # SERVO_OUTPUT_RAW carries 16 (MAVLink 2); 0 is "not used"


class PwmServo(MavlinkOutput):
    """Per-motor pulse widths in SERVO_OUTPUT_RAW (module docstring).

    ``MavlinkOutput`` gives what every output on the MAVLink link shares: it always owns the
    actuators, takes no operator messages itself and observes nothing beyond its samples.
    """

    name: ClassVar[str] = "pwm-servo"
    fallback_allocation = "nominal pseudo-inverse"
    sample_message_id = mavlink.MAVLINK_MSG_ID_ATTITUDE

    def __init__(self, controller: RateController, command_map: MotorCommandMap) -> None:
        if command_map.motor_count > _SERVOS:
            raise ValueError(f"SERVO_OUTPUT_RAW carries {_SERVOS} servos, the frame has {command_map.motor_count} "
                             f"motors")
        self.controller = controller
        self.command_map = command_map
        self.motor_count = command_map.motor_count
        self.eta0 = controller.allocator.learning_rate
        self.eta0_max = controller.inputs.eta0_max
        self.checkpoint_M = controller.inputs.M_v
        self.speeds = controller.inputs.speeds
        self.safe_radius = default_theta_radius(controller.inputs.M_v)
        self.applied_u = np.zeros(self.motor_count)
        self.recorder: TrajectoryRecorder | None = None
        self.saturated = False
        self.events: deque[tuple[int, str]] = deque(maxlen=64)  # the loop replaces it with its own
        self._commands = np.zeros(self.motor_count)
        self._frozen = False  # the loop's monitor froze the adaptation

    @property
    def adapted(self) -> bool:
        return self.controller.output.adapted

    @property
    def last_error_norm_rad_s(self) -> float:
        e = self.controller.output.e
        return math.sqrt(float(e @ e))

    def read_sample(self, msg: Any) -> tuple[float, float, float, float] | None:
        """ATTITUDE: the autopilot's time (s) and its body rates (rad/s)."""
        if msg.get_msgId() != self.sample_message_id:
            return None
        return msg.time_boot_ms * 1e-3, msg.rollspeed, msg.pitchspeed, msg.yawspeed

    def respond(self, msg: Any, *, t_s: float, x: np.ndarray, r: np.ndarray, reference_t_s: float,
                target: tuple[int, int], adapt: bool = True) -> list[Any]:
        """One controller step; its motor commands as pulse widths, stamped with the sample's time."""
        output = self.controller.step(x, r, adapt=adapt and not self._frozen)
        self.applied_u[...] = self.command_map.about_hover(output.u, output.speeds)
        self.saturated = bool(output.saturated)
        commands = self.command_map.to_normalised(output.u, self._commands, output.speeds)
        if self.recorder is not None:
            self.recorder.record(reference_t_s, x=x, x_r=output.x_r, r=r, u=output.u, theta_hat=self.theta_hat)
        pwm = [round(PWM_MIN_US + (PWM_MAX_US - PWM_MIN_US) * c) for c in commands.tolist()]
        servos = pwm + [0] * (_SERVOS - self.motor_count)
        return [mavlink.MAVLink_servo_output_raw_message(round(t_s * 1e6) & 0xFFFFFFFF, 0, *servos)]

    def settle(self) -> None:
        self.controller.settle()

    def fall_back(self, theta_hold: np.ndarray) -> None:
        """Keep flying, the estimate held (a real output would switch to a fixed allocation here)."""
        self.restore(theta_hold)
        self._frozen = True

    def resume_adaptation(self) -> None:
        self._frozen = False

    def resync(self, x: np.ndarray) -> None:
        self.controller.resync(x)

    @property
    def theta_hat(self) -> np.ndarray:
        return self.controller.allocator.theta_hat

    def restore(self, theta_hat: np.ndarray) -> None:
        self.controller.allocator.restore(theta_hat)

    def _pulses(self, msg: Any) -> list[int] | None:
        if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            return None
        return [getattr(msg, f"servo{i}_raw") for i in range(1, self.motor_count + 1)]

    def compared(self, msg: Any) -> tuple[tuple[int, ...], np.ndarray] | None:
        """Replay compares every pulse we send (integers: their float32 bits compare exactly), by sample time."""
        pulses = self._pulses(msg)
        return None if pulses is None else ((msg.time_usec,), float32_bits(pulses))

    def motor_commands(self, msg: Any) -> tuple[int, int, np.ndarray] | None:
        pulses = self._pulses(msg)
        if pulses is None:
            return None
        commands = (np.array(pulses, dtype=float) - PWM_MIN_US) / (PWM_MAX_US - PWM_MIN_US)
        return msg.time_usec, 0, commands.astype(np.float32)

    def effectiveness_estimate(self) -> np.ndarray:
        return self.effectiveness_job()()

    effectiveness_is_costly = False  # a pseudo-inverse of the moment columns: tens of us

    def effectiveness_job(self) -> EstimateJob:
        return EstimateJob(effectiveness_from_theta, (self.controller.inputs.M, self.theta_hat[:, :3]), {})

    def health_messages(self, mav: mavlink.MAVLink, time_boot_ms: int,
                        effectiveness: np.ndarray | None = None) -> list[mavlink.MAVLink_message]:
        if effectiveness is None:
            effectiveness = self.effectiveness_estimate()
        return [mav.named_value_float_encode(time_boot_ms, f"EFF_{i + 1}".encode(), float(v))
                for i, v in enumerate(effectiveness)]


def build(config: ServiceConfig, scenario: Scenario, design: Design) -> PwmServo:
    command_map = scenario.command_map()
    if command_map is None:
        raise ValueError(f"frame '{scenario.frame.name}': mass_kg is needed to map commands to rotor speeds")
    return PwmServo(scenario.controller(design), command_map)


OUTPUTS[PwmServo.name] = OutputEntry(build=build, summary="per-motor pulse widths in SERVO_OUTPUT_RAW "
                                                          "(examples/custom_output.py)")


def main(argv: list[str]) -> None:
    scenario = load_scenario("square_fault")
    config = ServiceConfig(output=PwmServo.name)
    loop, _ = build_loop(config, scenario, mavlink.MAVLink(None, srcSystem=1, srcComponent=config.component_id))
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    plant = make_plant(scenario)
    command_map = scenario.command_map()
    assert command_map is not None
    faults = scenario.fault_schedule()
    heartbeat = vehicle.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE)
    heartbeat.pack(vehicle)
    loop.handle(heartbeat, 0.0)  # the loop locks onto the autopilot first
    u = np.zeros(scenario.frame.motor_count)
    out = open(argv[0], "w", encoding="utf-8") if argv else sys.stdout
    try:
        for t_s in scenario.times_s():
            p, q, r = plant.rates_rad_s
            sample = vehicle.attitude_encode(round(t_s * 1e3), 0.0, 0.0, 0.0, p, q, r)
            sample.pack(vehicle)
            for answer in loop.handle(sample, float(t_s)):
                _, _, motors = loop.output.motor_commands(answer) or (0, 0, np.zeros(0))
                u = command_map.from_normalised(motors)
                out.write(json.dumps({"t_s": round(float(t_s), 6), "motors": [round(float(c), 6) for c in motors],
                                      "pwm_us": [getattr(answer, f"servo{i + 1}_raw") for i in range(motors.size)],
                                      "error_rad_s": loop.last_error_norm_rad_s}) + "\n")
            plant.step(u, faults.effectiveness_at(t_s))
    finally:
        if out is not sys.stdout:
            out.close()


if __name__ == "__main__":
    main(sys.argv[1:])
