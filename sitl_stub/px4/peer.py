"""The PX4 personality on DDS: what a companion sees of PX4 1.15+ through the Micro XRCE-DDS Agent.

:class:`Px4Peer` flies a :class:`~sitl_stub.px4.vehicle.Px4Vehicle` in real time (or ``speedup``
times faster) and speaks for it with PX4's topic names, types and QoS for one release, knowing only
that release's message definitions (:mod:`ddsio.px4_msgs`); the companion has to discover the names.

Published (BEST_EFFORT, TRANSIENT_LOCAL, as the agent offers ``fmu/out``), each decimated from the
control rate of the scenario: ``vehicle_odometry`` (100 Hz: NED position, velocity, attitude, the
gyro as ``angular_velocity``), ``vehicle_attitude`` (50 Hz), ``vehicle_status[_vN]`` (5 Hz, and at
once on a change), ``vehicle_local_position[_vN]`` (50 Hz) and, when asked,
``vehicle_angular_velocity`` (PX4 exports it only from a custom build); ``vehicle_command_ack[_vN]``
answers every command. Times are µs: the host's wall clock when the personality started, plus the
simulated time (what PX4's time sync gives the agent's host, docs/px4_dds.md section 5).

Subscribed (BEST_EFFORT, VOLATILE): ``actuator_motors``, ``offboard_control_mode``,
``vehicle_command``, ``vehicle_thrust_setpoint``; what commander does with them is
:mod:`sitl_stub.px4.vehicle`'s.

With ``planner_hz`` the personality also runs the user's planner (:class:`~sitl_stub.px4.flight.AltitudePlanner`,
for the demo and the tests): it publishes ``VehicleAttitudeSetpoint`` on the companion's setpoint topic
``rt/[<ns>/]companion/attitude_setpoint``, as a ROS 2 node would.

Command line (``sitl-stub --autopilot px4``, or ``python -m sitl_stub.px4`` with the scenario
``px4_hover_fault`` by default; :mod:`sitl_stub.px4.cli`): prints ``ready {json}`` once its endpoints
exist and ``summary {json}`` (counts, what was answered, events, flight figures) when it stops.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from ddsio import DdsLink
from ddsio.errors import DdsConfigError, DdsPeerLostError
from ddsio.px4_msgs import ActuatorMotors, OffboardControlMode, VehicleCommand
from ddsio.qos import PX4_READER, PX4_WRITER
from mixers.attitude import yaw_of

from .flight import tilt_cosine
from .vehicle import Px4Vehicle

__all__ = ["DEFAULT_RATES_HZ", "SETPOINT_TOPIC", "PeerConfig", "Px4Peer"]

#: Default rate per fmu/out topic (Hz): PX4's dds_topics.yaml rate limits where it sets one
#: (odometry 100, attitude 50); status 5, local position 50; angular velocity off (not exported).
DEFAULT_RATES_HZ: Mapping[str, float] = MappingProxyType({
    "vehicle_odometry": 100.0, "vehicle_attitude": 50.0, "vehicle_status": 5.0, "vehicle_local_position": 50.0,
    "vehicle_angular_velocity": 0.0})
#: The companion's setpoint topic after ``rt/`` and the namespace (companion.outputs.px4_dds).
SETPOINT_TOPIC = "companion/attitude_setpoint"
_RATES_TOPICS = ("vehicle_odometry", "vehicle_angular_velocity")
#: With ``lockstep``, the longest wait for an answer (wall s); then the vehicle steps on without it.
LOCKSTEP_TIMEOUT_S = 0.1


@dataclass(frozen=True, slots=True)
class PeerConfig:
    """What the personality speaks and how often.

    Attributes
    ----------
    release : str
        PX4 release whose message definitions it uses.
    domain_id : int
        DDS domain (PX4's ``UXRCE_DDS_DOM_ID``).
    namespace : str
        Topic namespace (PX4's ``uxrce_dds_client -n``), "" for none.
    rates_hz : dict
        Publication rate per ``fmu/out`` base topic (Hz; at most the control rate); 0 leaves it out
        (default :data:`DEFAULT_RATES_HZ`).
    speedup : float
        Simulated seconds per wall second (at most, with ``lockstep``).
    planner_hz : float
        Rate of the stand-in planner's setpoints (0: no planner).
    lockstep : bool
        While the companion flies, wait (at most :data:`LOCKSTEP_TIMEOUT_S`) for the ActuatorMotors that
        answers each rate sample before the next step: the loop's timing of a machine with time to spare
        whatever the load (PX4 itself never waits).
    """

    release: str
    domain_id: int
    namespace: str = ""
    rates_hz: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    speedup: float = 1.0
    planner_hz: float = 0.0
    lockstep: bool = False

    def check(self, control_rate_hz: float) -> None:
        """Raise :class:`DdsConfigError` naming the first rate that does not fit ``control_rate_hz``."""
        for base, rate_hz in self.rates_hz.items():
            if base not in DEFAULT_RATES_HZ:
                raise DdsConfigError(f"rates_hz key {base!r}: choose from {', '.join(DEFAULT_RATES_HZ)}")
            if not (isinstance(rate_hz, int | float) and 0 <= rate_hz <= control_rate_hz):
                raise DdsConfigError(f"rates_hz[{base!r}] = {rate_hz!r}: use a number in 0..{control_rate_hz:g} Hz "
                                     f"(the scenario's rate: the vehicle changes once per control period)")
        if not 0 <= self.planner_hz <= control_rate_hz:
            raise DdsConfigError(f"planner_hz = {self.planner_hz!r}: use a number in 0..{control_rate_hz:g} Hz")
        if not 0.0 < self.speedup <= 100.0:
            raise DdsConfigError(f"speedup = {self.speedup!r}: use a number in (0, 100]")


def _write(writer: Any, sample: Any) -> None:
    """Publish whether or not anyone listens, as PX4's client does (a companion gone is not PX4's error)."""
    try:
        writer.write(sample)
    except DdsPeerLostError:
        pass


def _decimation(rate_hz: float, wanted_hz: float) -> int:
    return max(1, round(rate_hz / wanted_hz))


class Px4Peer:
    """PX4's DDS face around ``vehicle``, on an open :class:`~ddsio.DdsLink` (module docstring).

    Attributes
    ----------
    counts : Counter
        Samples received per ``fmu/in`` topic and published per ``fmu/out`` one.
    events : list of (float, float, str)
        What commander said: wall time (s since the epoch), simulated time (s), text.
    """

    def __init__(self, link: DdsLink, config: PeerConfig, vehicle: Px4Vehicle) -> None:
        rate_hz = vehicle.scenario.rate_hz
        config.check(rate_hz)
        self._link = link
        self._config = config
        self.vehicle = vehicle
        self.boot_us = time.time_ns() // 1000
        self.counts: Counter[str] = Counter()
        self.events: list[tuple[float, float, str]] = []
        self.last_motors: ActuatorMotors | None = None
        self._writers = {base: link.writer(base, qos=PX4_WRITER) for base, hz in config.rates_hz.items() if hz > 0}
        self._every = {base: _decimation(rate_hz, config.rates_hz[base]) for base in self._writers}
        self._ack = link.writer("vehicle_command_ack", qos=PX4_WRITER)
        self._readers = [
            link.reader("actuator_motors", qos=PX4_READER, on_sample=self._on_motors),
            link.reader("offboard_control_mode", qos=PX4_READER, on_sample=self._on_heartbeat),
            link.reader("vehicle_command", qos=PX4_READER, on_sample=self._on_command),
            link.reader("vehicle_thrust_setpoint", qos=PX4_READER, on_sample=self._on_thrust_setpoint),
        ]
        self._planner = None
        if config.planner_hz > 0:
            prefix = f"rt/{link.namespace}/" if link.namespace else "rt/"
            self._setpoints = link.writer("vehicle_attitude_setpoint", topic=prefix + SETPOINT_TOPIC, qos=PX4_WRITER)
            self._planner_every = _decimation(rate_hz, config.planner_hz)
            self._planner = vehicle.planner(self._planner_every * vehicle.period_s)
        # What the companion answered: rate samples published while it flies, and their answers.
        self._published: dict[str, set[int]] = {base: set() for base in _RATES_TOPICS if base in self._writers}
        self._answered: set[int] = set()
        self.heartbeats = 0
        self.heartbeats_only_direct_actuator = 0
        self._heartbeat_first_s = self._heartbeat_last_s = math.nan  # wall arrival times
        self.commands: Counter[tuple[int, int, int]] = Counter()  # (source system, source component, command)
        self.nan_controls = 0
        self._status_key: tuple[int, int, bool] | None = None
        self._awaiting: int | None = None  # lockstep: the stamp of the sample whose answer the next step waits for
        self._answer = asyncio.Event()
        self.lockstep_timeouts = 0

    def topics(self) -> dict[str, str]:
        """DDS topic name per base topic, as published and subscribed."""
        names = {base: writer.topic for base, writer in self._writers.items()}
        names["vehicle_command_ack"] = self._ack.topic
        names.update({reader.base: reader.topic for reader in self._readers})
        if self._planner is not None:
            names["setpoints"] = self._setpoints.topic
        return names

    def stamp_us(self) -> int:
        """The vehicle's present as PX4 stamps it for the agent's host (µs)."""
        return self.boot_us + round(self.vehicle.time_s * 1e6)

    # ------------------------------------------------------------------ the clock

    async def run(self, stop: asyncio.Event, duration_s: float | None = None) -> None:
        """Step the vehicle at its control rate (times ``speedup``) until ``stop`` is set or ``duration_s``
        simulated seconds have passed; publish what is due after each step. A loop that falls more than a
        period behind restarts its schedule rather than bursting (simulated time then runs slower)."""
        vehicle = self.vehicle
        period_wall_s = vehicle.period_s / self._config.speedup
        next_s = time.monotonic()
        while not stop.is_set() and (duration_s is None or vehicle.time_s < duration_s):
            for text in vehicle.step():
                self.events.append((time.time(), vehicle.time_s, text))
            self._publish()
            if self._awaiting is not None:
                await self._wait_for_answer(stop)
            next_s += period_wall_s
            now = time.monotonic()
            if now - next_s > period_wall_s:
                next_s = now
            try:
                await asyncio.wait_for(stop.wait(), max(0.0, next_s - now))
            except TimeoutError:
                pass

    async def _wait_for_answer(self, stop: asyncio.Event) -> None:
        waits = [asyncio.ensure_future(self._answer.wait()), asyncio.ensure_future(stop.wait())]
        done, pending = await asyncio.wait(waits, timeout=LOCKSTEP_TIMEOUT_S, return_when=asyncio.FIRST_COMPLETED)
        for task in pending:
            task.cancel()
        if not done:
            self.lockstep_timeouts += 1
        self._awaiting = None

    def _publish(self) -> None:
        vehicle = self.vehicle
        step = round(vehicle.time_s / vehicle.period_s)
        stamp = self.stamp_us()
        status_key = (vehicle.nav_state, vehicle.armed, vehicle.failsafe)
        for base, writer in self._writers.items():
            changed = base == "vehicle_status" and status_key != self._status_key
            if step % self._every[base] and not changed:
                continue
            _write(writer, self._sample(base, stamp))
            self.counts[base] += 1
            if base in self._published and vehicle.companion_flies:
                self._published[base].add(stamp)
                if self._config.lockstep:
                    self._awaiting = stamp
                    self._answer.clear()
        self._status_key = status_key
        if self._planner is not None and step % self._planner_every == 0 and not vehicle.frozen:
            q_d, thrust = self._planner.setpoint(float(vehicle.position_m[2]), float(vehicle.velocity_m_s[2]),
                                                 tilt_cosine(vehicle.attitude_quaternion))
            cls: Any = self._link.types["vehicle_attitude_setpoint"][0]
            _write(self._setpoints, cls(timestamp=stamp, q_d=q_d.tolist(), thrust_body=[0.0, 0.0, -thrust]))
            self.counts["setpoints"] += 1

    def _sample(self, base: str, stamp: int) -> Any:
        cls: Any = self._link.types[base][0]  # the release's layout; the fields used here are in all
        vehicle = self.vehicle
        q = vehicle.attitude_quaternion.tolist()
        if base == "vehicle_status":
            return cls(timestamp=stamp, arming_state=2 if vehicle.armed else 1, nav_state=vehicle.nav_state,
                       nav_state_user_intention=vehicle.nav_state, failsafe=vehicle.failsafe,
                       armed_time=self.boot_us if vehicle.armed else 0, nav_state_timestamp=stamp)
        if base == "vehicle_odometry":
            return cls(timestamp=stamp, timestamp_sample=stamp, pose_frame=cls.POSE_FRAME_NED,
                       position=vehicle.position_m.tolist(), q=q, velocity_frame=cls.VELOCITY_FRAME_NED,
                       velocity=vehicle.velocity_m_s.tolist(), angular_velocity=list(vehicle.measured_rates))
        if base == "vehicle_attitude":
            return cls(timestamp=stamp, timestamp_sample=stamp, q=q)
        if base == "vehicle_angular_velocity":
            return cls(timestamp=stamp, timestamp_sample=stamp, xyz=list(vehicle.measured_rates))
        x, y, z = vehicle.position_m.tolist()
        vx, vy, vz = vehicle.velocity_m_s.tolist()
        ax, ay, az = vehicle.acceleration_m_s2.tolist()
        return cls(timestamp=stamp, timestamp_sample=stamp, xy_valid=True, z_valid=True, v_xy_valid=True,
                   v_z_valid=True, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz, ax=ax, ay=ay, az=az,
                   heading=yaw_of(vehicle.attitude_quaternion), heading_good_for_control=True, dist_bottom=-z,
                   dist_bottom_valid=True)

    # ------------------------------------------------------------------ fmu/in, inside the event loop

    def _on_motors(self, sample: ActuatorMotors) -> None:
        self.last_motors = sample
        self._answered.add(sample.timestamp_sample)
        if sample.timestamp_sample == self._awaiting:
            self._answer.set()
        self.nan_controls += sum(1 for c in sample.control[:self.vehicle.motor_count] if math.isnan(c))
        self.vehicle.motors(sample.control)

    def _on_heartbeat(self, sample: OffboardControlMode) -> None:
        flags = (sample.position, sample.velocity, sample.acceleration, sample.attitude, sample.body_rate,
                 sample.thrust_and_torque, sample.direct_actuator)
        self.heartbeats += 1
        self.heartbeats_only_direct_actuator += flags == (False,) * 6 + (True,)
        self._heartbeat_last_s = time.time()
        if self.heartbeats == 1:
            self._heartbeat_first_s = self._heartbeat_last_s
        self.vehicle.heartbeat(any(flags))

    def _on_thrust_setpoint(self, sample: Any) -> None:
        self.vehicle.thrust_setpoint(sample.xyz)

    def _on_command(self, command: VehicleCommand) -> None:
        self.commands[(command.source_system, command.source_component, command.command)] += 1
        result = self.vehicle.command(command.command, command.param1, command.param2)
        cls: Any = self._link.types["vehicle_command_ack"][0]
        _write(self._ack, cls(timestamp=self.stamp_us(), command=command.command, result=result,
                              target_system=command.source_system, target_component=command.source_component,
                              from_external=False))

    # ------------------------------------------------------------------ report

    def summary(self) -> dict[str, Any]:
        """Counts, state, what the companion answered, events and flight figures (JSON values)."""
        vehicle = self.vehicle
        motors = None if self.last_motors is None else [None if math.isnan(c) else c for c in self.last_motors.control]
        counts = {**{reader.base: reader.received for reader in self._readers}, **self.counts,
                  "vehicle_command_ack": self._ack.sent}
        answered = {base: {"published": len(stamps), "answered": len(stamps & self._answered),
                           "share": len(stamps & self._answered) / len(stamps) if stamps else None}
                    for base, stamps in self._published.items()}
        first, last = self._heartbeat_first_s, self._heartbeat_last_s
        heartbeat_rate = (self.heartbeats - 1) / (last - first) if self.heartbeats > 1 and last > first else None
        return {
            "release": self._link.release, "counts": counts, "time_s": vehicle.time_s, "armed": vehicle.armed,
            "offboard": vehicle.offboard, "nav_state": vehicle.nav_state, "failsafe": vehicle.failsafe,
            "last_motors": motors, "answered": answered,
            "heartbeat": {"count": self.heartbeats, "only_direct_actuator": self.heartbeats_only_direct_actuator,
                          "rate_hz": heartbeat_rate, "first_unix_s": first if self.heartbeats else None,
                          "last_unix_s": last if self.heartbeats else None},
            "vehicle_commands": [{"source_system": s, "source_component": c, "command": cmd, "count": n}
                                 for (s, c, cmd), n in sorted(self.commands.items())],
            "out_of_range_controls": vehicle.out_of_range_controls, "nan_controls": self.nan_controls,
            "lockstep_timeouts": self.lockstep_timeouts,
            "events": [{"unix_s": wall, "time_s": sim, "text": text} for wall, sim, text in self.events],
            "flight": vehicle.statistics.as_dict(), "position_m": vehicle.position_m.tolist(),
            "offboard_at_s": vehicle.events.offboard_s, "failsafe_at_s": vehicle.events.failsafe_s,
            "false_landing_at_s": vehicle.events.false_landing_s, "disarmed_at_s": vehicle.events.disarmed_s,
        }

