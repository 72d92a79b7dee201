"""``ardupilot-lua``: adapted factor tables for ArduPilot's scripted matrix (FRAME_CLASS 17).

The Lua script shipped with the package (``companion bridge ardupilot``) sends one
AAC_SAMP per tick and loads the AAC_MIX tables it accepts (protocol: both are
DEBUG_FLOAT_ARRAY #350, see docs/ardupilot_bridge.md). ArduPilot's own 400 Hz rate
controller produces the virtual command ``v = [roll, pitch, yaw, throttle]``; this
output only learns how the motors respond to it:

- per AAC_SAMP ``k``: ``x = [p, q, r, a_z]`` (gyro rad/s, body-z specific force
  m/s^2, NaN where the script has none) and ``v(k)`` (clipped to the command box);
  one step of law (10) in the prediction-error form of
  :mod:`mixers.factor_adaptation` from ``x(k-1), v(k-1), x(k)``, with the table
  the script reported flying during that interval (its data[7] sequence number:
  0 = nominal, else one this output sent; data[13] the residual of its slew);
  no learning across a gap, while the script ramps back to nominal (state 2),
  slews or flies a table this output does not know;
- every :data:`TABLE_EVERY_SAMPLES`-th sample: AAC_MIX with ``F_nominal + theta_hat``, the
  estimate through a low-pass of :data:`TABLE_TIME_CONSTANT_S` (gyro noise, see
  :class:`~mixers.factor_adaptation.FactorTableAdapter`), inside the script's acceptance box,
  moved from the table the script flies by
  at most :data:`MAX_FACTOR_STEP` per factor, ``time_usec`` = the sample's, the
  next sequence number (1..65535, wrapping to 1).

With ``adaptation.enabled: false`` the output learns and sends nothing: the
script keeps the nominal table (the demo's "nominal" run).
"""

from __future__ import annotations

import math
from collections import OrderedDict, deque
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mixers.actuation import MotorCommandMap, SquaredSpeeds
from mixers.ardupilot import nominal_factor_table
from mixers.design import ETA0_MAX_FRACTION, Design
from mixers.errors import ConfigError
from mixers.estimation import effectiveness_from_allocation
from mixers.factor_adaptation import (
    FACTOR_MAX,
    FACTOR_MIN,
    FactorTableAdapter,
    NormalisedPlant,
    normalised_plant,
    slew_limited,
)
from mixers.safe_adaptation import default_theta_radius
from mixers.scenario import Scenario

from .base import EstimateJob, MavlinkOutput, TrajectoryRecorder, float32_bits

if TYPE_CHECKING:
    from ..config import ServiceConfig

SAMPLE_NAME = "AAC_SAMP"
#: AAC_SAMP rate: one per tick of the shipped script (its TICK_MS = 10).
BRIDGE_SAMPLE_RATE_HZ = 100.0
TABLE_NAME = "AAC_MIX"
#: One table per this many samples: 25 Hz at the script's 100 Hz tick (counted in samples, so
#: that replay sends the same tables).
TABLE_EVERY_SAMPLES = 4
#: Largest change of one factor from one table to the next: below what the script slews in one
#: tick (SLEW_PER_S 2.5 /s at 100 Hz = 0.025), so the script flies the table sent from the tick it
#: accepts it (its data[13] residual is then 0).
MAX_FACTOR_STEP = 0.02
#: Time constant (s) of the low-pass between the estimate and the tables sent
#: (:class:`~mixers.factor_adaptation.FactorTableAdapter`, "Gyro noise"): the estimate follows each
#: gyro-noise sample, and a table sent from it fed that to the motors at 25 Hz. Measured with the
#: stub's ArduPilot personality (in process, docs/ardupilot_lua_output.md): on quad_x at 2 deg/s of
#: white gyro noise the RMS before the fault went from 1.03-1.14 times nominal's (seeds 0-6) to
#: 0.98-1.00 (seeds 4, 5); noise-free the gap closed went 0.882 -> 0.878 (hex_x), 0.857 -> 0.852 (quad_x)
#: (0.2 s: 0.869, 0.842).
TABLE_TIME_CONSTANT_S = 0.1
#: Most motors: the script's MAX_MOTORS (ArduPilot's AP_MOTORS_MAX_NUM_MOTORS = 12); one AAC_MIX
#: would carry 14 (1 + 4 l <= 58 floats).
MAX_MOTORS = 12
_DATA_FLOATS = 58
_SEQUENCE_MODULUS = 65536
_STATE_NOMINAL, _STATE_ADAPTED, _STATE_RAMPING = 0, 1, 2
#: Refusals are reported at most once per this many samples (1 s at 100 Hz).
_REFUSAL_REPORT_SAMPLES = 100
_KEPT_TABLES = 64  # tables the script may still report flying
_DEBUG_FLOAT_ARRAY = mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY


