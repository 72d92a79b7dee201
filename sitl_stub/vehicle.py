"""The simulated vehicle: a MAVLink state machine around a rate plant, without sockets or clocks.

:class:`Vehicle` takes decoded MAVLink messages (:meth:`Vehicle.receive`) and
control periods (:meth:`Vehicle.step`) and returns the pymavlink messages to send;
:mod:`sitl_stub.endpoint` moves them over a link and decides when to step.

MAVLink contract (system ``system_id``, component ``component_id``, default 1/1)
-------------------------------------------------------------------------------
Sent:

- ``HEARTBEAT`` (1 Hz, by the endpoint): type QUADROTOR/HEXAROTOR/OCTOROTOR by motor
  count, autopilot ``MAV_AUTOPILOT_PX4`` (so that MAVSDK treats the stub as an
  autopilot), base_mode ``CUSTOM_MODE_ENABLED`` plus ``SAFETY_ARMED`` when armed,
  custom_mode the PX4 main mode (OFFBOARD while actuator commands drive the plant,
  ACRO while the fallback rate controller does), system_status ACTIVE/STANDBY.
- ``SYS_STATUS`` (1 Hz, with the heartbeat).
- ``ATTITUDE``: roll/pitch/yaw (rad; zero for plants without attitude) and
  rollspeed/pitchspeed/yawspeed = ``plant.rates_rad_s`` (rad/s; on the rigid body the gyro of the
  scenario's ``simulation`` environment: noise, vibration, low-pass, jitter), ``time_boot_ms`` =
  simulated time of the sample (ms). Every ``telemetry_decimation`` steps in real
  time, every step in lockstep. Optional ``HIGHRES_IMU`` alongside (gyro fields, and ``zacc`` = -T/m plus
  ``simulation.accel_noise_m_s2`` noise on the rigid-body plant,
  ``time_usec`` = simulated time in us).
- ``ACTUATOR_OUTPUT_STATUS``: ``actuator[i]`` = normalised command applied to motor
  ``i + 1`` over the step that starts at ``time_usec``; ``active`` = motor bitmask;
  at the telemetry rate, at most 50 Hz of simulated time. With it, on the rigid-body plant,
  ``LOCAL_POSITION_NED`` (position and velocity, m and m/s NED from the start point, at the end of
  that step) and ``ATTITUDE_QUATERNION`` (the attitude and body rates then).
- ``COMMAND_ACK`` for every ``COMMAND_LONG``/``COMMAND_INT`` addressed to us
  (target system ours or 0, target component ours or 0).
- ``PARAM_VALUE``, ``STATUSTEXT`` (MAVLink 2 chunked when longer than 50 characters),
  ``AUTOPILOT_VERSION``.

Received:

- ``SET_ACTUATOR_CONTROL_TARGET`` (#139), target_system ours, ``group_mlx`` 0:
  ``controls[i]`` is the normalised command ``c`` in [0, 1] of motor ``i + 1``,
  mapped by :class:`mixers.actuation.MotorCommandMap` to ``u = c w_max^2 - w_h^2``.
  Values outside [0, 1] are clipped, NaN and -Inf become 0 (motor off), +Inf 1;
  each such value counts in ``counters.rejected_values``. Ignored while disarmed.
- ``COMMAND_LONG``/``COMMAND_INT``: ``COMPONENT_ARM_DISARM`` (400), ``INJECT_FAILURE``
  (420), ``SET_MESSAGE_INTERVAL`` (511), ``REQUEST_MESSAGE`` (512),
  ``REQUEST_AUTOPILOT_CAPABILITIES`` (520); any other command -> ``UNSUPPORTED``.
- ``PARAM_REQUEST_LIST``, ``PARAM_REQUEST_READ`` (by id or index), ``PARAM_SET``.
- ``HEARTBEAT`` of a peer: the first one is answered at once with HEARTBEAT and
  SYS_STATUS and, in lockstep, the first sample.
- ``REQUEST_DATA_STREAM`` (MAVProxy sends it) and everything else is counted in
  ``counters.ignored_messages`` and dropped: the streams are fixed by the options.

Parameters (all ``MAV_PARAM_TYPE_REAL32``, in this order)
---------------------------------------------------------
``SIM_MOT1_EFF`` .. ``SIM_MOT{l}_EFF`` in [0, 1]: effectiveness Lambda_i in effect;
``SIM_TELEM_EN`` in {0, 1}: stream ATTITUDE/HIGHRES_IMU; ``SIM_FALLBACK_S`` in
[0.01, 60]: command timeout (s); ``SYS_FAILURE_EN`` in {0, 1}: accept
``MAV_CMD_INJECT_FAILURE`` (as PX4); ``SIM_GYRO_STUCK`` in {0, 1}: the reported rates
(ATTITUDE and HIGHRES_IMU gyro fields) stay at their last value while the plant keeps
moving (a frozen rate sensor; also from ``simulation.gyro_stuck_at_s`` of the scenario on).
The fallback rate controller, the autopilot's own, flies on the true rates. A refused
``PARAM_SET`` is answered with the unchanged ``PARAM_VALUE`` and a ``STATUSTEXT`` saying why.

Effectiveness
-------------
Lambda starts at ``scenario.effectiveness`` and follows ``scenario.faults``
(:meth:`mixers.scenario.FaultSchedule.effectiveness_at` at the start time ``t_k`` of
each step, so a fault at ``time_s`` acts from the first step with ``t_k >= time_s``).
``PARAM_SET SIM_MOTi_EFF`` and ``INJECT_FAILURE`` type OFF override the schedule for
that motor from then on; ``INJECT_FAILURE`` type OK removes the override, the motor
returns to its scenario value at the current time. Each change is announced with a
``STATUSTEXT`` such as ``motor 3 effectiveness 1.00 -> 0.50 (param)``.

Arming and fallback
-------------------
The stub starts armed unless told otherwise, so a lockstep run flies at once. While
disarmed, actuator commands are ignored (``counters.ignored_disarmed``) and the plant
is held at hover trim (``u = 0``); the stub simulates no ground contact, so disarmed
simply means "the companion has no authority". On the rigid-body plant the translation
(:class:`mixers.plants.translation.Translation`: thrust along body -z, gravity, a linear drag of
:data:`DRAG_N_PER_M_S_PER_KG` per kg, no ground) follows the attitude and thrust for the reports;
nothing acts back on the rotation. In lockstep
a command received while disarmed still advances the clock by one step, so the loop
never stalls.

Outside lockstep, when no actuator command has arrived for more than
``SIM_FALLBACK_S`` of simulated time (which the real-time clock keeps equal to wall
time), PX4's own rate controller and allocator (stock gains) holding zero rates take over
(:attr:`mode` ``"fallback"``), as an autopilot taking control back; the next command
hands control back (``"offboard"``). Both transitions are announced.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavio.statustext import StatustextEncoder
from mixers.actuation import MotorCommandMap, SquaredSpeeds
from mixers.attitude import thrust_axis
from mixers.controller import RateController, make_controller
from mixers.errors import ConfigError
from mixers.feedback import FeedbackRequest, build_feedback
from mixers.plants import RatePlant, RigidBodyPlant, make_plant
from mixers.plants.translation import Translation
from mixers.scenario import Scenario

__all__ = [
    "DRAG_N_PER_M_S_PER_KG",
    "FALLBACK_TIMEOUT_RANGE_S",
    "MAX_TELEMETRY_HZ",
    "Vehicle",
    "VehicleConfig",
    "VehicleCounters",
    "parameter_names",
]

_log = logging.getLogger(__name__)

Message: TypeAlias = mavlink.MAVLink_message

MAX_TELEMETRY_HZ = 1000.0
MAX_ACTUATOR_STATUS_HZ = 50.0
#: Linear drag of the stub's bodies, N per m/s per kg of mass (a time constant of 5 s on the speed).
DRAG_N_PER_M_S_PER_KG = 0.2
FALLBACK_TIMEOUT_RANGE_S = (0.01, 60.0)

_MAV_TYPES = {4: mavlink.MAV_TYPE_QUADROTOR, 6: mavlink.MAV_TYPE_HEXAROTOR, 8: mavlink.MAV_TYPE_OCTOROTOR}
# PX4 custom_mode: main mode in bits 16-23 (px4_custom_mode.h).
_PX4_MAIN_MODE_ACRO = 5
_PX4_MAIN_MODE_OFFBOARD = 6
_PX4_MAIN_MODE_SHIFT = 16
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)
_SENSORS_GYRO = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
_HIGHRES_GYRO_FIELDS = 0b111000  # xgyro, ygyro, zgyro updated
_HIGHRES_FIELDS = 0b111100  # zacc too (rigid-body plant: body-z specific force -T/m plus noise)
_UINT16_UNKNOWN = 65535
_MOTOR_PARAM = "SIM_MOT{}_EFF"
_PARAM_TELEM = "SIM_TELEM_EN"
_PARAM_FALLBACK = "SIM_FALLBACK_S"
_PARAM_FAILURE = "SYS_FAILURE_EN"
_PARAM_GYRO_STUCK = "SIM_GYRO_STUCK"


@dataclass(frozen=True, kw_only=True, slots=True)
class VehicleConfig:
    """Settings of a simulated vehicle (the ``sitl-stub`` options).

    Attributes
    ----------
    system_id, component_id : int
        Our MAVLink address (1-255).
    lockstep : bool
        One step per actuator command (else the caller steps it in real time).
    telemetry_hz : float or None
        ATTITUDE rate in real time (Hz, up to 1000 and the control rate); ``None``:
        the scenario's ``rate_hz``. Realised as every ``round(rate_hz / telemetry_hz)``-th
        step. Lockstep always sends one sample per step.
    highres_imu : bool
        Also send HIGHRES_IMU with every ATTITUDE.
    fallback_timeout_s : float
        Initial ``SIM_FALLBACK_S`` (s).
    start_armed : bool
    """

    system_id: int = 1
    component_id: int = 1
    lockstep: bool = False
    telemetry_hz: float | None = None
    highres_imu: bool = False
    fallback_timeout_s: float = 0.5
    start_armed: bool = True

    def check(self) -> None:
        """Raise :class:`ConfigError` naming the first invalid setting."""
        for name in ("system_id", "component_id"):
            value = getattr(self, name)
            if not 1 <= value <= 255:
                raise ConfigError(f"{name}: expected an integer in 1..255, found {value!r}")
        if self.telemetry_hz is not None and not 0.0 < self.telemetry_hz <= MAX_TELEMETRY_HZ:
            raise ConfigError(f"telemetry_hz: expected a number in (0, {MAX_TELEMETRY_HZ:g}], "
                              f"found {self.telemetry_hz!r}")
        low, high = FALLBACK_TIMEOUT_RANGE_S
        if not low <= self.fallback_timeout_s <= high:
            raise ConfigError(f"fallback_timeout_s: expected a number in [{low}, {high}], "
                              f"found {self.fallback_timeout_s!r}")


@dataclass(slots=True)
class VehicleCounters:
    """What the vehicle has seen and done; everything a test or a health check needs."""

    steps: int = 0
    samples: int = 0  # ATTITUDE samples produced (streamed, first, re-sent or requested)
    actuator_commands: int = 0  # applied SET_ACTUATOR_CONTROL_TARGET
    ignored_disarmed: int = 0  # SET_ACTUATOR_CONTROL_TARGET while disarmed
    ignored_not_for_us: int = 0  # other target system, other group, commands for others
    rejected_values: int = 0  # control values clipped (non-finite or outside [0, 1])
    commands: int = 0  # COMMAND_LONG/COMMAND_INT answered
    commands_refused: int = 0  # ... with a result other than ACCEPTED
    params_refused: int = 0
    ignored_messages: int = 0  # message types the stub does not handle
    fallback_engagements: int = 0
    fallback_releases: int = 0
    statustexts: int = 0


def parameter_names(motor_count: int) -> list[str]:
    """Parameter ids in index order: ``SIM_MOT1_EFF`` .. ``SIM_MOT{l}_EFF``, then the rest."""
    return [_MOTOR_PARAM.format(i) for i in range(1, motor_count + 1)] + [
        _PARAM_TELEM, _PARAM_FALLBACK, _PARAM_FAILURE, _PARAM_GYRO_STUCK]


def _decimation(rate_hz: float, wanted_hz: float) -> int:
    """Steps between samples for a stream wanted at ``wanted_hz`` from a ``rate_hz`` clock."""
    return max(1, round(rate_hz / wanted_hz))


def _as_text(value: str | bytes) -> str:
    if isinstance(value, bytes):
        value = value.decode("ascii", errors="replace")
    return value.split("\x00", 1)[0]


class Vehicle:
    """A multirotor rate plant that speaks MAVLink like an autopilot (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        Frame, model, control rate, initial effectiveness and fault schedule.
    config : VehicleConfig
    plant : RatePlant, optional
        Defaults to :func:`mixers.plants.make_plant` for the scenario.

    Raises
    ------
    ConfigError
        Invalid config, a motor count other than 4, 6 or 8, or a frame without mass (no hover trim).
    DesignError
        The scenario's design for the fallback controller is infeasible (real time only).
    """

    def __init__(self, scenario: Scenario, config: VehicleConfig, plant: RatePlant | None = None) -> None:
        config.check()
        motor_count = scenario.frame.motor_count
        if motor_count not in _MAV_TYPES:
            raise ConfigError(f"vehicle '{scenario.vehicle}': the stub supports 4, 6 or 8 motors, found {motor_count}")
        if config.telemetry_hz is not None and config.telemetry_hz > scenario.rate_hz:
            raise ConfigError(
                f"telemetry_hz: {config.telemetry_hz:g} Hz is above the scenario's rate_hz {scenario.rate_hz:g} Hz "
                "(the plant changes once per control period)"
            )
        if scenario.rate_hz > MAX_TELEMETRY_HZ:
            raise ConfigError(f"scenario.rate_hz: at most {MAX_TELEMETRY_HZ:g} Hz for the stub, "
                              f"found {scenario.rate_hz:g}")
        self.scenario = scenario
        self.config = config
        self.motor_count = motor_count
        self.command_map = MotorCommandMap.for_frame(scenario.frame)  # ConfigError without mass
        self._hover_list = self.command_map.hover_speed_squared.tolist()
        self.plant: RatePlant = plant if plant is not None else make_plant(scenario)
        self._has_attitude = hasattr(self.plant, "euler_angles")  # the linear model has none
        mass_kg = scenario.frame.mass_kg
        self._body = self.plant if isinstance(self.plant, RigidBodyPlant) else None
        self.translation = None if self._body is None or mass_kg is None else \
            Translation(mass_kg, drag_N_per_m_s=DRAG_N_PER_M_S_PER_KG * mass_kg, ground_z_m=None)
        self.counters = VehicleCounters()
        self.rate_hz = scenario.rate_hz
        self.period_s = scenario.period_s

        self._schedule = scenario.fault_schedule()
        self._schedule_settled_s = max((f.time_s + f.ramp_s for f in self._schedule.faults), default=0.0)
        self._next_fault = 0
        self._effectiveness = self._schedule.initial.copy()
        self._override = np.zeros(motor_count, dtype=bool)
        self._override_values = np.zeros(motor_count)

        self._step_index = 0
        self.armed = config.start_armed
        self.mode = "offboard"
        self.telemetry_enabled = True
        self.failure_injection_enabled = True
        self.gyro_stuck = False
        self._gyro_stuck_at_s = scenario.simulation.gyro_stuck_at_s
        self._reported_rates: tuple[float, ...] = (0.0, 0.0, 0.0)  # the last sent: a frozen sensor repeats them
        self.fallback_timeout_s = config.fallback_timeout_s
        self.peer_seen = False
        self._last_command_s = 0.0
        self._commanded_u = np.zeros(motor_count)  # hover trim until the first command
        self._hover_u = np.zeros(motor_count)
        self._applied_u = np.zeros(motor_count)  # replaced each step, never changed in place
        # (t_k, u applied from t_k, and at t_{k+1} the translation's and attitude's report or None)
        self._deferred_status: tuple[float, np.ndarray, list[Message]] | None = None
        self._fallback_active = False
        # Built up front so that a design problem fails at start, not mid-flight; lockstep
        # never falls back.
        self._fallback: RateController | None = None if config.lockstep else self._make_fallback_controller()
        self._statustext = StatustextEncoder(mavlink)

        telemetry_hz = scenario.rate_hz if config.telemetry_hz is None else config.telemetry_hz
        self.telemetry_decimation = 1 if config.lockstep else _decimation(scenario.rate_hz, telemetry_hz)
        self.actuator_status_decimation = max(
            self.telemetry_decimation, math.ceil(scenario.rate_hz / MAX_ACTUATOR_STATUS_HZ - 1e-9)
        )
        self._param_names = parameter_names(motor_count)
        self._param_index = {name: i for i, name in enumerate(self._param_names)}
        self._handlers: dict[int, Callable[[Message], list[Message]]] = {
            mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: self._on_actuator_target,
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            mavlink.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            mavlink.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
        }
        self._commands: dict[int, Callable[[tuple[float, ...]], tuple[int, list[Message]]]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink.MAV_CMD_INJECT_FAILURE: self._cmd_inject_failure,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
        }

    # ------------------------------------------------------------------ state

    @property
    def step_index(self) -> int:
        """k: control periods simulated so far."""
        return self._step_index

    @property
    def time_s(self) -> float:
        """Simulated time t_k = k / rate_hz (s) of the current sample."""
        return self._step_index / self.rate_hz

    @property
    def effectiveness(self) -> np.ndarray:
        """Lambda diagonal in effect (shape (l,)); a copy."""
        return self._effectiveness.copy()

    @property
    def applied_commands_norm(self) -> np.ndarray:
        """Normalised commands applied over the last step (hover trim before the first), shape (l,)."""
        return self._normalised(self._applied_u)

    def _normalised(self, u: np.ndarray) -> np.ndarray:
        return self.command_map.to_normalised(u, np.empty(self.motor_count), SquaredSpeeds.ABOUT_HOVER)

    @property
    def rates_rad_s(self) -> np.ndarray:
        """Measured body rates of the current sample (rad/s, shape (3,))."""
        return self.plant.rates_rad_s

    # --------------------------------------------------------------- stepping

    def step(self) -> list[Message]:
        """Advance one control period from t_k to t_{k+1}; return the messages due at once
        (schedule announcements, then the sample).

        Lambda(t_k) (schedule and overrides) and the command in force (companion,
        fallback controller, or hover trim while disarmed) act over the whole period.
        The step's ACTUATOR_OUTPUT_STATUS, when due, comes from :meth:`deferred_messages`,
        to be sent after the sample: in lockstep the peer's answer waits for the sample alone.
        """
        t_s = self.time_s
        out: list[Message] = []
        self._apply_schedule(t_s, out)
        if self._gyro_stuck_at_s is not None and t_s >= self._gyro_stuck_at_s:
            self._gyro_stuck_at_s = None
            out.extend(self._freeze_gyro(True, "schedule"))
        if not self.config.lockstep:
            self._check_fallback(t_s, out)
        self._applied_u = self._command_in_force()
        self.plant.step(self._applied_u, self._effectiveness)
        if self.translation is not None and self._body is not None:
            self.translation.step(self.period_s, self._body.thrust_N, thrust_axis(self._body.attitude_quaternion))
        self._step_index += 1
        self.counters.steps += 1
        k = self._step_index
        if self.telemetry_enabled and k % self.telemetry_decimation == 0:
            out.extend(self.sample_messages())
        if k % self.actuator_status_decimation == 0:
            self._deferred_status = (t_s, self._applied_u, self._motion_messages())
        return out

    def _motion_messages(self) -> list[Message]:
        """LOCAL_POSITION_NED and ATTITUDE_QUATERNION of now, on the rigid-body plant (else none)."""
        if self.translation is None or self._body is None:
            return []
        time_boot_ms = round(self.time_s * 1e3)
        x, y, z = self.translation.position_m.tolist()
        vx, vy, vz = self.translation.velocity_m_s.tolist()
        q = self._body.attitude_quaternion.tolist()
        p, q_rate, r = self._body.true_rates_rad_s.tolist()
        return [mavlink.MAVLink_local_position_ned_message(time_boot_ms, x, y, z, vx, vy, vz),
                mavlink.MAVLink_attitude_quaternion_message(time_boot_ms, *q, p, q_rate, r, [0.0] * 4)]

    def deferred_messages(self) -> list[Message]:
        """What the last step reports after its sample: ACTUATOR_OUTPUT_STATUS (at most
        50 Hz), built now from what that step applied, and on the rigid body LOCAL_POSITION_NED and
        ATTITUDE_QUATERNION; empty when none is due or once taken. Only the last step's is kept: a
        caller that steps on without taking it loses it."""
        due = self._deferred_status
        if due is None:
            return []
        self._deferred_status = None
        t_s, applied_u, motion = due
        return [self._actuator_output_status(t_s, applied_u), *motion]

    def _command_in_force(self) -> np.ndarray:
        if not self.armed:
            return self._hover_u
        if self._fallback_active and self._fallback is not None:
            output = self._fallback.step(self.plant.rates_rad_s, np.zeros(3), adapt=False)
            return self.command_map.about_hover(output.u, output.speeds)
        return self._commanded_u

    def _apply_schedule(self, t_s: float, out: list[Message]) -> None:
        faults = self._schedule.faults
        while self._next_fault < len(faults) and t_s >= faults[self._next_fault].time_s:
            fault = faults[self._next_fault]
            self._next_fault += 1
            i = fault.motor - 1
            if self._override[i]:
                _log.info("scheduled fault on motor %d at %.3f s ignored: manual override", fault.motor, t_s)
                continue
            how = "schedule" if fault.ramp_s <= 0.0 else f"schedule, ramp {fault.ramp_s:g} s"
            out.extend(self._announce_effectiveness(i, self._effectiveness[i], fault.effectiveness, how))
        if faults and t_s <= self._schedule_settled_s + self.period_s:
            scheduled = self._schedule.effectiveness_at(t_s)
            self._effectiveness = np.where(self._override, self._override_values, scheduled)

    def _check_fallback(self, t_s: float, out: list[Message]) -> None:
        if self._fallback_active or self._fallback is None or not self.armed:
            return
        silence_s = t_s - self._last_command_s
        if silence_s > self.fallback_timeout_s:
            self._fallback.reset()
            self._fallback_active = True
            self.mode = "fallback"
            self.counters.fallback_engagements += 1
            out.extend(self.statustext(
                f"fallback: no actuator commands for {silence_s:.2f} s, autopilot rate controller engaged",
                mavlink.MAV_SEVERITY_WARNING,
            ))

    def _make_fallback_controller(self) -> RateController:
        """The autopilot's own rate loop: PX4's rate controller and allocator (:mod:`mixers.feedback.px4_rate`,
        :mod:`mixers.allocation.px4_mixer`) with its stock gains, on the scenario's allocation axes; its
        integrator holds a degraded motor's trim, which the bare pseudo-inverse did not."""
        design = self.scenario.design()
        inputs = self.scenario.virtual_inputs(design)
        u_min, u_max = self.command_map.limits(inputs.speeds)
        frame = self.scenario.frame
        feedback = build_feedback("px4_rate", FeedbackRequest(design=design, frame=frame))
        return make_controller(design, inputs, allocator="px4", feedback=feedback, frame=frame, u_min=u_min,
                               u_max=u_max)

    def _release_fallback(self, out: list[Message]) -> None:
        self._fallback_active = False
        self.mode = "offboard"
        self.counters.fallback_releases += 1
        out.extend(self.statustext("offboard: actuator commands resumed, autopilot rate controller released"))

    # --------------------------------------------------------------- messages

    def receive(self, msg: Message) -> list[Message]:
        """Handle one decoded message; return the replies (possibly none).

        In lockstep an applied (or disarmed-ignored) actuator command also advances
        one step, and the replies include the new sample.
        """
        handler = self._handlers.get(msg.get_msgId())
        if handler is None:
            self.counters.ignored_messages += 1
            return []
        return handler(msg)

    def heartbeat_messages(self) -> list[Message]:
        """HEARTBEAT and SYS_STATUS (send at 1 Hz wall clock)."""
        base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        main_mode = _PX4_MAIN_MODE_ACRO if self.mode == "fallback" else _PX4_MAIN_MODE_OFFBOARD
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        heartbeat = mavlink.MAVLink_heartbeat_message(
            _MAV_TYPES[self.motor_count], mavlink.MAV_AUTOPILOT_PX4, base_mode,
            main_mode << _PX4_MAIN_MODE_SHIFT, status, 3,
        )
        sys_status = mavlink.MAVLink_sys_status_message(
            _SENSORS_GYRO, _SENSORS_GYRO, _SENSORS_GYRO, 0, _UINT16_UNKNOWN, -1, -1, 0, 0, 0, 0, 0, 0,
        )
        return [heartbeat, sys_status]

    def sample_messages(self) -> list[Message]:
        """The current sample: ATTITUDE (and HIGHRES_IMU if enabled), stamped with t_k."""
        if self.gyro_stuck:
            p, q, r = self._reported_rates
        else:
            p, q, r = self._reported_rates = self.plant.measured_rates
        roll, pitch, yaw = self.plant.euler_angles if self._has_attitude else (0.0, 0.0, 0.0)  # type: ignore[attr-defined]
        t_s = self.time_s
        self.counters.samples += 1
        msgs: list[Message] = [mavlink.MAVLink_attitude_message(round(t_s * 1e3), roll, pitch, yaw, p, q, r)]
        if self.config.highres_imu:
            zacc = self.plant.specific_force_z_m_s2
            msgs.append(mavlink.MAVLink_highres_imu_message(
                round(t_s * 1e6), 0.0, 0.0, 0.0 if zacc is None else zacc, p, q, r, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                _HIGHRES_FIELDS if zacc is not None else _HIGHRES_GYRO_FIELDS,
            ))
        return msgs

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_NOTICE) -> list[Message]:
        """STATUSTEXT message(s) for ``text``; longer than 50 characters -> MAVLink 2 chunks."""
        self.counters.statustexts += 1
        _log.info("statustext: %s", text)
        return self._statustext.messages(severity, text)

    def _actuator_output_status(self, t_s: float, applied_u: np.ndarray) -> Message:
        actuator = self._normalised(applied_u).tolist() + [0.0] * (32 - self.motor_count)
        return mavlink.MAVLink_actuator_output_status_message(round(t_s * 1e6), (1 << self.motor_count) - 1, actuator)

    def _on_heartbeat(self, msg: Message) -> list[Message]:
        if msg.get_srcSystem() == self.config.system_id and msg.get_srcComponent() == self.config.component_id:
            return []  # our own heartbeat, echoed by a router
        if self.peer_seen:
            return []
        # Answer the first peer at once rather than at the next 1 Hz heartbeat: discovery
        # by MAVSDK or a companion then takes milliseconds.
        self.peer_seen = True
        _log.info("first peer heartbeat from %d/%d", msg.get_srcSystem(), msg.get_srcComponent())
        out = self.heartbeat_messages()
        if self.config.lockstep and self.telemetry_enabled:
            out.extend(self.sample_messages())
        return out

    def _on_actuator_target(self, msg: Message) -> list[Message]:
        if msg.target_system != self.config.system_id or msg.group_mlx != 0:
            self.counters.ignored_not_for_us += 1
            return []
        out: list[Message] = []
        if self.armed:
            self._set_command(msg.controls)
            self.counters.actuator_commands += 1
            self._last_command_s = self.time_s
            if self._fallback_active:
                self._release_fallback(out)
        else:
            self.counters.ignored_disarmed += 1
        if self.config.lockstep:
            out.extend(self.step())
        return out

    def _set_command(self, controls: list[float]) -> None:
        values = controls[: self.motor_count]
        for c in values:
            if not 0.0 <= c <= 1.0:  # NaN fails both comparisons
                break
        else:
            # Valid commands: from_normalised's u = c w_max^2 - w_h^2 without its clipping (a
            # no-op here), on Python floats: the same two IEEE operations per motor as the
            # ufuncs, at a third of their cost on l-vectors.
            max_sq = self.command_map.max_speed_squared
            self._commanded_u = np.array([c * max_sq - trim for c, trim in zip(values, self._hover_list, strict=True)])
            return
        self.counters.rejected_values += sum(1 for c in values if not 0.0 <= c <= 1.0)
        values = np.nan_to_num(np.asarray(values, dtype=float), nan=0.0, posinf=1.0, neginf=0.0)
        self._commanded_u = self.command_map.from_normalised(values)

    # --------------------------------------------------------------- commands

    def _addressed_to_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.config.system_id) and target_component in (0, self.config.component_id)

    def _on_command_long(self, msg: Message) -> list[Message]:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return self._on_command(msg, params)

    def _on_command_int(self, msg: Message) -> list[Message]:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        return self._on_command(msg, params)

    def _on_command(self, msg: Message, params: tuple[float, ...]) -> list[Message]:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            self.counters.ignored_not_for_us += 1
            return []
        handler = self._commands.get(msg.command)
        if handler is None:
            result, extra = mavlink.MAV_RESULT_UNSUPPORTED, list[Message]()
        else:
            result, extra = handler(params)
        self.counters.commands += 1
        if result != mavlink.MAV_RESULT_ACCEPTED:
            self.counters.commands_refused += 1
            _log.debug("command %d %s from %d/%d: result %d", msg.command, params, msg.get_srcSystem(),
                       msg.get_srcComponent(), result)
        ack = mavlink.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        return [ack, *extra]

    def _cmd_arm_disarm(self, params: tuple[float, ...]) -> tuple[int, list[Message]]:
        if params[0] not in (0.0, 1.0):
            return mavlink.MAV_RESULT_DENIED, self.statustext(
                f"arm/disarm: param1 must be 0 or 1, found {params[0]!r}", mavlink.MAV_SEVERITY_WARNING
            )
        armed = params[0] == 1.0
        if armed == self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, []
        self.armed = armed
        self._last_command_s = self.time_s  # the command timeout starts now
        return mavlink.MAV_RESULT_ACCEPTED, self.statustext("armed" if armed else "disarmed: rotors held at hover trim")

    def _cmd_inject_failure(self, params: tuple[float, ...]) -> tuple[int, list[Message]]:
        unit, kind, instance = params[0], params[1], params[2]
        if unit != mavlink.FAILURE_UNIT_SYSTEM_MOTOR or kind not in (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF):
            return mavlink.MAV_RESULT_UNSUPPORTED, []
        if not self.failure_injection_enabled:
            return mavlink.MAV_RESULT_DENIED, self.statustext(
                "inject failure: refused, SYS_FAILURE_EN is 0", mavlink.MAV_SEVERITY_WARNING
            )
        if not (math.isfinite(instance) and instance == int(instance) and 0 <= instance <= self.motor_count):
            return mavlink.MAV_RESULT_DENIED, self.statustext(
                f"inject failure: motor instance {instance!r} not in 0..{self.motor_count}",
                mavlink.MAV_SEVERITY_WARNING,
            )
        motors = range(self.motor_count) if instance == 0 else (int(instance) - 1,)
        out: list[Message] = []
        if kind == mavlink.FAILURE_TYPE_OFF:
            for i in motors:
                out.extend(self._override_effectiveness(i, 0.0, "inject off"))
        else:
            scheduled = self._schedule.effectiveness_at(self.time_s)
            for i in motors:
                self._override[i] = False
                out.extend(self._change_effectiveness(i, float(scheduled[i]), "inject ok"))
        return mavlink.MAV_RESULT_ACCEPTED, out

    def _cmd_set_message_interval(self, params: tuple[float, ...]) -> tuple[int, list[Message]]:
        """Stream rates are fixed by the scenario and the options: only "default rate" (0) of a
        stream we send is accepted; anything else is UNSUPPORTED."""
        message_id, interval_us = params[0], params[1]
        if interval_us == 0 and message_id in self._streamed_ids():
            return mavlink.MAV_RESULT_ACCEPTED, []
        return mavlink.MAV_RESULT_UNSUPPORTED, []

    def _streamed_ids(self) -> set[int]:
        ids = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS,
            mavlink.MAVLINK_MSG_ID_ATTITUDE,
            mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
        }
        if self.translation is not None:
            ids |= {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION}
        if self.config.highres_imu:
            ids.add(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU)
        return ids

    def _cmd_request_message(self, params: tuple[float, ...]) -> tuple[int, list[Message]]:
        message_id = params[0]
        producers: dict[float, Callable[[], list[Message]]] = {
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda: [self._autopilot_version()],
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: lambda: self.heartbeat_messages()[:1],
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: lambda: self.heartbeat_messages()[1:],
            mavlink.MAVLINK_MSG_ID_ATTITUDE: lambda: self.sample_messages()[:1],
            mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
                lambda: [self._actuator_output_status(self.time_s, self._applied_u)],
        }
        producer = producers.get(message_id)
        if producer is None:
            return mavlink.MAV_RESULT_DENIED, []
        return mavlink.MAV_RESULT_ACCEPTED, producer()

    def _cmd_request_capabilities(self, params: tuple[float, ...]) -> tuple[int, list[Message]]:
        return mavlink.MAV_RESULT_ACCEPTED, [self._autopilot_version()]

    def _autopilot_version(self) -> Message:
        return mavlink.MAVLink_autopilot_version_message(
            _CAPABILITIES, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.config.system_id, [0] * 18
        )

    # ---------------------------------------------------------- effectiveness

    def _override_effectiveness(self, i: int, value: float, how: str) -> list[Message]:
        self._override[i] = True
        self._override_values[i] = value
        return self._change_effectiveness(i, value, how)

    def _change_effectiveness(self, i: int, value: float, how: str) -> list[Message]:
        old = float(self._effectiveness[i])
        self._effectiveness = self._effectiveness.copy()
        self._effectiveness[i] = value
        return self._announce_effectiveness(i, old, value, how)

    def _announce_effectiveness(self, i: int, old: float, new: float, how: str) -> list[Message]:
        return self.statustext(f"motor {i + 1} effectiveness {old:.2f} -> {new:.2f} ({how})")

    def _freeze_gyro(self, stuck: bool, how: str) -> list[Message]:
        if stuck == self.gyro_stuck:
            return []
        self.gyro_stuck = stuck
        what = "frozen at its last value" if stuck else "live again"
        return self.statustext(f"rate sensor {what} ({how})", mavlink.MAV_SEVERITY_WARNING)

    # ------------------------------------------------------------- parameters

    def _param_value(self, index: int) -> float:
        name = self._param_names[index]
        if index < self.motor_count:
            return float(self._effectiveness[index])
        if name == _PARAM_TELEM:
            return float(self.telemetry_enabled)
        if name == _PARAM_FALLBACK:
            return self.fallback_timeout_s
        if name == _PARAM_GYRO_STUCK:
            return float(self.gyro_stuck)
        return float(self.failure_injection_enabled)

    def _param_message(self, index: int) -> Message:
        return mavlink.MAVLink_param_value_message(
            self._param_names[index].encode("ascii"), self._param_value(index),
            mavlink.MAV_PARAM_TYPE_REAL32, len(self._param_names), index,
        )

    def _for_our_component(self, msg: Message) -> bool:
        if self._addressed_to_us(msg.target_system, msg.target_component):
            return True
        self.counters.ignored_not_for_us += 1
        return False

    def _on_param_request_list(self, msg: Message) -> list[Message]:
        if not self._for_our_component(msg):
            return []
        return [self._param_message(i) for i in range(len(self._param_names))]

    def _on_param_request_read(self, msg: Message) -> list[Message]:
        if not self._for_our_component(msg):
            return []
        index = msg.param_index if msg.param_index >= 0 else self._param_index.get(_as_text(msg.param_id), -1)
        if not 0 <= index < len(self._param_names):
            _log.debug("PARAM_REQUEST_READ for unknown %r / index %d", msg.param_id, msg.param_index)
            return []
        return [self._param_message(index)]

    def _on_param_set(self, msg: Message) -> list[Message]:
        if not self._for_our_component(msg):
            return []
        name = _as_text(msg.param_id)
        index = self._param_index.get(name)
        if index is None:
            self.counters.params_refused += 1
            return self.statustext(f"param set: unknown parameter {name!r}", mavlink.MAV_SEVERITY_WARNING)
        value = float(msg.param_value)
        problem, out = self._set_param(index, value)
        if problem is not None:
            self.counters.params_refused += 1
            out = self.statustext(f"param {name}: {problem}, kept {self._param_value(index):g}",
                                  mavlink.MAV_SEVERITY_WARNING)
        return [self._param_message(index), *out]

    def _set_param(self, index: int, value: float) -> tuple[str | None, list[Message]]:
        """Apply a parameter; return (reason for refusing or None, announcements)."""
        name = self._param_names[index]
        if not math.isfinite(value):
            return f"{value!r} is not a finite number", []
        if index < self.motor_count:
            if not 0.0 <= value <= 1.0:
                return f"{value:g} outside [0, 1]", []
            return None, self._override_effectiveness(index, value, "param")
        if name == _PARAM_FALLBACK:
            low, high = FALLBACK_TIMEOUT_RANGE_S
            if not low <= value <= high:
                return f"{value:g} outside [{low:g}, {high:g}] s", []
            self.fallback_timeout_s = value
            return None, []
        if value not in (0.0, 1.0):
            return f"{value:g} is not 0 or 1", []
        if name == _PARAM_TELEM:
            self.telemetry_enabled = value == 1.0
            return None, self.statustext(f"rate telemetry {'enabled' if self.telemetry_enabled else 'disabled'}")
        if name == _PARAM_GYRO_STUCK:
            return None, self._freeze_gyro(value == 1.0, "param")
        self.failure_injection_enabled = value == 1.0
        return None, []
