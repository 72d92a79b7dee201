"""ArduPilot's Lua scripting, emulated: a Lua 5.3 interpreter with bindings written from docs.lua.

The shipped script runs unchanged in lupa's Lua 5.3 (``from lupa import lua53``). Every global
it may use is implemented here in Python from the signatures of ArduPilot's
``libraries/AP_Scripting/docs/docs.lua`` (:data:`SIGNATURES`; the test suite checks them against
a stored copy of that file). Like ArduPilot's generated bindings, each checks its argument
count and raises a Lua error on a mismatch.

Limits kept as ArduPilot keeps them
-----------------------------------
- ``mavlink:init(num_rx_msgid, msg_queue_length)``: both in 0..25; the receive queue drops
  messages when full; ``register_rx_msgid`` beyond ``num_rx_msgid`` ids returns false.
  ``receive_chan`` returns the whole ``mavlink_message_t`` (291 bytes, 1-byte sysid layout,
  payload from byte 13, zero-filled past the wire length as the C parser does; or the
  298-byte layout with a 4-byte sysid, payload from byte 16), the channel and the receive
  time (ms). ``send_chan`` refuses a payload longer than the message's.
- ``motor_factor_table`` indices 0..11 (``AP_MOTORS_MAX_NUM_MOTORS``); ``load_factors``
  copies the whole table at once (ArduPilot copies under the mixer's semaphore), so the mixer
  never sees a half-written table; ``init(n)`` succeeds once a table was loaded and exactly
  ``n`` motors were added; ``add_motor`` after a successful init returns false.
- Instruction budget (``SCR_VM_I_COUNT``, default 10000 per call): a count hook counts every
  VM instruction of each call; past the budget it raises "Exceeded CPU time" on every further
  instruction of the script (as ArduPilot's hook does, so the script's own ``pcall`` cannot
  swallow it) and the script is stopped.
- Scheduling: the chunk runs once at load; each call returns ``(function, delay_ms)`` and runs
  again ``delay_ms`` later; returning nothing ends the script; an uncaught error stops it.

Not emulated: the heap limit (``SCR_HEAP_SIZE``; :meth:`LuaScript.live_memory_kb` reports what
the script holds), ``LUA_32BITS`` (lupa's Lua has 64-bit integers and doubles; the script is
written to work with both, and tests/sitl_stub/test_ardupilot_lua32.py runs it under a
LUA_32BITS build with mock bindings), and every binding the script does not use.
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from lupa import lua53

__all__ = [
    "AP_MOTORS_MAX_NUM_MOTORS",
    "SCR_VM_I_COUNT",
    "SIGNATURES",
    "FactorTable",
    "LuaScript",
    "ScriptEnvironment",
    "VehicleSignals",
    "message_struct",
]

AP_MOTORS_MAX_NUM_MOTORS = 12
SCR_VM_I_COUNT = 10000
MAVLINK_LIMIT = 25  # mavlink:init: at most 25 ids and 25 queued messages
LOG_RECORDS_KEPT = 20000
STATUSTEXT_LENGTH = 50  # gcs:send_text sends one STATUSTEXT: longer texts are cut
_PAYLOAD_BYTES = 264  # payload64[33] of mavlink_message_t (MAVLINK_MAX_PAYLOAD_LEN 255 + 2 + 7, in uint64)
_SIGNATURE_BYTES = 13

#: Documented parameters (required, total; ``None`` total = variadic) of each binding we
#: implement, as ``docs.lua`` declares them (``?``-suffixed parameters are optional).
SIGNATURES: dict[str, tuple[int, int | None]] = {
    "millis": (0, 0),
    "micros": (0, 0),
    "motor_factor_table": (0, 0),
    "uint32_t_ud:toint": (0, 0),
    "uint32_t_ud:tofloat": (0, 0),
    "Vector3f_ud:x": (0, 1),
    "Vector3f_ud:y": (0, 1),
    "Vector3f_ud:z": (0, 1),
    "motor_factor_table_ud:roll": (1, 2),
    "motor_factor_table_ud:pitch": (1, 2),
    "motor_factor_table_ud:yaw": (1, 2),
    "motor_factor_table_ud:throttle": (1, 2),
    "Motors_dynamic:add_motor": (2, 2),
    "Motors_dynamic:load_factors": (1, 1),
    "Motors_dynamic:init": (1, 1),
    "motors:get_roll": (0, 0),
    "motors:get_pitch": (0, 0),
    "motors:get_yaw": (0, 0),
    "motors:get_throttle": (0, 0),
    "motors:get_roll_ff": (0, 0),
    "motors:get_pitch_ff": (0, 0),
    "motors:get_yaw_ff": (0, 0),
    "ahrs:get_gyro": (0, 0),
    "ahrs:get_accel": (0, 0),
    "gcs:send_text": (2, 2),
    "logger:write": (4, None),
    "mavlink:init": (2, 2),
    "mavlink:register_rx_msgid": (1, 1),
    "mavlink:receive_chan": (0, 0),
    "mavlink:send_chan": (3, 3),
}


class BindingError(Exception):
    """Raised inside a binding; lupa turns it into a Lua error the script's pcall sees."""


