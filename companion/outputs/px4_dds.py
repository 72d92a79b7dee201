"""``px4-dds``: per-motor commands to PX4 1.15-1.18 over uXRCE-DDS; the companion flies attitude and thrust.

PX4 1.14 removed #139. From 1.15 a companion commands the motors as ``ActuatorMotors`` on
``fmu/in/actuator_motors`` while PX4 is armed in OFFBOARD with only ``direct_actuator`` set, and then
PX4 runs no rate, attitude or position controller (docs/px4_dds.md section 5). So this output flies
the whole inner vehicle. Its link is its own, not MAVLink: :mod:`companion.dds_link` (a plain DDS
participant, cyclonedds, the optional extra ``dds``) moves the samples; this class is pure.

Per rate sample (``vehicle_odometry.angular_velocity``, or ``vehicle_angular_velocity.xyz`` with
``px4_dds.rates_topic``), while ``vehicle_status`` says armed and OFFBOARD (:attr:`owns_actuators`):

1. the attitude setpoint in force (:attr:`setpoint_state`): the newest one if it arrived within the
   last :data:`SETPOINT_FRESH_S` (counted in rate samples, so that replay gives the same answers),
   else level at the last setpoint's heading (the vehicle's, before any) with the collective thrust the
   companion last commanded (the hover trim ``m g`` before any), said once as a STATUSTEXT;
2. PX4's attitude controller (:class:`mixers.attitude.AttitudeController`, PX4's default gains) on the
   newest valid attitude of ``vehicle_odometry.q`` (PX4's estimator, 100 Hz) gives the rate setpoint;
3. the scenario's rate controller (issue 14's default on the rigid body: INDI with the adaptive
   allocation of the moments and the collective thrust) steps with it and the setpoint's thrust;
4. sent: ``ActuatorMotors`` (``control[i]`` the normalised thrust of motor ``i + 1`` in 0..1, the rest
   NaN, ``timestamp`` 0 for PX4 to stamp, ``timestamp_sample`` the rate sample's), the heartbeat
   ``OffboardControlMode`` (``direct_actuator`` only) and ``VehicleThrustSetpoint`` ``[0, 0, -T]``
   (the land detector reads it: PX4 issue #26839 declares a direct_actuator vehicle landed in flight
   without it, and disarms).

Otherwise (not yet, or no longer, in offboard) only the heartbeat answers a sample: PX4 switches to
offboard only once it has run about a second, and wants no ``ActuatorMotors`` outside offboard. No
mode or arm command is sent unless ``px4_dds.engage``: then, once the heartbeat has run
:data:`ENGAGE_AFTER_S`, ``VehicleCommand`` 176 (``param1`` 1, ``param2`` 6) until ``vehicle_status``
shows OFFBOARD, then 400 (``param1`` 1, at least once) until it shows armed, each at most :data:`ENGAGE_TRIES`
times :data:`ENGAGE_RETRY_S` apart; once, so a pilot who switches out stays out.

Setpoints: ``VehicleAttitudeSetpoint`` of the release on the companion's own topic
``rt/[<ns>/]companion/attitude_setpoint`` (:data:`SETPOINT_TOPIC`; a ROS 2 node publishes
``/companion/attitude_setpoint``, px4_msgs/VehicleAttitudeSetpoint: ``q_d``, ``thrust_body[2]``
``= -T``, ``yaw_sp_move_rate``), or MAVLink SET_ATTITUDE_TARGET from an operator (``q``, ``thrust``
0..1; the attitude must not be masked out, a masked thrust keeps the last one). ``T`` is the
collective thrust as a fraction of all rotors at full speed, the normalisation of both messages.

When the companion stops, by any path, nothing is sent any more: the heartbeat stops and PX4's own
offboard-loss failsafe takes over after ``COM_OF_LOSS_T``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mixers.attitude import AttitudeController, level_attitude, px4_attitude_gains, thrust_axis, yaw_of
from mixers.errors import ConfigError
from mixers.geometry import GRAVITY_M_S2, Frame, thrust_vector
from mixers.scenario import Scenario

from .base import float32_bits
from .px4_actuator_control import Px4ActuatorControl

if TYPE_CHECKING:
    from ddsio.px4_msgs import MessageTypes
    from mixers.actuation import MotorCommandMap
    from mixers.allocation import Allocator
    from mixers.controller import RateController
    from mixers.design import Design
    from mixers.feedback.base import FeedbackLaw

    from ..config import Px4DdsConfig, ServiceConfig

#: The companion's own setpoint topic, after ``rt/`` and the namespace.
SETPOINT_TOPIC = "companion/attitude_setpoint"
#: A setpoint counts this long after it arrived (s; counted in rate samples).
SETPOINT_FRESH_S = 0.5
#: PX4's offboard-signal timeout COM_OF_LOSS_T (s): a longer gap restarts the heartbeat's run.
COM_OF_LOSS_T_S = 1.0
#: engage: first command this long after the heartbeat's run began (PX4 wants about 1 s; a margin for
#: the two clocks), then retries this far apart, this many times per command.
ENGAGE_AFTER_S = 1.2
ENGAGE_RETRY_S = 1.0
ENGAGE_TRIES = 5
#: ActuatorMotors.NUM_CONTROLS.
MAX_MOTORS = 12
#: vehicle_odometry comes at most this often from stock PX4 (dds_topics.yaml rate_limit).
ODOMETRY_MAX_HZ = 100.0
NAVIGATION_STATE_OFFBOARD = 14
ARMING_STATE_ARMED = 2
_VEHICLE_CMD_DO_SET_MODE = 176
_VEHICLE_CMD_COMPONENT_ARM_DISARM = 400
_OFFBOARD_MAIN_MODE = 6.0
_ATTITUDE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_THROTTLE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
_ACCEPTED = 0


def setpoint_topic(namespace: str) -> str:
    """DDS name of the setpoint topic: ``rt/[<ns>/]companion/attitude_setpoint``."""
    return f"rt/{namespace}/{SETPOINT_TOPIC}" if namespace else f"rt/{SETPOINT_TOPIC}"


class Px4Dds(Px4ActuatorControl):
    """The px4-dds output (module docstring): the rate control of px4-actuator-control (fall-back,
    theta_hat, EFF_i from the health learner without the thrust equation: sensor_combined, where PX4 puts the
    accelerometer, is not read yet),
    under PX4's attitude controller, with DDS samples in and out.

    Parameters
    ----------
    controller, command_map, frame, rate_hz, fallback
        As :class:`~companion.outputs.px4_actuator_control.Px4ActuatorControl`.
    types : mapping
        The release's ``{base topic: (type, version)}`` (:func:`ddsio.px4_msgs.message_types`).
    px4 : Px4DdsConfig
    max_thrust_N : float
        All rotors at full speed: what normalised thrust 1 means.
    own_ids, px4_ids : (int, int)
        Our (system, component) and PX4's, for VehicleCommand.
    """

    name: ClassVar[str] = "px4-dds"
    operator_message_ids = frozenset({mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET})

    def __init__(self, *, controller: RateController, command_map: MotorCommandMap, frame: Frame, rate_hz: float,
                 fallback: tuple[Allocator, FeedbackLaw | None, str] | None, types: MessageTypes, px4: Px4DdsConfig,
                 max_thrust_N: float, own_ids: tuple[int, int], px4_ids: tuple[int, int]) -> None:
        super().__init__(controller=controller, command_map=command_map, telemetry="attitude", actuator_group=0,
                         frame=frame, rate_hz=rate_hz, fallback=fallback)
        self.sample_message_id = None  # samples come on the DDS link
        self.px4 = px4
        self._type: dict[str, Any] = {base: cls for base, (cls, _version) in types.items()}
        self._rates_type = self._type[px4.rates_topic]
        self._max_thrust_N = max_thrust_N
        self._own_ids, self._px4_ids = own_ids, px4_ids
        self._attitude = AttitudeController(px4_attitude_gains())
        self._rates = np.zeros(3)
        self._heartbeat = self._type["offboard_control_mode"](direct_actuator=True)
        self._fresh_samples = max(1, math.ceil(SETPOINT_FRESH_S * rate_hz))
        self._retry_samples = max(1, math.ceil(ENGAGE_RETRY_S * rate_hz))
        self._handlers = {
            self._type["vehicle_status"]: self._on_status,
            self._type["vehicle_odometry"]: self._on_attitude,
            self._type["vehicle_attitude_setpoint"]: self._on_dds_setpoint,
            self._type["vehicle_command_ack"]: self._on_ack,
            mavlink.MAVLink_set_attitude_target_message: self._on_mavlink_setpoint,
        }
        # What PX4 says, and the newest attitude (w, x, y, z) with its sample time (us).
        self.nav_state: int | None = None
        self.arming_state: int | None = None
        self._q: np.ndarray | None = None
        self._q_sampled_us = -1
        # The setpoint: (q_d, thrust 0..1, yaw-rate feed-forward rad/s) and the samples it stays fresh for.
        if frame.mass_kg is None:
            raise ConfigError(f"frame '{frame.name}': mass_kg is needed for the hover thrust")
        self._thrust_norm = frame.mass_kg * GRAVITY_M_S2 / max_thrust_N
        self._setpoint: tuple[np.ndarray, float, float] | None = None
        self._fresh_left = 0
        self._holding = False
        # The heartbeat's run (sample times, s) and the engage sequence.
        self._heartbeat_since_s = math.nan
        self._heartbeat_last_s = -math.inf
        self._engage = "waiting" if px4.engage else "off"
        self._engage_tries = 0
        self._engage_wait = 0
        self.counts = {"heartbeats": 0, "motor_samples": 0, "standby_samples": 0, "setpoints": 0,
                       "setpoints_refused": 0, "vehicle_commands": 0}

    # --- what PX4 says ----------------------------------------------------------------------

    @property
    def owns_actuators(self) -> bool:  # type: ignore[override]
        """PX4 is armed in OFFBOARD (its last vehicle_status): our ActuatorMotors drive the motors."""
        return self.nav_state == NAVIGATION_STATE_OFFBOARD and self.arming_state == ARMING_STATE_ARMED

    def read_sample(self, msg: Any) -> tuple[float, float, float, float] | None:
        if type(msg) is not self._rates_type:
            return None
        rates = msg.angular_velocity if self.px4.rates_topic == "vehicle_odometry" else msg.xyz
        return msg.timestamp_sample * 1e-6, rates[0], rates[1], rates[2]

    def observe(self, msg: Any) -> list[Any]:
        handler = self._handlers.get(type(msg))
        if handler is not None:
            handler(msg)
        return []

    def _on_status(self, msg: Any) -> None:
        owned = self.owns_actuators
        self.nav_state, self.arming_state = int(msg.nav_state), int(msg.arming_state)
        if self.owns_actuators and not owned:
            self.events.append((mavlink.MAV_SEVERITY_INFO, "companion: PX4 armed in offboard: the companion flies "
                                                           "the motors (attitude and thrust)"))
        elif owned and not self.owns_actuators:
            self.events.append((mavlink.MAV_SEVERITY_WARNING,
                                f"companion: PX4 left offboard (nav_state {self.nav_state}, arming_state "
                                f"{self.arming_state}): its own controllers fly, the companion sends the heartbeat "
                                f"only"))

    def _on_attitude(self, msg: Any) -> None:
        """vehicle_odometry: its quaternion, if valid and sampled later than the one kept."""
        if msg.timestamp_sample <= self._q_sampled_us:
            return
        q = np.array(msg.q, dtype=float)
        norm = float(np.linalg.norm(q))
        if math.isfinite(norm) and norm > 0.5:
            self._q = q / norm
            self._q_sampled_us = msg.timestamp_sample

    def _on_ack(self, msg: Any) -> None:
        if msg.result != _ACCEPTED and msg.command in (_VEHICLE_CMD_DO_SET_MODE, _VEHICLE_CMD_COMPONENT_ARM_DISARM):
            self.events.append((mavlink.MAV_SEVERITY_WARNING,
                                f"companion: PX4 answered VehicleCommand {msg.command} with result {msg.result}"))

    # --- setpoints --------------------------------------------------------------------------

    def _on_dds_setpoint(self, msg: Any) -> None:
        self._take_setpoint(np.array(msg.q_d, dtype=float), -float(msg.thrust_body[2]), float(msg.yaw_sp_move_rate),
                            "VehicleAttitudeSetpoint")

    def _on_mavlink_setpoint(self, msg: mavlink.MAVLink_message) -> None:
        if msg.type_mask & _ATTITUDE_IGNORE:
            self._refuse("SET_ATTITUDE_TARGET without an attitude (type_mask ignores it)")
            return
        thrust = self._thrust_norm if msg.type_mask & _THROTTLE_IGNORE else float(msg.thrust)
        self._take_setpoint(np.array(msg.q, dtype=float), thrust, 0.0, "SET_ATTITUDE_TARGET")

    def _take_setpoint(self, q_d: np.ndarray, thrust: float, yaw_rate_rad_s: float, what: str) -> None:
        norm = float(np.linalg.norm(q_d))
        if not (math.isfinite(norm) and abs(norm - 1.0) < 0.1 and math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            self._refuse(f"{what} refused: q {np.round(q_d, 4).tolist()}, thrust {thrust:.4g} (a unit quaternion "
                         f"and a thrust in 0..1 expected)")
            return
        self._setpoint = (q_d / norm, thrust, yaw_rate_rad_s if math.isfinite(yaw_rate_rad_s) else 0.0)
        self._fresh_left = self._fresh_samples
        self.counts["setpoints"] += 1
        if self._holding:
            self._holding = False
            self.events.append((mavlink.MAV_SEVERITY_NOTICE, f"companion: {what} again: flying the setpoints"))

    def _refuse(self, text: str) -> None:
        self.counts["setpoints_refused"] += 1
        self.events.append((mavlink.MAV_SEVERITY_WARNING, f"companion: {text}"))

    @property
    def setpoint_state(self) -> str:
        """``fresh`` (flying the newest setpoint) or ``holding`` (level at the last thrust)."""
        return "holding" if self._holding else "fresh"

    def _age_setpoint(self) -> None:
        """A rate sample went by: the setpoint is one sample older."""
        if self._fresh_left > 0:
            self._fresh_left -= 1

    def _setpoint_in_force(self) -> tuple[np.ndarray, float, float]:
        """(q_d, thrust 0..1, yaw-rate feed-forward) for this sample."""
        self._age_setpoint()
        if self._setpoint is not None and self._fresh_left > 0:
            return self._setpoint
        if not self._holding:
            self._holding = True
            why = "no attitude setpoint yet" if self._setpoint is None else \
                f"no attitude setpoint for {SETPOINT_FRESH_S:g} s"
            self.events.append((mavlink.MAV_SEVERITY_WARNING, f"companion: {why}: holding level at thrust "
                                                              f"{self._thrust_norm:.3f}"))
        reference = self._setpoint[0] if self._setpoint is not None else self._q
        yaw = yaw_of(reference) if reference is not None else 0.0
        return level_attitude(yaw), self._thrust_norm, 0.0

    # --- answers ----------------------------------------------------------------------------

    def standby(self, msg: Any) -> list[Any]:
        """The heartbeat (and engage's commands): PX4 flies itself."""
        self.counts["standby_samples"] += 1
        self._age_setpoint()
        if type(msg) is self._type["vehicle_odometry"]:
            self._on_attitude(msg)
        return self._heartbeat_and_engage(msg.timestamp_sample * 1e-6)

    def respond(self, msg: Any, *, t_s: float, x: np.ndarray, r: np.ndarray, reference_t_s: float,
                target: tuple[int, int], adapt: bool = True) -> list[Any]:
        """ActuatorMotors, the heartbeat and the thrust setpoint for one sample (module docstring);
        the loop's rate command ``r`` is replaced by the attitude controller's."""
        if type(msg) is self._type["vehicle_odometry"]:
            self._on_attitude(msg)
        q_d, thrust, yaw_rate = self._setpoint_in_force()
        q = self._q
        if q is None:
            self._rates[...] = 0.0  # no attitude yet: hold the rates at rest
        else:
            self._rates[...] = self._attitude.rate_setpoint(q, q_d, yaw_rate)
        output = self.controller.step(x, self._rates, adapt=adapt, thrust_N=thrust * self._max_thrust_N)
        self._announce_handover(reference_t_s)
        self._thrust_norm = thrust
        commands = self._commands_for(output)
        if self._health is not None:
            self._step_health(t_s, x, commands * self.command_map.max_speed_squared)
        if self.recorder is not None:
            tilt = math.nan if q is None else math.acos(max(-1.0, min(1.0, float(thrust_axis(q)[2]))))
            self.recorder.record(reference_t_s, x=x, x_r=output.x_r, r=self._rates, u=output.u,
                                 theta_hat=self.theta_hat, tilt_rad=tilt)
        sample_us = msg.timestamp_sample
        control = commands.tolist() + [math.nan] * (self._type["actuator_motors"].NUM_CONTROLS - self.motor_count)
        self.counts["motor_samples"] += 1
        return [self._type["actuator_motors"](timestamp=0, timestamp_sample=sample_us, control=control),
                *self._heartbeat_and_engage(t_s),
                self._type["vehicle_thrust_setpoint"](timestamp=0, timestamp_sample=sample_us,
                                                      xyz=[0.0, 0.0, -thrust])]

    def _heartbeat_and_engage(self, t_s: float) -> list[Any]:
        if t_s - self._heartbeat_last_s > COM_OF_LOSS_T_S:
            self._heartbeat_since_s = t_s  # a new run of the heartbeat, as PX4 counts it
        self._heartbeat_last_s = t_s
        self.counts["heartbeats"] += 1
        messages: list[Any] = [self._heartbeat]
        if self._engage not in ("off", "done"):
            command = self._engage_step(t_s)
            if command is not None:
                messages.append(command)
        return messages

    def _engage_step(self, t_s: float) -> Any | None:
        """The engage sequence (module docstring): the VehicleCommand due at this sample, if any."""
        if self._engage == "waiting":
            if t_s - self._heartbeat_since_s < ENGAGE_AFTER_S:
                return None
            self._engage = "mode"
        if self._engage == "mode" and self.nav_state == NAVIGATION_STATE_OFFBOARD:
            self._engage, self._engage_tries, self._engage_wait = "arm", 0, 0
        if self._engage == "arm" and self._engage_tries and self.arming_state == ARMING_STATE_ARMED:
            self._engage = "done"
            self.events.append((mavlink.MAV_SEVERITY_INFO, "companion: engaged: PX4 armed in offboard"))
            return None
        if self._engage_wait > 0:
            self._engage_wait -= 1
            return None
        if self._engage_tries >= ENGAGE_TRIES:
            self._engage = "done"
            self.events.append((mavlink.MAV_SEVERITY_WARNING,
                                f"companion: engage given up: PX4 did not take VehicleCommand "
                                f"{'176 (offboard)' if self.nav_state != NAVIGATION_STATE_OFFBOARD else '400 (arm)'} "
                                f"after {ENGAGE_TRIES} tries"))
            return None
        self._engage_tries += 1
        self._engage_wait = self._retry_samples
        self.counts["vehicle_commands"] += 1
        cls = self._type["vehicle_command"]
        common = {"timestamp": 0, "target_system": self._px4_ids[0], "target_component": self._px4_ids[1],
                  "source_system": self._own_ids[0], "source_component": self._own_ids[1], "from_external": True}
        if self._engage == "mode":
            self.events.append((mavlink.MAV_SEVERITY_INFO, "companion: engage: requesting offboard (176)"))
            return cls(command=_VEHICLE_CMD_DO_SET_MODE, param1=1.0, param2=_OFFBOARD_MAIN_MODE, **common)
        self.events.append((mavlink.MAV_SEVERITY_INFO, "companion: engage: arming (400)"))
        return cls(command=_VEHICLE_CMD_COMPONENT_ARM_DISARM, param1=1.0, **common)

    # --- replay, health ---------------------------------------------------------------------

    def compared(self, msg: Any) -> tuple[tuple[int, ...], np.ndarray] | None:
        """ActuatorMotors (key: its sample time, 0) and VehicleThrustSetpoint (sample time, 1)."""
        if type(msg) is self._type["actuator_motors"]:
            return (msg.timestamp_sample, 0), float32_bits(msg.control)
        if type(msg) is self._type["vehicle_thrust_setpoint"]:
            return (msg.timestamp_sample, 1), float32_bits(msg.xyz)
        return None

    def motor_commands(self, msg: Any) -> tuple[int, int, np.ndarray] | None:
        if type(msg) is not self._type["actuator_motors"]:
            return None
        return msg.timestamp_sample, 0, np.asarray(msg.control, dtype=np.float32)

    def report(self) -> dict[str, object]:
        return {"owns_motors": self.owns_actuators, "nav_state": self.nav_state, "arming_state": self.arming_state,
                "setpoint": self.setpoint_state, "thrust_norm": self._thrust_norm, "engage": self._engage,
                **self.counts}

    def health_messages(self, mav: mavlink.MAVLink, time_boot_ms: int,
                        effectiveness: np.ndarray | None = None) -> list[mavlink.MAVLink_message]:
        """EFF_i and THETA_i, then MOTORS_OWN (1: PX4 armed in offboard) and SP_HOLD (1: holding level)."""
        return [*super().health_messages(mav, time_boot_ms, effectiveness),
                mav.named_value_float_encode(time_boot_ms, b"MOTORS_OWN", float(self.owns_actuators)),
                mav.named_value_float_encode(time_boot_ms, b"SP_HOLD", float(self._holding))]


def build(config: ServiceConfig, scenario: Scenario, design: Design) -> Px4Dds:
    """The px4-dds output for ``scenario``'s controller, which must allocate the collective thrust."""
    try:
        from ddsio.px4_msgs import message_types  # the optional extra dds, only for this output
    except ImportError as exc:
        raise ConfigError(f"output: {Px4Dds.name}: {exc}") from None
    px4 = config.px4_dds
    if scenario.allocation.axes != "moments_and_thrust":
        raise ConfigError(f"scenario '{scenario.name}'.allocation.axes: {scenario.allocation.axes!r} cannot be used "
                          f"with output {Px4Dds.name}, which commands the collective thrust: use moments_and_thrust")
    if px4.rates_topic == "vehicle_odometry" and scenario.rate_hz > ODOMETRY_MAX_HZ:
        raise ConfigError(f"px4_dds.rates_topic: vehicle_odometry comes at {ODOMETRY_MAX_HZ:g} Hz at most, scenario "
                          f"'{scenario.name}' runs at {scenario.rate_hz:g} Hz: use vehicle_angular_velocity (exported "
                          f"by a custom dds_topics.yaml) or a {ODOMETRY_MAX_HZ:g} Hz scenario")
    command_map = scenario.command_map()
    frame = scenario.frame
    if frame.motor_count > MAX_MOTORS:
        raise ConfigError(f"output: {Px4Dds.name} drives at most {MAX_MOTORS} motors (ActuatorMotors' controls), "
                          f"frame '{frame.name}' has {frame.motor_count}")
    if command_map is None or frame.mass_kg is None:
        raise ConfigError(f"frame '{frame.name}': mass_kg is needed to map commands to rotor speeds")
    controller = scenario.controller(design)
    return Px4Dds(controller=controller, command_map=command_map, frame=frame, rate_hz=scenario.rate_hz,
                  fallback=scenario.fallback(design, controller), types=message_types(px4.release), px4=px4,
                  max_thrust_N=float(thrust_vector(frame).sum()) * command_map.max_speed_squared,
                  own_ids=(config.system_id or 1, config.component_id),
                  px4_ids=(config.autopilot.system_id or 1, config.autopilot.component_id))


def open_link(service: Any) -> Any:
    """The DDS link of :mod:`companion.dds_link` (imported only now: it needs cyclonedds)."""
    from ..dds_link import Px4DdsLink

    return Px4DdsLink(service)