def table_payload(table: np.ndarray) -> list[float]:
    """AAC_MIX ``data``: ``[l, roll_1..l, pitch_1..l, yaw_1..l, throttle_1..l, 0...]`` (58 floats)."""
    l = table.shape[0]
    data = [float(l), *map(float, table.T.ravel())]
    return data + [0.0] * (_DATA_FLOATS - len(data))


def table_from_payload(data: list[float]) -> np.ndarray:
    """The l x 4 factor table an AAC_MIX ``data`` carries (inverse of :func:`table_payload`)."""
    l = int(data[0])
    return np.asarray(data[1:1 + 4 * l], dtype=float).reshape(4, l).T


class ArdupilotLua(MavlinkOutput):
    """The ArduPilot Lua-bridge output (see the module docstring).

    Parameters
    ----------
    plant : NormalisedPlant
        Frame, nominal table and sample period in ArduPilot's normalised units.
    adapter : FactorTableAdapter or None
        None: adaptation disabled, nothing is sent.
    command_map : MotorCommandMap
        Only to record motor outputs as squared speeds about hover (--trajectory).
    eta0_max : float
        Bound (19) of the normalised design.
    """

    name: ClassVar[str] = "ardupilot-lua"
    fallback_allocation = "nominal factor table"
    sample_message_id = _DEBUG_FLOAT_ARRAY

    def __init__(self, *, plant: NormalisedPlant, adapter: FactorTableAdapter | None,
                 command_map: MotorCommandMap, eta0_max: float) -> None:
        self.plant = plant
        self.adapter = adapter
        self.command_map = command_map
        self.motor_count = plant.F_nominal.shape[0]
        self.eta0 = 0.0 if adapter is None else adapter.eta0
        self.eta0_max = eta0_max
        self.checkpoint_M = plant.M_n
        self.speeds = SquaredSpeeds.ABOUT_HOVER  # the recorded u: the flown table's commands about hover
        self.recorder: TrajectoryRecorder | None = None
        self.last_error_norm_rad_s = 0.0
        self.saturated = False
        self.adapted = False
        self.tables_sent = 0
        self.samples_not_learnt = 0  # flown table unknown or ramping, v not finite
        self._F_nominal32 = plant.F_nominal.astype(np.float32).astype(float)
        self._sent: OrderedDict[int, np.ndarray] = OrderedDict()
        self._sequence = 0
        self._samples = 0
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None = None
        self.events: deque[tuple[int, str]] = deque(maxlen=64)  # the loop replaces it with its own
        self._script_state: int | None = None
        self._refused_reported = 0.0
        self._refusal_reported_at = -_REFUSAL_REPORT_SAMPLES
        self._reported_samples = 0
        self._fixed = False  # the loop's monitor froze adaptation: the nominal table is sent
        self.applied_u = np.zeros(self.motor_count)
        self.safe_radius = default_theta_radius(plant.M_n)

    # --- samples --------------------------------------------------------------------------

    def read_sample(self, msg: mavlink.MAVLink_message) -> tuple[float, float, float, float] | None:
        if msg.get_msgId() != _DEBUG_FLOAT_ARRAY or msg.name != SAMPLE_NAME or msg.array_id != self.motor_count:
            return None
        data = msg.data
        return msg.time_usec * 1e-6, data[0], data[1], data[2]

    def respond(self, msg: mavlink.MAVLink_message, *, t_s: float, x: np.ndarray, r: np.ndarray,
                reference_t_s: float, target: tuple[int, int], adapt: bool = True) -> list[mavlink.MAVLink_message]:
        self.adapted = False
        data = msg.data
        self._report_script(int(data[7]), int(data[8]), data[14])
        x_now = np.array([x[0], x[1], x[2], data[9]])
        v_now = np.clip(np.asarray(data[3:7], dtype=float), FACTOR_MIN, FACTOR_MAX)
        desired = np.asarray(data[10:13], dtype=float)
        e_now = np.where(np.isfinite(desired), x - desired, 0.0)
        self.last_error_norm_rad_s = float(np.sqrt(e_now @ e_now))
        flown = self._flown_table(int(data[7]), int(data[8]), data[13])
        if not np.all(np.isfinite(v_now)):
            self._prev = None
            self.samples_not_learnt += 1
            return []
        shown = self._F_nominal32 if flown is None else flown
        self.applied_u = self.command_map.from_normalised(shown @ v_now)
        if self.recorder is not None:
            self.recorder.record(reference_t_s, x=x, x_r=desired, r=desired, u=self.applied_u,
                                 theta_hat=self.theta_hat)
        if self.adapter is None:
            return []
        if not adapt or self._fixed:
            self._prev = None  # nothing is learnt across this sample
        self._learn(x_now, v_now, e_now, flown)
        self._samples += 1
        if self._samples % TABLE_EVERY_SAMPLES:
            return []
        target_table = self._F_nominal32 if self._fixed else self.adapter.table()
        table = slew_limited(shown, target_table, MAX_FACTOR_STEP)
        return [self._table_message(msg.time_usec, table, target)]

    def _report_script(self, sequence: int, state: int, refused: float) -> None:
        """What the script says, as STATUSTEXT/log events: first answer, state changes, refusals."""
        previous, self._script_state = self._script_state, state
        self._reported_samples += 1
        if previous is None:
            in_force = "nominal table" if sequence == 0 else f"table {sequence}"
            self.events.append((mavlink.MAV_SEVERITY_INFO, f"companion: ArduPilot bridge answering, "
                                                           f"{self.motor_count} motors, {in_force} in force"))
        elif state != previous:
            if state == _STATE_ADAPTED:
                self.events.append((mavlink.MAV_SEVERITY_INFO, f"companion: script flies our table {sequence}"))
            elif state == _STATE_RAMPING:
                self.events.append((mavlink.MAV_SEVERITY_WARNING, "companion: script ramps back to nominal "
                                                                  "(no table of ours accepted in time)"))
            elif state == _STATE_NOMINAL:
                self.events.append((mavlink.MAV_SEVERITY_NOTICE, "companion: script back on its nominal table"))
        if (math.isfinite(refused) and refused > self._refused_reported
                and self._reported_samples - self._refusal_reported_at >= _REFUSAL_REPORT_SAMPLES):
            self.events.append((mavlink.MAV_SEVERITY_WARNING,
                                f"companion: script refused {refused - self._refused_reported:.0f} table(s) "
                                f"({refused:.0f} in all; its log AACR says why)"))
            self._refused_reported = refused
            self._refusal_reported_at = self._reported_samples

    def _flown_table(self, sequence: int, state: int, residual: float) -> np.ndarray | None:
        """The table the script flies: nominal for 0, a sent one, else None (unknown: ramping,
        still slewing towards it (residual > 0), or sent before this companion started)."""
        if state == _STATE_RAMPING or residual != 0.0:
            return None
        if sequence == 0:
            return self._F_nominal32
        return self._sent.get(sequence)

    def _learn(self, x_now: np.ndarray, v_now: np.ndarray, e_now: np.ndarray, flown: np.ndarray | None) -> None:
        assert self.adapter is not None
        previous, self._prev = self._prev, (x_now, v_now, e_now, flown)
        if previous is None or previous[3] is None:
            self.samples_not_learnt += 1
            return
        x_prev, v_prev, e_prev, flown_prev = previous
        theta_flown = flown_prev - self.plant.F_nominal
        eps = self.adapter.prediction_error(x_prev, v_prev, x_now, theta_flown)
        self.adapter.adapt(eps, v_prev, e_prev)
        self.adapted = True

    def _table_message(self, time_usec: int, table: np.ndarray, target: tuple[int, int]) -> mavlink.MAVLink_message:
        self._sequence = self._sequence % (_SEQUENCE_MODULUS - 1) + 1  # 1..65535, 65535 -> 1
        data = table_payload(table)
        self._sent[self._sequence] = table_from_payload(np.asarray(data, dtype=np.float32).tolist())
        while len(self._sent) > _KEPT_TABLES:
            self._sent.popitem(last=False)
        self.tables_sent += 1
        return mavlink.MAVLink_debug_float_array_message(time_usec, TABLE_NAME.encode(), self._sequence, data)

    def settle(self) -> None:
        """Nothing to defer: the script learns in respond() and a table answers only every
        TABLE_EVERY_SAMPLES-th sample."""

    def resync(self, x: np.ndarray) -> None:
        self._prev = None

    def fall_back(self, theta_hold: np.ndarray) -> None:
        """Freeze the estimate at ``theta_hold`` and steer the script back to the nominal table."""
        self.restore(theta_hold)
        self._fixed = True

    def resume_adaptation(self) -> None:
        self._fixed = False

    # --- estimate, replay, health -----------------------------------------------------------

    @property
    def theta_hat(self) -> np.ndarray:
        return np.zeros_like(self.plant.F_nominal) if self.adapter is None else self.adapter.theta_hat

    def restore(self, theta_hat: np.ndarray) -> None:
        if self.adapter is not None:
            self.adapter.restore(theta_hat)

    def compared(self, msg: mavlink.MAVLink_message) -> tuple[tuple[int, ...], np.ndarray] | None:
        if msg.get_msgId() != _DEBUG_FLOAT_ARRAY or msg.name != TABLE_NAME:
            return None
        return (msg.time_usec, msg.array_id), float32_bits(msg.data)

    def motor_commands(self, msg: mavlink.MAVLink_message) -> tuple[int, int, np.ndarray] | None:
        """None: a table is no motor command (ArduPilot's mixer makes those)."""
        return None

    def effectiveness_estimate(self) -> np.ndarray:
        """``EFF_i`` implied by the table in use, ``F_nominal + theta_hat``."""
        return effectiveness_from_allocation(self.plant.M_n, self.plant.F_nominal + self.theta_hat)

    effectiveness_is_costly = False  # a least-squares solve on a 16 x l system

    def effectiveness_job(self) -> EstimateJob:
        return EstimateJob(effectiveness_from_allocation, (self.plant.M_n, self.plant.F_nominal + self.theta_hat), {})

    def health_messages(self, mav: mavlink.MAVLink, time_boot_ms: int,
                        effectiveness: np.ndarray | None = None) -> list[mavlink.MAVLink_message]:
        """EFF_i from the table in use, THETA_i = row i (roll, pitch, yaw) and THETAT_i (throttle)."""
        encode = mav.named_value_float_encode
        if effectiveness is None:
            effectiveness = self.effectiveness_estimate()
        messages = [encode(time_boot_ms, f"EFF_{i + 1}".encode(), float(v)) for i, v in enumerate(effectiveness)]
        theta = self.theta_hat
        usec = time_boot_ms * 1000
        messages += [mav.debug_vect_encode(f"THETA_{i + 1}".encode(), usec, *map(float, row[:3]))
                     for i, row in enumerate(theta)]
        messages += [encode(time_boot_ms, f"THETAT_{i + 1}".encode(), float(row[3])) for i, row in enumerate(theta)]
        return messages