def _check_args(name: str, args: tuple[Any, ...]) -> None:
    required, total = SIGNATURES[name]
    if len(args) < required or (total is not None and len(args) > total):
        expected = str(required) if required == total else f"{required}..{total if total is not None else 'n'}"
        raise BindingError(f"{name}: expected {expected} arguments, got {len(args)}")


def _integer(name: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
        raise BindingError(f"{name}: expected an integer, got {value!r}")
    if not low <= int(value) <= high:
        raise BindingError(f"{name}: {int(value)} out of range {low}..{high}")
    return int(value)


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BindingError(f"{name}: expected a number, got {value!r}")
    return float(value)


@dataclass(slots=True)
class VehicleSignals:
    """What the bindings read from the vehicle: set by the personality before each script call.

    Attributes
    ----------
    time_us : int
        Time since boot (us); ``micros()`` is its low 32 bits, ``millis()`` its ms.
    gyro_rad_s, accel_m_s2 : ndarray, shape (3,)
        Body rates (FRD) and specific force (about -g on z in hover).
    rpy_out, rpy_ff : ndarray, shape (3,)
        Rate controller's P+I+D and FF outputs (-1..1) as the mixer receives them.
    throttle_out : float
        Throttle (0..1) the mixer receives.
    """

    time_us: int = 0
    gyro_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_m_s2: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -9.80665]))
    rpy_out: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rpy_ff: np.ndarray = field(default_factory=lambda: np.zeros(3))
    throttle_out: float = 0.0


class FactorTable:
    """``motor_factor_table_ud``: roll, pitch, yaw, throttle arrays indexed 0..11."""

    __slots__ = ("values",)

    def __init__(self) -> None:
        self.values = [[0.0] * 4 for _ in range(AP_MOTORS_MAX_NUM_MOTORS)]

    def access(self, column: int, name: str | bytes, *args: Any) -> float | None:
        """Get (``index``) or set (``index, value``) one factor of ``column`` (0 roll .. 3 throttle)."""
        name = _text(name)
        _check_args(name, args)
        index = _integer(name, args[0], 0, AP_MOTORS_MAX_NUM_MOTORS - 1)
        if len(args) == 1:
            return self.values[index][column]
        self.values[index][column] = _number(name, args[1])
        return None


