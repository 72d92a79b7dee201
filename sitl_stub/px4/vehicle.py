"""The PX4 personality's vehicle: what PX4 1.15+ does beside a companion in offboard ``direct_actuator``.

Pure: no sockets, no clocks. :mod:`sitl_stub.px4.peer` moves its inputs and outputs over DDS and calls
:meth:`Px4Vehicle.step` once per control period of the scenario (simulated time ``time_s``).

The body
--------
Rotation: the scenario's :class:`mixers.plants.RigidBodyPlant` (its environment, noise, motor lag).
Translation: :class:`mixers.plants.translation.Translation` under the plant's thrust along body -z,
gravity and a linear drag of :data:`sitl_stub.vehicle.DRAG_N_PER_M_S_PER_KG` per kg, a flat ground at ``z = 0``. The
vehicle starts at ``altitude_m``, level, at hover trim, armed, holding that altitude under PX4's own
controllers (``AUTO_LOITER``, as after a take-off flown by the pilot). Effectiveness follows the
scenario's faults. Once it is on the ground and disarmed nothing moves any more (the rotational
plant has no ground contact: its turbulence would turn it on the ground).

Commander, as the companion meets it (docs/px4_dds.md section 5 for the sources)
---------------------------------------------------------------------------------
* Offboard signal: an ``OffboardControlMode`` with some flag set; lost once the newest is older than
  ``COM_OF_LOSS_T`` (:data:`COM_OF_LOSS_T_S`, 1 s).
* ``VehicleCommand`` 176 (``DO_SET_MODE``) with ``param1 = 1, param2 = 6``: OFFBOARD, accepted only
  after the signal has run :data:`OFFBOARD_SIGNAL_BEFORE_SWITCH_S` without a loss (PX4 wants about a
  second of it); TEMPORARILY_REJECTED otherwise. Other modes: UNSUPPORTED.
* 400 (``COMPONENT_ARM_DISARM``): ``param1 = 1`` arms (ACCEPTED, also when armed already); ``0``
  disarms on the ground, or in the air only with PX4's force code 21196 in ``param2`` (else DENIED).
  Anything else: UNSUPPORTED.
* In OFFBOARD PX4 runs no controller: ``ActuatorMotors.control[i]`` (``i < l``) drives motor ``i + 1``,
  normalised thrust ``w^2 = c w_max^2`` (clipped to 1; below 0 or NaN stops the motor, as
  ``FunctionMotors`` maps a non-reversible motor). The newest sample holds until the next (no
  staleness check, as PX4). Before the first one the last output of PX4's own controllers holds.
* Offboard loss in OFFBOARD: failsafe, ``AUTO_LAND`` (the default action without RC): PX4's own
  controllers hold it level and descend at ``MPC_LAND_SPEED``; on the ground it disarms after
  ``COM_DISARM_LAND`` (:data:`COM_DISARM_LAND_S`).
* PX4's own controllers (every mode but OFFBOARD): :class:`mixers.attitude.AttitudeController` (PX4's
  gains, level at the heading the mode began with), PX4's rate controller and allocator
  (:mod:`mixers.feedback.px4_rate`, :mod:`mixers.allocation.px4_mixer`; with ``oracle`` the allocation
  of the true effectiveness instead, the best any allocation could do behind the same loops) on the
  collective thrust of :class:`~sitl_stub.px4.flight.VerticalController`.
* The land detector's false landing of PX4 issue #26839 (releases :data:`LAND_DETECTOR_BUG_RELEASES`):
  in OFFBOARD, while no ``vehicle_thrust_setpoint`` younger than :data:`THRUST_SETPOINT_FRESH_S` says
  the collective thrust is above :data:`LOW_THROTTLE`, and the vehicle climbs or sinks slower than
  ``LNDMC_Z_VEL_MAX`` (0.5 m/s), it counts as landed after :data:`FALSE_LANDING_S` (PX4's three
  detector stages of about a second each) and disarms ``COM_DISARM_LAND`` later: in the air. A
  stand-in for the failure mode, its thresholds simplified; the companion's workaround is to publish
  its collective thrust there.

``pilot_offboard`` plays the pilot at the ground station: once the offboard signal has run
:data:`PILOT_SWITCH_AFTER_S`, it switches to OFFBOARD (once; a pilot who wants out switches out).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mixers.actuation import MotorCommandMap, SquaredSpeeds
from mixers.allocation.oracle import OracleAllocator
from mixers.attitude import AttitudeController, level_attitude, px4_attitude_gains, thrust_axis, yaw_of
from mixers.controller import RateController, make_controller
from mixers.errors import ConfigError
from mixers.feedback import FeedbackRequest, build_feedback
from mixers.geometry import thrust_vector
from mixers.plants import RigidBodyPlant
from mixers.plants.translation import Translation
from mixers.scenario import Scenario
from mixers.virtual_inputs import virtual_inputs

from ..vehicle import DRAG_N_PER_M_S_PER_KG
from .flight import PX4_VERTICAL_DEFAULTS, AltitudePlanner, VerticalController, tilt_cosine

__all__ = [
    "COM_OF_LOSS_T_S",
    "NAV_STATE_AUTO_LAND",
    "NAV_STATE_AUTO_LOITER",
    "NAV_STATE_OFFBOARD",
    "FlightStatistics",
    "Px4Vehicle",
    "Px4VehicleConfig",
]

#: ActuatorMotors.NUM_CONTROLS.
MAX_MOTORS = 12
NAV_STATE_AUTO_LOITER = 4
NAV_STATE_OFFBOARD = 14
NAV_STATE_AUTO_LAND = 18
ARMING_STATE_DISARMED = 1
ARMING_STATE_ARMED = 2
VEHICLE_CMD_DO_SET_MODE = 176
VEHICLE_CMD_COMPONENT_ARM_DISARM = 400
_PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
_FORCE_DISARM = 21196  # PX4's magic param2 that disarms in the air
RESULT_ACCEPTED, RESULT_TEMPORARILY_REJECTED, RESULT_DENIED, RESULT_UNSUPPORTED = 0, 1, 2, 3

#: PX4's default offboard-signal timeout (COM_OF_LOSS_T), s.
COM_OF_LOSS_T_S = 1.0
#: How long the offboard signal must have run before commander switches to OFFBOARD, s.
OFFBOARD_SIGNAL_BEFORE_SWITCH_S = 1.0
#: The pilot waits a little longer than commander needs, as a person at a ground station would.
PILOT_SWITCH_AFTER_S = 1.2
#: COM_DISARM_LAND: disarm this long after landing, s.
COM_DISARM_LAND_S = 2.0
#: Releases with the land detector's false landing in direct_actuator offboard (PX4 #26839, fixed by
#: PR #26854 after 1.16; whether v1.17.0 has the fix is unverified, so it is counted in).
LAND_DETECTOR_BUG_RELEASES = ("1.15", "1.16", "1.17")
FALSE_LANDING_S = 3.0
THRUST_SETPOINT_FRESH_S = 0.5
LOW_THROTTLE = 0.1
LNDMC_Z_VEL_MAX_M_S = 0.5
#: The statistics' "before the fault" window: this long before the first fault, s.
BEFORE_FAULT_WINDOW_S = 2.0


@dataclass(frozen=True, kw_only=True, slots=True)
class Px4VehicleConfig:
    """Settings of the personality's vehicle (the ``sitl-stub --autopilot px4`` options).

    Attributes
    ----------
    release : str
        PX4 release it plays (the land detector's behaviour depends on it).
    altitude_m : float
        Start altitude above the ground (m), hovering.
    oracle : bool
        PX4's own controllers allocate with the true effectiveness.
    pilot_offboard : bool
        The pilot switches to OFFBOARD once the offboard signal has run (module docstring).
    """

    release: str = "1.16"
    altitude_m: float = 10.0
    oracle: bool = False
    pilot_offboard: bool = False


@dataclass(slots=True)
class FlightStatistics:
    """Figures of the flight around the scenario's first fault (none: the whole flight is "before").

    ``rms_*_rad_s``: RMS of the true body-rate norm (the hover's desired rates are zero);
    ``*_altitude_error_m``: distance from the start altitude; tilt of the body z axis from vertical;
    ``rms_last_second_rad_s``: the rate norm's RMS over the last second flown (a vehicle at rest: small).
    """

    first_fault_s: float | None
    before_from_s: float
    recent: deque[float]
    sum_sq_before: float = 0.0
    count_before: int = 0
    sum_sq_after: float = 0.0
    count_after: int = 0
    max_tilt_after_deg: float = 0.0
    max_altitude_error_after_m: float = 0.0
    sum_sq_altitude_after: float = 0.0

    def add(self, t_s: float, rates_rad_s: np.ndarray, tilt_rad: float, altitude_error_m: float) -> None:
        value = float(rates_rad_s @ rates_rad_s)
        self.recent.append(value)
        if self.first_fault_s is None or t_s < self.first_fault_s:
            if t_s >= self.before_from_s:
                self.sum_sq_before += value
                self.count_before += 1
            return
        self.sum_sq_after += value
        self.count_after += 1
        self.max_tilt_after_deg = max(self.max_tilt_after_deg, math.degrees(tilt_rad))
        self.max_altitude_error_after_m = max(self.max_altitude_error_after_m, abs(altitude_error_m))
        self.sum_sq_altitude_after += altitude_error_m * altitude_error_m

    def as_dict(self) -> dict[str, float | None]:
        def rms(total: float, count: int) -> float | None:
            return math.sqrt(total / count) if count else None

        return {"first_fault_s": self.first_fault_s,
                "rms_before_fault_rad_s": rms(self.sum_sq_before, self.count_before),
                "rms_after_fault_rad_s": rms(self.sum_sq_after, self.count_after),
                "max_tilt_after_fault_deg": self.max_tilt_after_deg if self.count_after else None,
                "max_altitude_error_after_fault_m": self.max_altitude_error_after_m if self.count_after else None,
                "rms_altitude_error_after_fault_m": rms(self.sum_sq_altitude_after, self.count_after),
                "rms_last_second_rad_s": rms(sum(self.recent), len(self.recent))}


@dataclass(slots=True)
class _Signal:
    """The offboard signal as commander sees it: the newest heartbeat and when the current run began."""

    last_s: float = -math.inf
    since_s: float = math.inf

    def heard(self, now_s: float) -> None:
        if now_s - self.last_s > COM_OF_LOSS_T_S:
            self.since_s = now_s
        self.last_s = now_s

    def fresh(self, now_s: float) -> bool:
        return now_s - self.last_s <= COM_OF_LOSS_T_S

    def running_for_s(self, now_s: float) -> float:
        return now_s - self.since_s if self.fresh(now_s) else 0.0


@dataclass(slots=True)
class _Events:
    """Times (s, simulated) of what happened, for the summary."""

    offboard_s: list[float] = field(default_factory=list)
    failsafe_s: list[float] = field(default_factory=list)
    disarmed_s: list[float] = field(default_factory=list)
    false_landing_s: list[float] = field(default_factory=list)


class Px4Vehicle:
    """PX4 beside a companion (module docstring).

    Parameters
    ----------
    scenario : Scenario
        A rigid-body scenario: frame (with mass), control rate, environment, faults.
    config : Px4VehicleConfig

    Raises
    ------
    ConfigError
        For a linear-model scenario, a frame without mass or of more than 12 motors, or an altitude that
        is not positive.
    """

    def __init__(self, scenario: Scenario, config: Px4VehicleConfig) -> None:
        if scenario.model != "rigid_body":
            raise ConfigError(f"scenario '{scenario.name}': the PX4 personality flies the rigid body, "
                              f"found model {scenario.model}")
        if not (math.isfinite(config.altitude_m) and config.altitude_m > 0.0):
            raise ConfigError(f"altitude_m: expected a number > 0, found {config.altitude_m!r}")
        frame = scenario.frame
        if frame.motor_count > MAX_MOTORS:
            raise ConfigError(f"vehicle '{scenario.vehicle}': ActuatorMotors carries {MAX_MOTORS} motors, the frame "
                              f"has {frame.motor_count}")
        self.scenario = scenario
        self.config = config
        self.command_map = MotorCommandMap.for_frame(frame)  # ConfigError without mass
        assert frame.mass_kg is not None
        self.mass_kg = float(frame.mass_kg)
        self.motor_count = frame.motor_count
        self.period_s = scenario.period_s
        self.max_thrust_N = float(thrust_vector(frame).sum()) * self.command_map.max_speed_squared
        self.plant = RigidBodyPlant.from_scenario(scenario)
        self.translation = Translation(self.mass_kg, drag_N_per_m_s=DRAG_N_PER_M_S_PER_KG * self.mass_kg,
                                       position_m=np.array([0.0, 0.0, -config.altitude_m]), ground_z_m=0.0)
        self.z_start_m = -config.altitude_m
        self._schedule = scenario.fault_schedule()
        self.effectiveness = self._schedule.initial.copy()
        self._step_index = 0
        self.armed = True
        self.nav_state = NAV_STATE_AUTO_LOITER
        self.failsafe = False
        self.landed = False
        self._landed_s: float | None = None
        self._signal = _Signal()
        self._thrust_setpoint = (-math.inf, 0.0)  # (arrival s, collective thrust 0..1)
        self._low_throttle_s = 0.0
        self._bug = config.release in LAND_DETECTOR_BUG_RELEASES
        self._pilot_done = not config.pilot_offboard
        self.events = _Events()
        self.out_of_range_controls = 0
        # Commands in force: absolute squared rotor speeds; hover trim until a controller decides.
        self._u = self.command_map.hover_speed_squared.copy()
        self._offboard_u: np.ndarray | None = None
        self._own = self._own_controller(scenario)
        self._attitude = AttitudeController(px4_attitude_gains())
        self._vertical = VerticalController(self.mass_kg, self.max_thrust_N, self.period_s)
        self._hold_q = level_attitude(0.0)
        self._hold_z_m = self.z_start_m
        faults = [f.time_s for f in scenario.faults]
        first_fault = min(faults) if faults else None
        self.statistics = FlightStatistics(
            first_fault_s=first_fault,
            before_from_s=0.0 if first_fault is None else max(0.0, first_fault - BEFORE_FAULT_WINDOW_S),
            recent=deque(maxlen=max(1, round(scenario.rate_hz))))

    def _own_controller(self, scenario: Scenario) -> RateController:
        """PX4's rate controller and allocator (oracle: the true effectiveness's) on moments and thrust."""
        design = scenario.design()
        inputs = virtual_inputs(design, scenario.frame, "moments_and_thrust")
        u_min, u_max = self.command_map.limits(inputs.speeds)
        feedback = build_feedback("px4_rate", FeedbackRequest(design=design, frame=scenario.frame))
        return make_controller(design, inputs, allocator="oracle" if self.config.oracle else "px4", feedback=feedback,
                               frame=scenario.frame, u_min=u_min, u_max=u_max)

    # ------------------------------------------------------------------ state

    @property
    def time_s(self) -> float:
        """Simulated time of the current state (s)."""
        return self._step_index * self.period_s

    @property
    def offboard(self) -> bool:
        return self.nav_state == NAV_STATE_OFFBOARD

    @property
    def companion_flies(self) -> bool:
        """The companion's ActuatorMotors drive the motors (armed, OFFBOARD)."""
        return self.armed and self.offboard

    @property
    def attitude_quaternion(self) -> np.ndarray:
        return self.plant.attitude_quaternion

    @property
    def measured_rates(self) -> tuple[float, float, float]:
        """The gyro as PX4's estimator hands it on (rad/s): the plant's measured rates."""
        return self.plant.measured_rates

    @property
    def position_m(self) -> np.ndarray:
        return self.translation.position_m

    @property
    def velocity_m_s(self) -> np.ndarray:
        return self.translation.velocity_m_s

    @property
    def acceleration_m_s2(self) -> np.ndarray:
        return self.translation.acceleration_m_s2

    @property
    def frozen(self) -> bool:
        """On the ground and disarmed: the flight is over."""
        return self.landed and not self.armed

    # ------------------------------------------------------------------ inputs

    def heartbeat(self, any_flag: bool) -> None:
        """An OffboardControlMode arrived now; it counts as signal if any of its flags is set."""
        if any_flag:
            self._signal.heard(self.time_s)

    def thrust_setpoint(self, xyz: Sequence[float]) -> None:
        """A vehicle_thrust_setpoint arrived now (normalised FRD; a hover is ``[0, 0, -T]``)."""
        value = -float(xyz[2])
        self._thrust_setpoint = (self.time_s, value if math.isfinite(value) else 0.0)

    def motors(self, control: Sequence[float]) -> None:
        """An ActuatorMotors arrived: applied from the next step while the companion flies (else ignored,
        as PX4's output drivers then listen to its own allocator)."""
        if not self.companion_flies:
            return
        values = np.asarray(control[:self.motor_count], dtype=float)
        bad = ~((values >= 0.0) & (values <= 1.0))  # NaN fails both
        self.out_of_range_controls += int(np.count_nonzero(bad & ~np.isnan(values)))
        self._offboard_u = np.where(values > 0.0, np.minimum(values, 1.0), 0.0) * self.command_map.max_speed_squared

    def command(self, command: int, param1: float, param2: float) -> int:
        """A VehicleCommand; returns the ack result (module docstring)."""
        if command == VEHICLE_CMD_DO_SET_MODE:
            if param1 != 1 or param2 != _PX4_CUSTOM_MAIN_MODE_OFFBOARD:
                return RESULT_UNSUPPORTED
            if self._signal.running_for_s(self.time_s) < OFFBOARD_SIGNAL_BEFORE_SWITCH_S:
                return RESULT_TEMPORARILY_REJECTED
            if not self.offboard:
                self.nav_state = NAV_STATE_OFFBOARD
                self.failsafe = False
                self._offboard_u = None
                self._low_throttle_s = 0.0
                self.events.offboard_s.append(self.time_s)
            return RESULT_ACCEPTED
        if command == VEHICLE_CMD_COMPONENT_ARM_DISARM:
            if param1 == 1:
                self.armed = True
                return RESULT_ACCEPTED
            if param1 == 0 and (self.landed or param2 == _FORCE_DISARM):
                self._disarm()
                return RESULT_ACCEPTED
            return RESULT_DENIED
        return RESULT_UNSUPPORTED

    def _disarm(self) -> None:
        if self.armed:
            self.armed = False
            self.events.disarmed_s.append(self.time_s)

    # ------------------------------------------------------------------ stepping

    def step(self) -> list[str]:
        """Advance one control period; returns what commander announced (text)."""
        t_s = self.time_s
        said: list[str] = []
        self.effectiveness = self._schedule.effectiveness_at(t_s)
        self._commander(t_s, said)
        if self.frozen:
            self._step_index += 1
            return said
        if not self.armed:
            u = np.zeros(self.motor_count)
        elif self.offboard:
            u = self._u if self._offboard_u is None else self._offboard_u
        else:
            u = self._own_command()
        self._u = u
        self.plant.step(u, self.effectiveness, SquaredSpeeds.ABSOLUTE)
        q = self.plant.attitude_quaternion
        self.translation.step(self.period_s, self.plant.thrust_N, thrust_axis(q))
        self._step_index += 1
        self.statistics.add(self.time_s, self.plant.true_rates_rad_s, self.plant.tilt_rad,
                            float(self.translation.position_m[2] - self.z_start_m))
        return said

    def _commander(self, t_s: float, said: list[str]) -> None:
        if not self._pilot_done and self._signal.running_for_s(t_s) >= PILOT_SWITCH_AFTER_S:
            self._pilot_done = True
            result = self.command(VEHICLE_CMD_DO_SET_MODE, 1.0, float(_PX4_CUSTOM_MAIN_MODE_OFFBOARD))
            said.append(f"pilot: offboard requested, result {result}")
        if self.offboard and not self._signal.fresh(t_s):
            self._enter_own_mode(NAV_STATE_AUTO_LAND)
            self.failsafe = True
            self.events.failsafe_s.append(t_s)
            said.append(f"failsafe: offboard signal lost for {t_s - self._signal.last_s:.2f} s, landing")
        if self.offboard and self._bug and self.armed:
            self._false_landing(t_s, said)
        on_ground = self.translation.on_ground and self.armed and self.nav_state == NAV_STATE_AUTO_LAND
        if on_ground and not self.landed:
            self.landed = True
            self._landed_s = t_s
            said.append("landed")
        if self.landed and self.armed and self._landed_s is not None and t_s - self._landed_s >= COM_DISARM_LAND_S:
            self._disarm()
            said.append("disarmed after landing")

    def _false_landing(self, t_s: float, said: list[str]) -> None:
        arrived_s, thrust = self._thrust_setpoint
        low = t_s - arrived_s > THRUST_SETPOINT_FRESH_S or thrust < LOW_THROTTLE
        still = abs(float(self.translation.velocity_m_s[2])) < LNDMC_Z_VEL_MAX_M_S
        self._low_throttle_s = self._low_throttle_s + self.period_s if low and still else 0.0
        if self._low_throttle_s >= FALSE_LANDING_S and not self.landed:
            self.landed = True
            self._landed_s = t_s
            self.events.false_landing_s.append(t_s)
            said.append("land detector: landed (no vehicle_thrust_setpoint in direct_actuator, PX4 #26839)")

    def _enter_own_mode(self, nav_state: int) -> None:
        """PX4's controllers take over: level at the current heading, hold the current altitude."""
        self.nav_state = nav_state
        self._own.reset()
        self._vertical.reset()
        self._hold_q = level_attitude(yaw_of(self.plant.attitude_quaternion))
        self._hold_z_m = float(self.translation.position_m[2])

    def _own_command(self) -> np.ndarray:
        q = self.plant.attitude_quaternion
        if self.nav_state == NAV_STATE_AUTO_LAND:
            vz_setpoint = PX4_VERTICAL_DEFAULTS["MPC_LAND_SPEED"]  # down
        else:
            vz_setpoint = self._vertical.climb_rate_m_s(float(self.translation.position_m[2]), self._hold_z_m)
        thrust_N = self._vertical.thrust_N(float(self.translation.velocity_m_s[2]), vz_setpoint, tilt_cosine(q))
        rates = self._attitude.rate_setpoint(q, self._hold_q)
        allocator = self._own.allocator
        if isinstance(allocator, OracleAllocator):
            allocator.set_effectiveness(self.effectiveness)
        output = self._own.step(self.plant.rates_rad_s, rates, thrust_N=thrust_N)
        u = output.u.copy()
        self._own.settle()
        return u

    # ------------------------------------------------------------------ the user's planner

    def planner(self, period_s: float) -> AltitudePlanner:
        """A planner run every ``period_s``, holding the start altitude level at heading 0 with its own
        vertical loop."""
        return AltitudePlanner(VerticalController(self.mass_kg, self.max_thrust_N, period_s), self.z_start_m)
