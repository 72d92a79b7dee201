"""The ArduPilot personality: a copter with ArduPilot's rate loop, matrix mixer and Lua scripting.

No sockets or clocks here: :meth:`ArduPilotVehicle.receive` takes decoded MAVLink messages and
:meth:`ArduPilotVehicle.step` advances one 400 Hz period; both return the messages to send.

Loop, each 2.5 ms of simulated time
-----------------------------------
1. desired body rates = the scenario's reference at t (ACRO with a stick profile);
2. :class:`~mixers.feedback.ardupilot_rate.RatePid` on the gyro (``ATC_RAT_*`` parameters);
3. :func:`~mixers.allocation.ardupilot_matrix.mix` with the factor table ``Motors_dynamic`` holds
   (loaded by the Lua script) or, with ``oracle=True``, the oracle table for the true
   effectiveness (:func:`mixers.ardupilot.oracle_factor_table`), throttle ``MOT_THST_HOVER``;
4. motor outputs -> thrust linear in output (``w^2 = out w_max^2``, ``MOT_THST_EXPO`` 0) ->
   the rigid-body plant of :mod:`mixers.plants` with the scenario's effectiveness, faults and
   ``simulation`` settings, environment included (always the rigid body: the scenario's ``model`` and
   ``rate_hz`` keys are not used here; ``simulation.gyro_cutoff_hz`` is ArduCopter's ``INS_GYRO_FILTER``,
   20 Hz by default on a real copter, and no other gyro filter runs);
   from ``simulation.gyro_stuck_at_s`` on, the gyro the scripts read and ATTITUDE reports stays
   at its last value (a frozen sensor) while the rate loop keeps the true gyro;
5. every Lua script whose time has come runs (its ``return update, ms`` schedules it).

MAVLink (ardupilotmega dialect, system ``system_id``, component 1)
------------------------------------------------------------------
Sent: HEARTBEAT 1 Hz (by the endpoint: ``MAV_AUTOPILOT_ARDUPILOTMEGA``, type by motor count,
armed, custom mode ACRO = 1), whatever the scripts send (``mavlink:send_chan``, channel 0 is
the stub's one link), their ``gcs:send_text`` as STATUSTEXT, and at ``telemetry_hz``
ATTITUDE and PID_TUNING for roll, pitch, yaw (axes 1-3; desired and achieved in rad/s, FF, P,
I, D normalised), as ArduPilot streams them with ``GCS_PID_MASK`` 7.
Received: every message is offered to the scripts' queue (``mavlink:register_rx_msgid``);
COMMAND_LONG addressed to us -> COMMAND_ACK UNSUPPORTED; the rest is ignored.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20.common import MAVLink_message as Message

from mixers.actuation import MotorCommandMap
from mixers.allocation.ardupilot_matrix import MixLimits, mix
from mixers.ardupilot import oracle_factor_table
from mixers.feedback.ardupilot_rate import ARDUPILOT_RATE_DEFAULTS, RateGains, RatePid, ardupilot_rate_gains
from mixers.plants import RigidBodyPlant
from mixers.scenario import Scenario

from .scripting import (
    AP_MOTORS_MAX_NUM_MOTORS,
    SCR_VM_I_COUNT,
    LuaScript,
    ScriptEnvironment,
    VehicleSignals,
    message_struct,
)

__all__ = ["DEFAULT_PARAMETERS", "LOOP_RATE_HZ", "ArduPilotConfig", "ArduPilotVehicle", "RunStatistics"]

_log = logging.getLogger(__name__)

LOOP_RATE_HZ = 400.0
_MAV_TYPES = {3: mavlink.MAV_TYPE_TRICOPTER, 4: mavlink.MAV_TYPE_QUADROTOR, 6: mavlink.MAV_TYPE_HEXAROTOR,
              8: mavlink.MAV_TYPE_OCTOROTOR, 10: mavlink.MAV_TYPE_DECAROTOR, 12: mavlink.MAV_TYPE_DODECAROTOR}
_COPTER_MODE_ACRO = 1
_CHANNEL = 0

#: ArduCopter 4.x defaults of the parameters the personality uses (AC_AttitudeControl_Multi.h,
#: AP_MotorsMulticopter.cpp). ``--param NAME=VALUE`` overrides them.
DEFAULT_PARAMETERS: dict[str, float] = {
    **ARDUPILOT_RATE_DEFAULTS,
    "MOT_YAW_HEADROOM": 200.0,
    "SCR_VM_I_COUNT": float(SCR_VM_I_COUNT),
}


def _gains(parameters: dict[str, float]) -> tuple[RateGains, RateGains, RateGains]:
    return ardupilot_rate_gains({name: value for name, value in parameters.items()
                                 if name in ARDUPILOT_RATE_DEFAULTS}, where="--param")


@dataclass(frozen=True, kw_only=True, slots=True)
class ArduPilotConfig:
    """Settings of the personality (the ``sitl-stub --autopilot ardupilot`` options).

    Attributes
    ----------
    system_id : int
    scripts : tuple of (name, source)
        Lua scripts to run, as in ArduPilot's scripts directory.
    oracle : bool
        Mix with the oracle table of the true effectiveness, ignoring the scripts' tables.
    telemetry_hz : float
        ATTITUDE and PID_TUNING rate (simulated time).
    parameters : dict
        Overrides of :data:`DEFAULT_PARAMETERS`.
    wide_sysid : bool
        Hand scripts the 298-byte ``mavlink_message_t`` of MAVLink 2.1 trees instead of 291.
    """

    system_id: int = 1
    scripts: tuple[tuple[str, str], ...] = ()
    oracle: bool = False
    telemetry_hz: float = 50.0
    parameters: dict[str, float] = field(default_factory=dict)
    wide_sysid: bool = False


@dataclass(slots=True)
class RunStatistics:
    """Rate error (desired - true body rate) accumulated before and after the first fault."""

    first_fault_s: float | None
    sum_sq_before: float = 0.0
    count_before: int = 0
    sum_sq_after: float = 0.0
    count_after: int = 0

    def add(self, t_s: float, error_rad_s: np.ndarray) -> None:
        value = float(error_rad_s @ error_rad_s)
        if self.first_fault_s is None or t_s < self.first_fault_s:
            self.sum_sq_before += value
            self.count_before += 1
        else:
            self.sum_sq_after += value
            self.count_after += 1

    def as_dict(self) -> dict[str, float | None]:
        """RMS of the rate-error norm (rad/s) before and after the first fault (None: no samples)."""
        def rms(total: float, count: int) -> float | None:
            return math.sqrt(total / count) if count else None

        return {"rms_before_fault_rad_s": rms(self.sum_sq_before, self.count_before),
                "rms_after_fault_rad_s": rms(self.sum_sq_after, self.count_after)}


class ArduPilotVehicle:
    """The personality's state machine; see the module docstring."""

    def __init__(self, scenario: Scenario, config: ArduPilotConfig) -> None:
        unknown = sorted(set(config.parameters) - set(DEFAULT_PARAMETERS))
        if unknown:
            raise ValueError(f"unknown parameter {unknown[0]} (known: {', '.join(DEFAULT_PARAMETERS)})")
        if scenario.frame.motor_count > AP_MOTORS_MAX_NUM_MOTORS:
            raise ValueError(f"frame '{scenario.frame.name}': {scenario.frame.motor_count} motors, ArduPilot's matrix "
                             f"mixer takes at most {AP_MOTORS_MAX_NUM_MOTORS}")
        self.scenario = scenario
        self.config = config
        self.frame = scenario.frame
        self.motor_count = self.frame.motor_count
        self.parameters = {**DEFAULT_PARAMETERS, **config.parameters}
        self.period_s = 1.0 / LOOP_RATE_HZ
        self.step_index = 0
        simulation = scenario.simulation
        self.plant = RigidBodyPlant(
            self.frame, control_period_s=self.period_s,
            physics_rate_hz=max(simulation.physics_rate_hz, 2.0 * LOOP_RATE_HZ),
            gyro_noise_rad_s=simulation.gyro_noise_rad_s,
            gyro_bias_rad_s=simulation.gyro_bias_rad_s, seed=simulation.seed,
            environment=simulation.environment,
        )
        self.command_map = MotorCommandMap.for_frame(self.frame)
        #: Throttle the simulated pilot holds (0..1): hover with the nominal vehicle.
        self.hover_throttle = float(np.mean(self.command_map.hover_speed_squared) / self.command_map.max_speed_squared)
        self.pid = RatePid(_gains(self.parameters))
        self.limits = MixLimits(rpy=np.zeros(3, dtype=bool))
        self.schedule = scenario.fault_schedule()
        self.effectiveness = self.schedule.effectiveness_at(0.0)
        self._oracle_for: np.ndarray | None = None
        self._oracle_table = np.zeros((self.motor_count, 4))
        self.outputs = np.zeros(self.motor_count)
        self.desired_rad_s = np.zeros(3)
        self.statistics = RunStatistics(min((f.time_s for f in scenario.faults), default=None))
        self.signals = VehicleSignals()
        self.environment = ScriptEnvironment(self.signals, _payload_length)
        self.scripts = [
            LuaScript(source, name, self.environment, int(self.parameters["SCR_VM_I_COUNT"]))
            for name, source in config.scripts
        ]
        self._telemetry_every = max(1, round(LOOP_RATE_HZ / config.telemetry_hz))
        self._mav = mavlink.MAVLink(None, srcSystem=config.system_id, srcComponent=1)
        self.peer_seen = False
        self._gyro_stuck_at_s = scenario.simulation.gyro_stuck_at_s
        self._update_signals(np.zeros(3), np.zeros(3))
        self._boot_messages = self._run_scripts()

    # ----------------------------------------------------------------- time

    @property
    def time_s(self) -> float:
        return self.step_index * self.period_s

    @property
    def time_us(self) -> int:
        return round(self.step_index * 1e6 / LOOP_RATE_HZ)

    def factor_table(self) -> np.ndarray:
        """The table the mixer uses now, shape (l, 4)."""
        if self.config.oracle:
            if self._oracle_for is None or not np.array_equal(self._oracle_for, self.effectiveness):
                self._oracle_for = self.effectiveness.copy()
                self._oracle_table = oracle_factor_table(self.frame, self.effectiveness)
            return self._oracle_table
        return self.environment.motors_dynamic.table(self.motor_count)

    def step(self) -> list[Message]:
        """Advance one 400 Hz period; return the messages to send."""
        t_s = self.time_s
        self.effectiveness = self.schedule.effectiveness_at(t_s)
        self.scenario.reference.value_at(t_s, self.desired_rad_s)
        gyro = self.plant.rates_rad_s
        self.statistics.add(t_s, self.desired_rad_s - self.plant.true_rates_rad_s)
        rpy, ff = self.pid.update(self.desired_rad_s, gyro, self.period_s, self.limits.rpy)
        motors_ready = self.config.oracle or self.environment.motors_dynamic.initialised
        if motors_ready:
            self.outputs, self.limits = mix(self.factor_table(), rpy + ff, self.hover_throttle,
                                            yaw_headroom=self.parameters["MOT_YAW_HEADROOM"] * 0.001)
        else:
            self.outputs = np.zeros(self.motor_count)  # pre-arm would fail: motors not initialised
        self.plant.step(self.command_map.from_normalised(self.outputs), self.effectiveness)
        self.step_index += 1
        self._update_signals(rpy, ff)
        out = self._boot_messages + self._run_scripts()
        self._boot_messages = []
        if self.step_index % self._telemetry_every == 0:
            out.extend(self._telemetry(rpy, ff))
        return out

    def _update_signals(self, rpy: np.ndarray, ff: np.ndarray) -> None:
        s = self.signals
        s.time_us = self.time_us
        if self._gyro_stuck_at_s is None or self.time_s < self._gyro_stuck_at_s:
            s.gyro_rad_s = self.plant.rates_rad_s
        s.accel_m_s2 = np.array([0.0, 0.0, -self.plant.thrust_N / float(self.frame.mass_kg or 1.0)])
        s.rpy_out = np.asarray(rpy, dtype=float).copy()
        s.rpy_ff = np.asarray(ff, dtype=float).copy()
        s.throttle_out = self.hover_throttle

    def _run_scripts(self) -> list[Message]:
        now_ms = self.time_us // 1000
        for script in self.scripts:
            script.run_due(now_ms)
        return self._script_output()

    def _script_output(self) -> list[Message]:
        env = self.environment
        out: list[Message] = []
        for chan, msgid, payload in env.mavlink.outbox:
            if chan == _CHANNEL:
                out.append(_decode_payload(msgid, payload))
        env.mavlink.outbox.clear()
        for severity, text in env.gcs.outbox:
            out.append(mavlink.MAVLink_statustext_message(severity, text.encode("utf-8")[:50], 0, 0))
        env.gcs.outbox.clear()
        return out

    def _telemetry(self, rpy: np.ndarray, ff: np.ndarray) -> list[Message]:
        true_rates = self.plant.true_rates_rad_s
        roll, pitch, yaw = self.plant.euler_rad
        boot_ms = self.time_us // 1000
        out: list[Message] = [mavlink.MAVLink_attitude_message(
            boot_ms, roll, pitch, yaw, *(float(v) for v in self.signals.gyro_rad_s))]
        p_term, i_term, d_term = self.pid.p_term, self.pid.integrator, self.pid.d_term
        for axis in range(3):
            out.append(mavlink.MAVLink_pid_tuning_message(
                axis + 1, float(self.pid.target[axis]), float(true_rates[axis]), float(ff[axis]),
                float(p_term[axis]), float(i_term[axis]), float(d_term[axis]), 0.0, 1.0))
        return out

    # --------------------------------------------------------------- MAVLink

    def heartbeat(self) -> Message:
        base_mode = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                     | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        return mavlink.MAVLink_heartbeat_message(
            _MAV_TYPES.get(self.motor_count, mavlink.MAV_TYPE_GENERIC), mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode, _COPTER_MODE_ACRO, mavlink.MAV_STATE_ACTIVE, 3)

    def receive(self, msg: Message) -> list[Message]:
        """Handle one decoded message; returns replies."""
        if msg.get_type() == "HEARTBEAT":
            self.peer_seen = True
        scripts_mavlink = self.environment.mavlink
        if msg.get_msgId() in scripts_mavlink.ids:
            packet = bytes(msg.get_msgbuf())
            scripts_mavlink.deliver(msg.get_msgId(), message_struct(packet, wide_sysid=self.config.wide_sysid),
                                    _CHANNEL, self.time_us // 1000)
        if msg.get_type() == "COMMAND_LONG" and msg.target_system in (0, self.config.system_id):
            return [mavlink.MAVLink_command_ack_message(msg.command, mavlink.MAV_RESULT_UNSUPPORTED, 0, 0,
                                                        msg.get_srcSystem(), msg.get_srcComponent())]
        return []

    def encode(self, msg: Message) -> bytes:
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(data)


def _payload_length(msgid: int) -> int | None:
    cls = mavlink.mavlink_map.get(msgid)
    return None if cls is None else cls.unpacker.size


def _decode_payload(msgid: int, payload: bytes) -> Message:
    """The message a script's ``send_chan(chan, msgid, payload)`` puts on the wire.

    As pymavlink's decoder: ``lengths`` are in wire order, ``orders[i]`` is the wire position
    of field ``i``; arrays take ``lengths[wire]`` values of the unpacked tuple.
    """
    cls = mavlink.mavlink_map[msgid]
    values = cls.unpacker.unpack(payload.ljust(cls.unpacker.size, b"\0"))
    fields: list[object] = []
    for wire in cls.orders:
        length = cls.lengths[wire]
        start = sum(cls.lengths[:wire])
        fields.append(values[start] if length == 1 else list(values[start:start + length]))
    return cls(*fields)
