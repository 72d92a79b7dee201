"""The ArduPilot side of a latency run: the Lua bridge's AAC_SAMP out, AAC_MIX tables back.

Role ``autopilot-ardupilot`` of :mod:`.peers`. It plays what ArduPilot with the shipped
``aac_bridge.lua`` puts on the wire (docs/ardupilot_bridge.md), at the benchmark's rate
instead of the script's 100 Hz tick:

- HEARTBEAT as ArduCopter sends it (``MAV_AUTOPILOT_ARDUPILOTMEGA``, type by motor count,
  armed, ACRO; component 1);
- per tick one AAC_SAMP (DEBUG_FLOAT_ARRAY #350, ``array_id`` = motor count) with the
  script's fields: gyro, the mixer's roll/pitch/yaw/throttle input, the sequence number and
  state of the table in force, ``a_z``, NaN desired rates, the slew residual, the refusal
  count; ``time_usec`` = the tick's ``micros()``;
- the tick first takes the newest AAC_MIX received since the last one, with the script's
  checks (motor count, finite factors inside the box, sequence newer, ``time_usec`` at most
  200 ms old), and flies it from that tick on (state 1, residual 0: the companion moves a
  factor by at most 0.02 a table, within the script's 0.025 slew per 100 Hz tick). Not
  played: the 1 s timeout and ramp back to nominal, STATUSTEXT, logs.

What the samples report comes from a small closed loop, so that the companion learns from
data its model explains: the normalised plant of :mod:`mixers.factor_adaptation`
(``x(k+1) = A x(k) + S G Lambda F v(k)``, ``x = [p, q, r, a_z]``) with the scenario's
effectiveness ``Lambda`` and the flown table ``F``, under a proportional rate controller
(time constant :data:`RATE_TIME_CONSTANT_S` on the nominal vehicle) following the scenario's
reference at hover throttle.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.outputs import ardupilot_lua
from mixers.ardupilot import nominal_factor_table
from mixers.factor_adaptation import normalised_plant
from mixers.scenario import load_scenario

from .peers import FakeAutopilot

SAMPLE_NAME = ardupilot_lua.SAMPLE_NAME.encode()
TABLE_NAME = ardupilot_lua.TABLE_NAME.encode()
#: The output answers every this many samples it counts.
TABLE_EVERY_SAMPLES = ardupilot_lua.TABLE_EVERY_SAMPLES
#: The script refuses a table computed from a sample older than this (its MAX_AGE_US).
MAX_TABLE_AGE_US = 200_000
#: Time constant of the fake's proportional rate loop on the nominal vehicle (s).
RATE_TIME_CONSTANT_S = 0.05
STATE_ADAPTED = 1
_DATA_SLOTS = 58
_TABLE_PAYLOAD = struct.Struct("<QH10s58f")  # DEBUG_FLOAT_ARRAY: time_usec, array_id, name, data
_STATUSTEXT_PAYLOAD = struct.Struct("<B50sHB")  # severity, text, id, chunk_seq
_STATUSTEXT_ID = mavlink.MAVLINK_MSG_ID_STATUSTEXT
_DEBUG_FLOAT_ARRAY_ID = mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY
_HEADER_LEN_V2 = 10
_MAGIC_V2 = 0xFD
_COPTER_MODE_ACRO = 1
_MAV_TYPES = {3: mavlink.MAV_TYPE_TRICOPTER, 4: mavlink.MAV_TYPE_QUADROTOR, 6: mavlink.MAV_TYPE_HEXAROTOR,
              8: mavlink.MAV_TYPE_OCTOROTOR, 10: mavlink.MAV_TYPE_DECAROTOR, 12: mavlink.MAV_TYPE_DODECAROTOR}
_REFUSALS = ("motor count", "non-finite", "out of range", "old sequence", "stale time")
_KEPT_TEXTS = 20
_G_M_S2 = 9.80665


def table_refusal(data: tuple[float, ...], motor_count: int, sequence: int, last_sequence: int,
                  age_us: int) -> str | None:
    """Why the script would refuse an AAC_MIX (``data`` its 58 floats), else None (aac_bridge.lua
    ``screen`` and ``check_factors``)."""
    if data[0] != motor_count:
        return "motor count"
    if sequence == 0 or (last_sequence != 0 and not 1 <= (sequence - last_sequence) % 65536 <= 32767):
        return "old sequence"
    if age_us < 0 or age_us > MAX_TABLE_AGE_US:
        return "stale time"
    factors = data[1:1 + 4 * motor_count]
    if not all(math.isfinite(f) for f in factors):
        return "non-finite"
    moments, throttle = factors[:3 * motor_count], factors[3 * motor_count:]
    if not (all(-1.0 <= f <= 1.0 for f in moments) and all(0.0 <= f <= 1.0 for f in throttle)):
        return "out of range"
    return None


class FakeArdupilot(FakeAutopilot):
    """ArduPilot with the Lua bridge, flying the closed loop of the module docstring."""

    answer_every = TABLE_EVERY_SAMPLES

    def __init__(self, target: tuple[str, int], rate_hz: float, scenario_path: str) -> None:
        super().__init__(target, rate_hz)
        self._mavlink = mavlink
        self.mav = mavlink.MAVLink(None, srcSystem=self.mav.srcSystem, srcComponent=self.mav.srcComponent)
        scenario = load_scenario(scenario_path)
        frame = scenario.frame
        self.motor_count = frame.motor_count
        self.F_nominal = nominal_factor_table(frame)
        plant = normalised_plant(frame, self.F_nominal, self.period_s)
        self._A = plant.A
        # S G Lambda: the plant's response per unit motor output (B M_n = S D D^-1 G = S G).
        self._SG_lambda = plant.B @ plant.M_n @ np.diag(scenario.effectiveness)
        self._flown = self.F_nominal.astype(np.float32).astype(float)
        self._response = self._SG_lambda @ self._flown
        nominal_response = np.diag(plant.B)
        self._gain = (self.period_s / RATE_TIME_CONSTANT_S) / nominal_response[:3]
        self._hover_throttle = -_G_M_S2 / nominal_response[3]
        self._reference = scenario.reference
        self._desired = np.zeros(3)
        self._x = np.array([0.0, 0.0, 0.0, -_G_M_S2])
        self._v = np.zeros(4)
        self._t0_ms = self.sample_ms
        self._sample_data = [0.0] * _DATA_SLOTS
        self._sample_data[10:13] = [math.nan] * 3  # desired rates: no binding gives them
        self.loaded_sequence = 0
        self.last_sequence = 0
        self.state = 0
        self._pending: tuple[int, int, tuple[float, ...]] | None = None  # newest AAC_MIX since the last tick
        self.tables_received = 0
        self.tables_accepted = 0
        self.refused: dict[str, int] = dict.fromkeys(_REFUSALS, 0)
        self.texts: list[str] = []
        self._text_chunks: dict[int, str] = {}

    def heartbeat(self) -> object:
        base_mode = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                     | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        return mavlink.MAVLink_heartbeat_message(
            _MAV_TYPES.get(self.motor_count, mavlink.MAV_TYPE_GENERIC), mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode, _COPTER_MODE_ACRO, mavlink.MAV_STATE_ACTIVE, 3)

    # --- one tick of the script ------------------------------------------------------------

    def sample_packet(self) -> tuple[bytes, int]:
        time_usec = round(self.sample_ms * 1000.0)
        self._drain(time_usec)
        x, v = self._x, self._v
        self._reference.value_at((self.sample_ms - self._t0_ms) * 1e-3, self._desired)
        v[:3] = np.clip(self._gain * (self._desired - x[:3]), -1.0, 1.0)
        v[3] = self._hover_throttle
        data = self._sample_data
        data[0:7] = x[0], x[1], x[2], v[0], v[1], v[2], v[3]
        data[7], data[8], data[9] = float(self.loaded_sequence), float(self.state), x[3]
        data[14] = float(sum(self.refused.values()))
        packet = mavlink.MAVLink_debug_float_array_message(time_usec, SAMPLE_NAME, self.motor_count,
                                                          data).pack(self.mav)
        self._x = self._A @ x + self._response @ v  # the vehicle until the next tick
        return packet, time_usec

    def _drain(self, now_us: int) -> None:
        """Take the newest table received since the last tick, if the script would."""
        if self._pending is None:
            return
        sequence, time_usec, data = self._pending
        self._pending = None
        why = table_refusal(data, self.motor_count, sequence, self.last_sequence, now_us - time_usec)
        if why is not None:
            self.refused[why] += 1
            return
        l = self.motor_count
        self._flown = np.asarray(data[1:1 + 4 * l], dtype=float).reshape(4, l).T
        self._response = self._SG_lambda @ self._flown
        self.last_sequence = self.loaded_sequence = sequence
        self.state = STATE_ADAPTED
        self.tables_accepted += 1

    # --- what the companion sends ----------------------------------------------------------

    def read_answer(self, data: bytes) -> int | None:
        if len(data) < _HEADER_LEN_V2 + 1 or data[0] != _MAGIC_V2:
            return None
        msg_id = int.from_bytes(data[7:10], "little")
        payload = data[_HEADER_LEN_V2:_HEADER_LEN_V2 + data[1]]
        if msg_id == _STATUSTEXT_ID:
            self._keep_text(payload)
            return None
        if msg_id != _DEBUG_FLOAT_ARRAY_ID or len(payload) > _TABLE_PAYLOAD.size:
            return None
        # MAVLink 2 trims trailing zero bytes of a payload.
        time_usec, sequence, name, *factors = _TABLE_PAYLOAD.unpack(payload.ljust(_TABLE_PAYLOAD.size, b"\0"))
        if name.rstrip(b"\0") != TABLE_NAME:
            return None
        self.tables_received += 1
        if self._pending is None or 1 <= (sequence - self._pending[0]) % 65536 <= 32767:
            self._pending = (sequence, time_usec, tuple(factors))  # an older one in the queue is superseded
        return int(time_usec)

    def awaiting_answers(self) -> bool:
        """Until one of the last :data:`TABLE_EVERY_SAMPLES` samples is answered (the last one due):
        the others are never answered."""
        return not any(key in self.answered_times for key in self.sample_times[-TABLE_EVERY_SAMPLES:])

    def _keep_text(self, payload: bytes) -> None:
        """The first distinct STATUSTEXTs, their 50-character chunks joined (same ``id``, the
        last one shorter)."""
        _, chunk, text_id, _ = _STATUSTEXT_PAYLOAD.unpack(payload.ljust(_STATUSTEXT_PAYLOAD.size, b"\0"))
        text = self._text_chunks.pop(text_id, "") + chunk.split(b"\0", 1)[0].decode("ascii", "replace")
        if text_id != 0 and b"\0" not in chunk:
            self._text_chunks[text_id] = text
        elif text not in self.texts and len(self.texts) < _KEPT_TEXTS:
            self.texts.append(text)

    def report(self) -> dict[str, object]:
        """Tables received, taken and refused (by the script's reason), the largest distance of
        the flown table from the nominal one, and the companion's STATUSTEXTs."""
        return {
            "tables_received": self.tables_received,
            "tables_accepted": self.tables_accepted,
            "tables_refused": self.refused,
            "flown_sequence": self.loaded_sequence,
            "flown_change_from_nominal_max": float(np.max(np.abs(self._flown - self.F_nominal))),
            "texts": self.texts,
        }
