"""``px4-actuator-control``: per-motor commands as SET_ACTUATOR_CONTROL_TARGET (#139).

For PX4 v1.13 and older (with a pass-through mixer loaded: PX4 otherwise mixes
controls 0-3 of group 0 as roll, pitch, yaw and thrust) and for the SITL stub.
Per validated sample (ATTITUDE #30 or HIGHRES_IMU #105, config ``telemetry``):
one :meth:`mixers.controller.RateController.step` (adaptation (10), v_d (9), u (4),
clipping), u mapped to normalised commands ``c`` in 0..1
(:class:`mixers.actuation.MotorCommandMap`, about hover or absolute as the
controller's output says), answered with ``time_usec`` = the sample's time.
In ``moments_and_thrust`` every interval between consecutive samples (the rates at both
ends, the squared speeds commanded, with HIGHRES_IMU the body-z specific force ``zacc``,
m/s^2) steps the health estimate of ``EFF_i`` (:class:`mixers.health.HealthEstimator`);
in ``moments`` ``EFF_i`` is read off theta_hat. #139 carries 8 controls per group: motors 1-8 go in group
``actuator_group``, motors 9-16 in the next group, and so on (a frame of more
than 8 motors needs a mixer that reads the consecutive groups).
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mixers.actuation import MotorCommandMap, SquaredSpeeds
from mixers.allocation import Allocator, PseudoInverseAllocator
from mixers.controller import ControlOutput, RateController
from mixers.design import Design
from mixers.errors import ConfigError
from mixers.estimation import effectiveness_from_theta
from mixers.feedback.base import FeedbackLaw, HandoverLaw, handover_law
from mixers.geometry import Frame
from mixers.health import HealthEstimator, health_effectiveness
from mixers.safe_adaptation import default_theta_radius
from mixers.scenario import AXES, Scenario

from .base import EstimateJob, MavlinkOutput, TrajectoryRecorder, float32_bits

if TYPE_CHECKING:
    from ..config import ServiceConfig

CONTROLS_PER_GROUP = 8
#: The health estimate's rate learner learns over at most this many control periods (a longer one
#: spans a dropped sample, where the one-step model does not hold; identify's MAX_INTERVAL_FACTOR).
HEALTH_GAP_FACTOR = 1.5
#: SET_ACTUATOR_CONTROL_TARGET.group_mlx is a uint8.
_MAX_GROUP = 255


class Px4ActuatorControl(MavlinkOutput):
    """The #139 output (see the module docstring).

    Parameters
    ----------
    controller : RateController
    command_map : MotorCommandMap
    telemetry : str
        ``attitude`` or ``highres_imu``: the message that carries the samples.
    actuator_group : int
        ``group_mlx`` of motors 1-8.
    frame : Frame
        The vehicle (motor lag, mass for the thrust ``-m zacc``): the ``EFF_i`` health estimate's.
    rate_hz : float
        Control rate: the health estimate's step, and the longest interval it learns over
        (:data:`HEALTH_GAP_FACTOR` periods).
    """

    name: ClassVar[str] = "px4-actuator-control"

    def __init__(self, *, controller: RateController, command_map: MotorCommandMap, telemetry: str,
                 actuator_group: int, frame: Frame, rate_hz: float,
                 fallback: tuple[Allocator, FeedbackLaw | None, str] | None = None) -> None:
        l = command_map.motor_count
        groups = -(-l // CONTROLS_PER_GROUP)
        if actuator_group + groups - 1 > _MAX_GROUP:
            raise ConfigError(f"actuator_group: {actuator_group} leaves no room for the {groups} consecutive groups "
                              f"of {l} motors (group_mlx <= {_MAX_GROUP})")
        self.controller = controller
        self.command_map = command_map
        self._adaptive = controller.allocator
        self._feedback = controller.feedback
        #: What flies while adaptation is frozen; fallback_allocation says it in STATUSTEXT.
        self._fixed, self._fallback_feedback, self.fallback_allocation = (
            (PseudoInverseAllocator(controller.inputs.M_v), None, "fixed pseudo-inverse allocation")
            if fallback is None else fallback)
        bound = getattr(controller.allocator, "theta_bound", None)
        self.safe_radius = bound if bound is not None else default_theta_radius(controller.inputs.M_v)
        self.applied_u = np.zeros(command_map.motor_count)
        self.motor_count = l
        self.eta0 = controller.allocator.learning_rate
        self.eta0_max = controller.inputs.eta0_max
        self.checkpoint_M = controller.inputs.M_v
        self.speeds = controller.inputs.speeds
        self.recorder: TrajectoryRecorder | None = None
        self.saturated = False
        self.events: deque[tuple[int, str]] = deque(maxlen=64)  # the loop replaces it with its own
        self._flying: str | None = None  # the feedback law's own law flying, when it hands over (_announce_handover)
        self._highres = telemetry == "highres_imu"
        self.sample_message_id = (mavlink.MAVLINK_MSG_ID_HIGHRES_IMU if self._highres
                                  else mavlink.MAVLINK_MSG_ID_ATTITUDE)
        self._actuator_group = actuator_group
        self._groups = [(actuator_group + g, [0.0] * CONTROLS_PER_GROUP) for g in range(groups)]
        self._commands = np.zeros(l)
        inputs = controller.inputs
        self._health = (HealthEstimator(inputs, frame, rate_hz) if inputs.axis_count > inputs.M.shape[0]
                        else None)
        self._longest_interval_s = HEALTH_GAP_FACTOR / rate_hz
        #: The last sample's time, rates, squared speeds sent and zacc: the start of the next interval.
        self._interval_start: tuple[float, np.ndarray, np.ndarray, float | None] | None = None
        self._specific_force: float | None = None
        self._tilt_rad = math.nan  # from ATTITUDE; HIGHRES_IMU carries no attitude

    def read_sample(self, msg: mavlink.MAVLink_message) -> tuple[float, float, float, float] | None:
        if msg.get_msgId() != self.sample_message_id:
            return None
        if self._highres:
            return msg.time_usec * 1e-6, msg.xgyro, msg.ygyro, msg.zgyro
        return msg.time_boot_ms * 1e-3, msg.rollspeed, msg.pitchspeed, msg.yawspeed

    @property
    def last_error_norm_rad_s(self) -> float:
        """``||x - x_r||`` of the last step (computed when asked: the health task, not every sample)."""
        e = self.controller.output.e
        return math.sqrt(float(e @ e))

    def _observe(self, msg: mavlink.MAVLink_message) -> None:
        """What a validated sample carries beyond the rates: zacc (HIGHRES_IMU) or, for the
        recorder only, the tilt (ATTITUDE)."""
        if self._highres:
            self._specific_force = float(msg.zacc)
        elif self.recorder is not None:
            # Body z from vertical for ZYX angles: R_zz = cos(roll) cos(pitch).
            self._tilt_rad = math.acos(max(-1.0, min(1.0, math.cos(msg.roll) * math.cos(msg.pitch))))

    def _commands_for(self, output: ControlOutput) -> np.ndarray:
        """The normalised motor commands of a step's ``output``; notes what it applied about hover
        (the sample gate's prediction) and whether it saturated."""
        if output.speeds is SquaredSpeeds.ABSOLUTE:
            np.subtract(output.u, self.command_map.hover_speed_squared, out=self.applied_u)
        else:
            self.applied_u[...] = output.u
        self.saturated = bool(output.saturated)
        return self.command_map.to_normalised(output.u, self._commands, output.speeds)

    def respond(self, msg: mavlink.MAVLink_message, *, t_s: float, x: np.ndarray, r: np.ndarray,
                reference_t_s: float, target: tuple[int, int], adapt: bool = True) -> list[mavlink.MAVLink_message]:
        self._observe(msg)
        output = self.controller.step(x, r, adapt=adapt)
        self._announce_handover(reference_t_s)
        commands = self._commands_for(output)
        if self._health is not None:
            self._step_health(t_s, x, commands * self.command_map.max_speed_squared)
        if self.recorder is not None:
            self.recorder.record(reference_t_s, x=x, x_r=output.x_r, r=r, u=output.u,
                                 theta_hat=self.theta_hat, tilt_rad=self._tilt_rad)
        time_usec = round(t_s * 1e6)
        messages = []
        for g, (group, controls) in enumerate(self._groups):
            start = g * CONTROLS_PER_GROUP
            chunk = commands[start:start + CONTROLS_PER_GROUP].tolist()
            controls[:len(chunk)] = chunk  # same length in, same length out: the list keeps its 8 entries
            messages.append(mavlink.MAVLink_set_actuator_control_target_message(
                time_usec, group, target[0], target[1], controls))
        return messages

    @property
    def handover(self) -> HandoverLaw | None:
        """The feedback law flying now when it hands over mid-flight (``indi_on_demand``), else None."""
        return handover_law(self.controller.feedback)  # looked up each time: a fall-back swaps the feedback

    def _announce_handover(self, reference_t_s: float) -> None:
        """STATUSTEXT once when a feedback law that hands over mid-flight (``indi_on_demand``: PX4's loop, then
        INDI) changes the law it flies; ``reference_t_s`` is the time since the first sample."""
        handover = self.handover
        flying = None if handover is None else handover.flying
        if flying == self._flying:
            return
        if self._flying is not None and flying is not None:
            self.events.append((mavlink.MAV_SEVERITY_NOTICE, f"companion: {flying} flies from {reference_t_s:.2f} s "
                                f"on, after {self._flying}: a disturbance beyond the gyro noise"))
        self._flying = flying

    def _step_health(self, t_s: float, x: np.ndarray, speed_squared: np.ndarray) -> None:
        """The interval from the last sample to this one; one that spans a dropped sample is not learnt."""
        assert self._health is not None
        start = self._interval_start
        if start is not None:
            t_prev, x_prev, speed_prev, force_prev = start
            self._health.step(x_prev, x, speed_prev, force_prev,
                              learn=0.0 < t_s - t_prev <= self._longest_interval_s)
        self._interval_start = (t_s, x.copy(), speed_squared, self._specific_force)

    def settle(self) -> None:
        self.controller.settle()

    def resync(self, x: np.ndarray) -> None:
        self.controller.resync(x)

    def fall_back(self, theta_hold: np.ndarray) -> None:
        """The fall-back allocation (and feedback, :meth:`mixers.scenario.Scenario.fallback`) from the next
        step; the adaptive estimate is held at ``theta_hold``."""
        self._adaptive.restore(theta_hold)
        self._swap(self._fixed, self._fallback_feedback)

    def resume_adaptation(self) -> None:
        self._swap(self._adaptive, self._feedback if self._fallback_feedback is not None else None)

    def _swap(self, allocator: Allocator, feedback: FeedbackLaw | None) -> None:
        """Fly ``allocator`` (and ``feedback``, started from the last measured rates) from the next step."""
        controller = self.controller
        controller.allocator = allocator  # (10) holds whichever allocator made u(k)
        if feedback is not None and feedback is not controller.feedback:
            controller.settle()
            feedback.resync(controller.output.x_r + controller.output.e)  # x(k) = x_r(k) + e(k)
            controller.feedback = feedback

    @property
    def adapting(self) -> bool:
        """The adaptive allocator flies (False during a fall-back to the fixed pseudo-inverse)."""
        return self.controller.allocator is self._adaptive

    @property
    def adapted(self) -> bool:
        """The last step updated theta_hat with (10)."""
        return self.controller.allocator is self._adaptive and self.controller.output.adapted

    @property
    def theta_hat(self) -> np.ndarray:
        """The adaptive estimate (kept, frozen, during a fall-back)."""
        return self._adaptive.theta_hat

    def restore(self, theta_hat: np.ndarray) -> None:
        self._adaptive.restore(theta_hat)

    def compared(self, msg: mavlink.MAVLink_message) -> tuple[tuple[int, ...], np.ndarray] | None:
        if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
            return None
        return (msg.time_usec, msg.group_mlx), float32_bits(msg.controls)

    def motor_commands(self, msg: mavlink.MAVLink_message) -> tuple[int, int, np.ndarray] | None:
        """``(time_usec, first motor, controls)`` of one of our groups (the last group's extra controls
        past motor l included: replay cuts at l)."""
        if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
            return None
        first = (msg.group_mlx - self._actuator_group) * CONTROLS_PER_GROUP
        return msg.time_usec, first, np.asarray(msg.controls, dtype=np.float32)

    def effectiveness_estimate(self) -> np.ndarray:
        """``EFF_i`` (shape (l,)): the health estimate's (``moments_and_thrust``), or from theta_hat (``moments``)."""
        return self.effectiveness_job()()  # the computation the worker runs, so both give the same figures

    @property
    def effectiveness_is_costly(self) -> bool:
        """``moments_and_thrust``: the health estimate's linear programme (1-2.5 ms; without a measured thrust,
        one per evaluation of the last :data:`mixers.health.MEAN_S`); ``moments``: a 9 x l pseudo-inverse
        (tens of us)."""
        return self._health is not None

    def effectiveness_job(self) -> EstimateJob:
        if self._health is None:
            return EstimateJob(effectiveness_from_theta, (self.controller.inputs.M, self.theta_hat), {})
        return EstimateJob(health_effectiveness, (self.controller.inputs, *self._health.snapshot()), {})

    def health_messages(self, mav: mavlink.MAVLink, time_boot_ms: int,
                        effectiveness: np.ndarray | None = None) -> list[mavlink.MAVLink_message]:
        """EFF_i, then THETA_i = the moment columns of row i (x, y, z); with a law that hands over
        (``indi_on_demand``) INDI_ON (1 once INDI flies) and INDI_EASE (its quiet phase's ``phi``, 0..1)."""
        theta = self.theta_hat
        if effectiveness is None:
            effectiveness = self.effectiveness_estimate()
        messages = [mav.named_value_float_encode(time_boot_ms, f"EFF_{i + 1}".encode(), float(v))
                    for i, v in enumerate(effectiveness)]
        usec = time_boot_ms * 1000
        messages += [mav.debug_vect_encode(f"THETA_{i + 1}".encode(), usec, *map(float, row[:AXES]))
                     for i, row in enumerate(theta)]
        handover = self.handover
        if handover is not None:
            messages += [mav.named_value_float_encode(time_boot_ms, b"INDI_ON",
                                                      float(not math.isnan(float(handover.switch_time_s)))),
                         mav.named_value_float_encode(time_boot_ms, b"INDI_EASE", float(handover.quiet_weight))]
        return messages


def build(config: ServiceConfig, scenario: Scenario, design: Design) -> Px4ActuatorControl:
    """The #139 output for ``scenario``'s controller (eta0 checked against (19))."""
    command_map = scenario.command_map()
    if command_map is None:
        raise ConfigError(f"frame '{scenario.frame.name}': mass_kg is needed to map commands to rotor speeds")
    controller = scenario.controller(design)
    return Px4ActuatorControl(controller=controller, command_map=command_map,
                              telemetry=config.telemetry, actuator_group=config.actuator_group,
                              frame=scenario.frame, rate_hz=scenario.rate_hz,
                              fallback=scenario.fallback(design, controller))