class MotorsDynamic:
    """``Motors_dynamic`` (``AP_MotorsMatrix_Scripting_Dynamic``).

    Attributes
    ----------
    enabled : list of bool, length 12
    factors : ndarray, shape (12, 4)
        The table the mixer uses (columns roll, pitch, yaw, throttle); replaced whole on load.
    initialised : bool
    loads : int
        ``load_factors`` calls.
    """

    def __init__(self) -> None:
        self.enabled = [False] * AP_MOTORS_MAX_NUM_MOTORS
        self.factors = np.zeros((AP_MOTORS_MAX_NUM_MOTORS, 4))
        self.initialised = False
        self.had_table = False
        self.loads = 0

    def add_motor(self, *args: Any) -> bool:
        _check_args("Motors_dynamic:add_motor", args)
        motor = _integer("Motors_dynamic:add_motor", args[0], 0, 255)
        _integer("Motors_dynamic:add_motor", args[1], 0, 255)
        if self.initialised or motor >= AP_MOTORS_MAX_NUM_MOTORS:
            return False
        self.enabled[motor] = True
        return True

    def load_factors(self, *args: Any) -> None:
        _check_args("Motors_dynamic:load_factors", args)
        table = args[0]
        if not isinstance(table, FactorTable):
            raise BindingError(f"Motors_dynamic:load_factors: expected a motor_factor_table, got {table!r}")
        self.factors = np.array(table.values, dtype=float)
        self.had_table = True
        self.loads += 1

    def init(self, *args: Any) -> bool:
        _check_args("Motors_dynamic:init", args)
        expected = _integer("Motors_dynamic:init", args[0], 0, 255)
        if not self.had_table:
            return False
        self.initialised = expected == sum(self.enabled)
        return self.initialised

    def table(self, motor_count: int) -> np.ndarray:
        """Factors of motors 1..``motor_count`` (l, 4), a copy."""
        return self.factors[:motor_count].copy()


class Motors:
    """``motors``: the rate controller's outputs as the mixer received them."""

    def __init__(self, signals: VehicleSignals) -> None:
        self._s = signals

    def get_roll(self, *args: Any) -> float:
        _check_args("motors:get_roll", args)
        return float(self._s.rpy_out[0])

    def get_pitch(self, *args: Any) -> float:
        _check_args("motors:get_pitch", args)
        return float(self._s.rpy_out[1])

    def get_yaw(self, *args: Any) -> float:
        _check_args("motors:get_yaw", args)
        return float(self._s.rpy_out[2])

    def get_roll_ff(self, *args: Any) -> float:
        _check_args("motors:get_roll_ff", args)
        return float(self._s.rpy_ff[0])

    def get_pitch_ff(self, *args: Any) -> float:
        _check_args("motors:get_pitch_ff", args)
        return float(self._s.rpy_ff[1])

    def get_yaw_ff(self, *args: Any) -> float:
        _check_args("motors:get_yaw_ff", args)
        return float(self._s.rpy_ff[2])

    def get_throttle(self, *args: Any) -> float:
        _check_args("motors:get_throttle", args)
        return float(self._s.throttle_out)


class Ahrs:
    """``ahrs``: gyro (rad/s) and accelerometer (m/s^2), body FRD."""

    def __init__(self, signals: VehicleSignals) -> None:
        self._s = signals

    def get_gyro(self, *args: Any) -> tuple[float, float, float]:
        _check_args("ahrs:get_gyro", args)
        x, y, z = self._s.gyro_rad_s
        return float(x), float(y), float(z)

    def get_accel(self, *args: Any) -> tuple[float, float, float]:
        _check_args("ahrs:get_accel", args)
        x, y, z = self._s.accel_m_s2
        return float(x), float(y), float(z)


class Gcs:
    """``gcs``: texts to send as STATUSTEXT, (severity, text) in order, cut at 50 characters."""

    def __init__(self) -> None:
        self.outbox: list[tuple[int, str]] = []
        self.history: deque[tuple[int, str]] = deque(maxlen=200)

    def send_text(self, *args: Any) -> None:
        _check_args("gcs:send_text", args)
        severity = _integer("gcs:send_text", args[0], 0, 7)
        text = args[1]
        text = (text.decode("utf-8", "replace") if isinstance(text, bytes) else str(text))[:STATUSTEXT_LENGTH]
        self.outbox.append((severity, text))
        self.history.append((severity, text))