def build(config: ServiceConfig, scenario: Scenario, design: Design) -> ArdupilotLua:
    """The Lua-bridge output for ``scenario``'s frame; ``rate_hz`` is the script's sample rate.

    ``adaptation.eta0`` is in the normalised units of :mod:`mixers.factor_adaptation` and must be
    below its bound (19) (``max``: just under it); the scenario's reference model gives only the
    normaliser's P.
    """
    frame = scenario.frame
    if frame.motor_count > MAX_MOTORS:
        raise ConfigError(f"output: {ArdupilotLua.name} drives at most {MAX_MOTORS} motors (ArduPilot's "
                          f"AP_MOTORS_MAX_NUM_MOTORS), frame '{frame.name}' has {frame.motor_count}")
    command_map = scenario.command_map()
    if command_map is None:
        raise ConfigError(f"frame '{frame.name}': mass_kg is needed for output {ArdupilotLua.name}")
    plant = normalised_plant(frame, nominal_factor_table(frame), scenario.period_s)
    adapter = None
    if scenario.adaptation.enabled:
        chosen = scenario.adaptation.eta0
        # No dead-beat rule is derived for the factor-table law yet: "auto" means "max" here.
        eta0 = ETA0_MAX_FRACTION * plant.eta0_max if chosen is None or chosen == "auto" else float(chosen)
        adapter = FactorTableAdapter(plant, P=design.P, eta0=eta0, table_time_s=TABLE_TIME_CONSTANT_S)
    return ArdupilotLua(plant=plant, adapter=adapter, command_map=command_map, eta0_max=plant.eta0_max)