class Logger:
    """``logger``: records (name, labels, format, values) kept in memory (the last 20000)."""

    _FORMAT_CHARS = frozenset("bBhHiIfdnNZqQcCeEaLMl")

    def __init__(self) -> None:
        self.records: deque[tuple[str, str, str, tuple[Any, ...]]] = deque(maxlen=LOG_RECORDS_KEPT)

    def write(self, *args: Any) -> None:
        _check_args("logger:write", args)
        name, labels, fmt = (_text(a) for a in args[0:3])
        rest = args[3:]
        if len(rest) == len(fmt) + 2:  # units and multipliers given
            units, multipliers = _text(rest[0]), _text(rest[1])
            if len(units) != len(fmt) or len(multipliers) != len(fmt):
                raise BindingError("logger:write: units and multipliers must have one character per field")
            rest = rest[2:]
        if not 1 <= len(name) <= 4 or len(labels) > 58 or len(fmt) > 14:
            raise BindingError(f"logger:write: name up to 4, labels up to 58, format up to 14 characters ({name!r})")
        if len(labels.split(",")) != len(fmt) or len(rest) != len(fmt) or not set(fmt) <= self._FORMAT_CHARS:
            raise BindingError(f"logger:write {name}: {len(fmt)} fields in {fmt!r}, {labels!r} and {len(rest)} values")
        self.records.append((name, labels, fmt, tuple(rest)))


def _error_text(value: Any) -> str:
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)


def _text(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode("ascii", "replace")
    if isinstance(value, str):
        return value
    raise BindingError(f"expected a string, got {value!r}")


class Mavlink:
    """``mavlink``: the script's receive queue and send path on the vehicle's links.

    Attributes
    ----------
    queue : deque of (bytes, channel, time_ms)
    dropped : int
        Messages not queued because the queue was full.
    outbox : list of (channel, msgid, payload bytes)
    """

    def __init__(self, payload_lengths: Callable[[int], int | None]) -> None:
        self._payload_length = payload_lengths
        self.queue_length = 0
        self.max_ids = 0
        self.ids: set[int] = set()
        self.queue: deque[tuple[bytes, int, int]] = deque()
        self.dropped = 0
        self.outbox: list[tuple[int, int, bytes]] = []

    def init(self, *args: Any) -> None:
        _check_args("mavlink:init", args)
        self.max_ids = _integer("mavlink:init", args[0], 0, MAVLINK_LIMIT)
        self.queue_length = _integer("mavlink:init", args[1], 0, MAVLINK_LIMIT)

    def register_rx_msgid(self, *args: Any) -> bool:
        _check_args("mavlink:register_rx_msgid", args)
        msgid = _integer("mavlink:register_rx_msgid", args[0], 0, 0xFFFFFF)
        if msgid in self.ids or len(self.ids) >= self.max_ids:
            return False
        self.ids.add(msgid)
        return True

    def receive_chan(self, *args: Any) -> tuple[bytes, int, int] | None:
        _check_args("mavlink:receive_chan", args)
        if not self.queue:
            return None
        return self.queue.popleft()

    def send_chan(self, *args: Any) -> bool:
        _check_args("mavlink:send_chan", args)
        chan = _integer("mavlink:send_chan", args[0], 0, 255)
        msgid = _integer("mavlink:send_chan", args[1], 0, 0xFFFFFF)
        payload = args[2]
        if not isinstance(payload, bytes):
            raise BindingError(f"mavlink:send_chan: payload must be a string, got {payload!r}")
        length = self._payload_length(msgid)
        if length is None:
            raise BindingError(f"mavlink:send_chan: unknown message id {msgid}")
        if len(payload) > length:
            raise BindingError(f"mavlink:send_chan: payload of {len(payload)} bytes, message {msgid} has {length}")
        self.outbox.append((chan, msgid, payload))
        return True

    def deliver(self, msgid: int, message: bytes, chan: int, time_ms: int) -> bool:
        """Queue a received message if its id is registered; False if not wanted or dropped."""
        if msgid not in self.ids:
            return False
        if len(self.queue) >= self.queue_length:
            self.dropped += 1
            return False
        self.queue.append((message, chan, time_ms & 0xFFFFFFFF))
        return True


class ScriptEnvironment:
    """The bindings one vehicle offers its scripts (shared by every script it runs)."""

    def __init__(self, signals: VehicleSignals, payload_lengths: Callable[[int], int | None]) -> None:
        self.signals = signals
        self.motors_dynamic = MotorsDynamic()
        self.motors = Motors(signals)
        self.ahrs = Ahrs(signals)
        self.gcs = Gcs()
        self.logger = Logger()
        self.mavlink = Mavlink(payload_lengths)

    def millis(self, *args: Any) -> int:
        _check_args("millis", args)
        return (self.signals.time_us // 1000) & 0xFFFFFFFF

    def micros(self, *args: Any) -> int:
        _check_args("micros", args)
        return self.signals.time_us & 0xFFFFFFFF

    @staticmethod
    def motor_factor_table(*args: Any) -> FactorTable:
        _check_args("motor_factor_table", args)
        return FactorTable()

    def callables(self) -> dict[str, Callable[..., Any]]:
        """The Python side of every binding, by the name the Lua side (:data:`_BINDINGS`) calls."""
        md, m, a, mav = self.motors_dynamic, self.motors, self.ahrs, self.mavlink
        return {
            "millis": self.millis, "micros": self.micros, "motor_factor_table": self.motor_factor_table,
            "factor_access": lambda table, *args: table.access(*args),
            "add_motor": md.add_motor, "load_factors": md.load_factors, "init": md.init,
            "get_roll": m.get_roll, "get_pitch": m.get_pitch, "get_yaw": m.get_yaw, "get_throttle": m.get_throttle,
            "get_roll_ff": m.get_roll_ff, "get_pitch_ff": m.get_pitch_ff, "get_yaw_ff": m.get_yaw_ff,
            "get_gyro": a.get_gyro, "get_accel": a.get_accel,
            "send_text": self.gcs.send_text, "logger_write": self.logger.write,
            "mavlink_init": mav.init, "register_rx_msgid": mav.register_rx_msgid,
            "receive_chan": mav.receive_chan, "send_chan": mav.send_chan,
        }


# The Lua side of the bindings: globals and userdata-like objects whose methods call Python.
# Userdata (uint32_t_ud, Vector3f_ud, motor_factor_table_ud) are Lua tables here: lupa keeps a
# Lua wrapper alive for every distinct Python object pushed into Lua, so per-call Python objects
# would grow the state without bound. This chunk's instructions are not counted in the budget
# (the hook counts only the script's own), as ArduPilot's bindings are C.
_BINDINGS = """
local py = ...
local select, setmetatable, getmetatable, error, tostring = select, setmetatable, getmetatable, error, tostring
local function argcheck(name, n, ...)
  if select("#", ...) ~= n then
    error(name .. ": expected " .. tostring(n) .. " arguments, got " .. tostring(select("#", ...)), 3)
  end
end
local U32 = {}
U32.__index = U32
function U32:toint(...) argcheck("uint32_t_ud:toint", 0, ...) return self.v end
function U32:tofloat(...) argcheck("uint32_t_ud:tofloat", 0, ...) return self.v + 0.0 end
local function u32(v) return setmetatable({v = v}, U32) end
local V3 = {}
V3.__index = V3
function V3:x(...) argcheck("Vector3f_ud:x", 0, ...) return self[1] end
function V3:y(...) argcheck("Vector3f_ud:y", 0, ...) return self[2] end
function V3:z(...) argcheck("Vector3f_ud:z", 0, ...) return self[3] end
local FT = {}
FT.__index = FT
local access = py.factor_access
function FT:roll(...) return access(self.p, 0, "motor_factor_table_ud:roll", ...) end
function FT:pitch(...) return access(self.p, 1, "motor_factor_table_ud:pitch", ...) end
function FT:yaw(...) return access(self.p, 2, "motor_factor_table_ud:yaw", ...) end
function FT:throttle(...) return access(self.p, 3, "motor_factor_table_ud:throttle", ...) end
function millis(...) return u32(py.millis(...)) end
function micros(...) return u32(py.micros(...)) end
function motor_factor_table(...) return setmetatable({p = py.motor_factor_table(...)}, FT) end
Motors_dynamic = {}
function Motors_dynamic:add_motor(...) return py.add_motor(...) end
function Motors_dynamic:load_factors(t, ...)
  if getmetatable(t) == FT then t = t.p end
  return py.load_factors(t, ...)
end
function Motors_dynamic:init(...) return py.init(...) end
motors = {}
function motors:get_roll(...) return py.get_roll(...) end
function motors:get_pitch(...) return py.get_pitch(...) end
function motors:get_yaw(...) return py.get_yaw(...) end
function motors:get_throttle(...) return py.get_throttle(...) end
function motors:get_roll_ff(...) return py.get_roll_ff(...) end
function motors:get_pitch_ff(...) return py.get_pitch_ff(...) end
function motors:get_yaw_ff(...) return py.get_yaw_ff(...) end
ahrs = {}
function ahrs:get_gyro(...) return setmetatable({py.get_gyro(...)}, V3) end
function ahrs:get_accel(...) return setmetatable({py.get_accel(...)}, V3) end
gcs = {}
function gcs:send_text(...) return py.send_text(...) end
logger = {}
function logger:write(...) return py.logger_write(...) end
mavlink = {}
function mavlink:init(...) return py.mavlink_init(...) end
function mavlink:register_rx_msgid(...) return py.register_rx_msgid(...) end
function mavlink:send_chan(...) return py.send_chan(...) end
function mavlink:receive_chan(...)
  local message, chan, time_ms = py.receive_chan(...)
  if message == nil then return nil end
  return message, chan, u32(time_ms)
end
"""


# Runs one call under the instruction budget. The hook counts the script's own instructions;
# past the budget it raises on every further one, so the script's own pcall cannot hold on to
# the error, as with ArduPilot's hook.
_HARNESS = """
local sethook, getinfo, pack, unpack, collect = debug.sethook, debug.getinfo, table.pack, table.unpack, collectgarbage
local source = ...
return function(fn, budget)
  local count = 0
  local over = false
  sethook(function()
    if getinfo(2, "S").source == source then
      count = count + 1
      if count > budget then
        over = true
        error("Exceeded CPU time", 0)
      end
    end
  end, "", 1)
  local result = pack(pcall(fn))
  sethook()
  return over, count, collect("count"), unpack(result, 1, result.n)
end
"""


class LuaScript:
    """One script in its own Lua 5.3 state, run under ArduPilot's budget and scheduling.

    Parameters
    ----------
    source : str
        The script text.
    name : str
        File name (used as chunk name and in messages).
    environment : ScriptEnvironment
    instruction_budget : int
        ``SCR_VM_I_COUNT``.

    Attributes
    ----------
    running : bool
        False once the script returned nothing, raised, or ran over budget.
    stop_reason : str or None
    next_run_ms : int
        Simulated time (ms since boot) of the next call.
    instruction_counts : list of int
        Instructions executed by each call (the load of the chunk first).
    memory_kb : float
        Memory the Lua state held after the last call, garbage included (KiB); see
        :meth:`live_memory_kb`.
    """

    def __init__(self, source: str, name: str, environment: ScriptEnvironment,
                 instruction_budget: int = SCR_VM_I_COUNT) -> None:
        self.name = name
        self.environment = environment
        self.instruction_budget = int(instruction_budget)
        self.lua = lua53.LuaRuntime(unpack_returned_tuples=True, encoding=None)
        lua_globals = self.lua.globals()
        callables = self.lua.table_from({key.encode(): value for key, value in environment.callables().items()})
        self.lua.execute(_BINDINGS, callables)
        chunk_name = "@" + name
        self._run = self.lua.execute(_HARNESS, chunk_name.encode())
        self._collect = self.lua.eval('function() collectgarbage("collect"); return collectgarbage("count") end')
        self._baseline_kb = float(self._collect())
        loaded = lua_globals[b"load"](source.encode("utf-8"), chunk_name.encode(), b"t")
        if isinstance(loaded, tuple):
            raise ValueError(f"{name}: {_text(loaded[1])}")
        self._next: Any = loaded
        self.running = True
        self.stop_reason: str | None = None
        self.next_run_ms = 0
        self.instruction_counts: list[int] = []
        self.memory_kb = 0.0

    def live_memory_kb(self) -> float:
        """What the script holds after a full garbage collection (KiB, 64-bit Lua, bindings' wrappers
        included; the state's own baseline before the script was loaded subtracted)."""
        return float(self._collect()) - self._baseline_kb

    def run_due(self, now_ms: int) -> bool:
        """Call the script if it is due at ``now_ms``; returns whether it ran."""
        if not self.running or now_ms < self.next_run_ms:
            return False
        over, count, memory_kb, ok, *returned = self._run(self._next, self.instruction_budget)
        self.instruction_counts.append(int(count))
        self.memory_kb = float(memory_kb)
        if over:
            self._stop(f"{self.name} exceeded time limit ({self.instruction_budget} instructions, SCR_VM_I_COUNT)",
                       f"{self.name} exceeded time limit")
        elif not ok:
            self._stop(f"{self.name}: {_error_text(returned[0]) if returned else 'error'}")
        elif not returned or returned[0] is None:
            self.running = False
            self.stop_reason = "finished"
        else:
            self._next = returned[0]
            delay_ms = int(returned[1]) if len(returned) > 1 and returned[1] is not None else 0
            self.next_run_ms = now_ms + max(delay_ms, 0)
        return True

    def _stop(self, reason: str, text: str | None = None) -> None:
        self.running = False
        self.stop_reason = reason
        self.environment.gcs.send_text(2, f"Lua: {text or reason}")


def message_struct(packet: bytes, *, wide_sysid: bool = False) -> bytes:
    """The ``mavlink_message_t`` ArduPilot hands to ``receive_chan`` for one wire packet.

    ``wide_sysid=False``: 291 bytes, checksum, magic, len, incompat, compat, seq, sysid,
    compid, msgid[3], payload[264], ck[2], signature[13]. ``True``: 298 bytes with a 4-byte
    sysid and 4 trailing extended-target bytes (MAVLink 2.1 trees). The payload is
    zero-filled past the wire length, as the C parser does.
    """
    if packet[0] == 0xFD:
        length, incompat, compat, seq, sysid, compid = packet[1:7]
        msgid = int.from_bytes(packet[7:10], "little")
        body = packet[10:10 + length]
        crc = packet[10 + length:12 + length]
        signature = packet[12 + length:12 + length + _SIGNATURE_BYTES] if incompat & 0x01 else b""
    elif packet[0] == 0xFE:
        length, seq, sysid, compid, msgid = packet[1:6]
        incompat = compat = 0
        body = packet[6:6 + length]
        crc = packet[6 + length:8 + length]
        signature = b""
    else:
        raise ValueError(f"not a MAVLink packet (magic 0x{packet[0]:02x})")
    checksum = int.from_bytes(crc, "little")
    if wide_sysid:
        head = struct.pack("<HBBBBBIB", checksum, packet[0], length, incompat, compat, seq, sysid, compid)
    else:
        head = struct.pack("<HBBBBBBB", checksum, packet[0], length, incompat, compat, seq, sysid, compid)
    tail = crc + signature.ljust(_SIGNATURE_BYTES, b"\0") + (b"\0" * 4 if wide_sysid else b"")
    return head + msgid.to_bytes(3, "little") + body.ljust(_PAYLOAD_BYTES, b"\0") + tail
