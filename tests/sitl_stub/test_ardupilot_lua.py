"""The shipped Lua bridge in a real Lua 5.3 interpreter (lupa) against the emulated ArduPilot bindings.

Messages are built by pymavlink (ardupilotmega dialect), handed to the script as ArduPilot's
``mavlink_message_t``; factor tables are read back from the emulated ``Motors_dynamic``.
Tolerances: factors travel as float32 (DEBUG_FLOAT_ARRAY), so loaded factors are compared
with the float32 rounding of what was sent, exactly.
"""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from companion.bridge.ardupilot.install import render_script
from mixers.ardupilot import nominal_factor_table, oracle_factor_table
from mixers.geometry import Frame, frame_from_mapping, load_frame
from sitl_stub.ardupilot import scripting
from sitl_stub.ardupilot.scripting import LuaScript, ScriptEnvironment, VehicleSignals, message_struct

TICK_MS = 10
SLEW_PER_S = 2.5  # the script's SLEW_PER_S
TIMEOUT_MS = 1000
RAMP_MS = 1000
WHY = {"header": 1, "count": 2, "nonfinite": 3, "range": 4, "seq": 5, "time": 6}


def dodeca_frame() -> Frame:
    rotors = [{"azimuth_deg": 15 + 30 * i, "spin": "ccw" if i % 2 == 0 else "cw"} for i in range(12)]
    return frame_from_mapping({
        "name": "dodeca_x", "inertia_kg_m2": [0.08, 0.09, 0.15], "mass_kg": 3.0, "arm_length_m": 0.4,
        "thrust_coefficient": 8.5e-6, "drag_coefficient": 1.4e-7, "max_rotor_speed_rad_s": 838.0,
        "motor_time_constant_s": 0.025, "rotors": rotors,
    })


def frame_named(name: str) -> Frame:
    return dodeca_frame() if name == "dodeca_x" else load_frame(name)


def _payload_length(msgid: int) -> int | None:
    cls = apm.mavlink_map.get(msgid)
    return None if cls is None else cls.unpacker.size


class Bridge:
    """The script on a simulated clock; the test plays the companion."""

    def __init__(self, frame: Frame, *, wide_sysid: bool = False, budget: int = scripting.SCR_VM_I_COUNT) -> None:
        self.frame = frame
        self.l = frame.motor_count
        self.wide_sysid = wide_sysid
        self.signals = VehicleSignals()
        self.env = ScriptEnvironment(self.signals, _payload_length)
        self.script = LuaScript(render_script(frame), "aac_bridge.lua", self.env, budget)
        self.mav = apm.MAVLink(None, srcSystem=1, srcComponent=191)
        self.now_ms = 0
        self.samples: list[tuple[int, int, tuple[float, ...]]] = []
        self.texts: list[str] = []
        self._collect(self.script.run_due(0))

    def _collect(self, _ran: bool) -> None:
        for _chan, msgid, payload in self.env.mavlink.outbox:
            assert msgid == 350
            time_usec, array_id, name, *data = apm.MAVLink_debug_float_array_message.unpacker.unpack(payload)
            assert name.rstrip(b"\0") == b"AAC_SAMP"
            self.samples.append((time_usec, array_id, tuple(data)))
        self.env.mavlink.outbox.clear()
        self.texts.extend(text for _, text in self.env.gcs.outbox)
        self.env.gcs.outbox.clear()

    def tick(self, count: int = 1) -> None:
        for _ in range(count):
            self.now_ms += TICK_MS
            self.signals.time_us = self.now_ms * 1000
            assert self.script.run_due(self.now_ms)
            self._collect(True)

    @property
    def factors(self) -> np.ndarray:
        return self.env.motors_dynamic.table(self.l)

    @property
    def sample(self) -> tuple[float, ...]:
        return self.samples[-1][2]

    def packet(self, table: np.ndarray, seq: int, *, time_usec: int | None = None, name: bytes = b"AAC_MIX",
               count: float | None = None, values: list[float] | None = None) -> bytes:
        data = [float(self.l if count is None else count)] + (values if values is not None else
                                                               list(np.asarray(table, dtype=float).T.ravel()))
        data += [0.0] * (58 - len(data))
        time_usec = self.samples[-1][0] if time_usec is None else time_usec
        msg = apm.MAVLink_debug_float_array_message(time_usec, name, seq, data)
        return bytes(msg.pack(self.mav))

    def send(self, table: np.ndarray, seq: int, **kwargs) -> bytes:
        packet = self.packet(table, seq, **kwargs)
        self.deliver(packet)
        return packet

    def deliver(self, packet: bytes) -> None:
        msgid = int.from_bytes(packet[7:10], "little")
        assert self.env.mavlink.deliver(msgid, message_struct(packet, wide_sysid=self.wide_sysid), 0, self.now_ms)

    def refusals(self) -> list[tuple[int, int]]:
        return [(int(values[0]), int(values[1])) for name, _, _, values in self.env.logger.records if name == "AACR"]


def float32(table: np.ndarray) -> np.ndarray:
    return np.asarray(table, dtype=np.float32).astype(float)


def oracle(frame: Frame, motor: int = 3, effectiveness: float = 0.6) -> np.ndarray:
    lam = np.ones(frame.motor_count)
    lam[motor - 1] = effectiveness
    return oracle_factor_table(frame, lam)


@pytest.fixture
def hex_bridge() -> Bridge:
    bridge = Bridge(load_frame("hex_x"))
    bridge.tick(100)  # one second after boot
    return bridge


def ticks_to_slew(start: np.ndarray, end: np.ndarray) -> int:
    return math.ceil(np.abs(end - start).max() / (SLEW_PER_S * TICK_MS / 1000.0)) + 1


# ---------------------------------------------------------------- boot and decoding


def test_boot_adds_the_motors_loads_the_nominal_table_and_inits(hex_bridge):
    motors = hex_bridge.env.motors_dynamic
    assert motors.initialised and sum(motors.enabled) == 6 and motors.enabled[:6] == [True] * 6
    np.testing.assert_array_equal(hex_bridge.factors, nominal_factor_table(hex_bridge.frame))
    assert hex_bridge.env.mavlink.ids == {0, 350} and hex_bridge.env.mavlink.queue_length == 25
    assert "AAC: up, 6 motors, nominal hex_x" in hex_bridge.texts
    time_usec, motor_count, data = hex_bridge.samples[-1]
    assert (time_usec, motor_count) == (1_000_000, 6)
    assert data[7:9] == (0.0, 0.0)  # nominal table, state nominal
    assert all(math.isnan(v) for v in data[10:13])  # no binding gives desired rates


def test_samples_carry_gyro_rate_outputs_and_accel():
    bridge = Bridge(load_frame("hex_x"))
    bridge.signals.gyro_rad_s = np.array([0.1, -0.2, 0.3])
    bridge.signals.rpy_out = np.array([0.05, -0.04, 0.03])
    bridge.signals.rpy_ff = np.array([0.01, 0.02, -0.01])
    bridge.signals.throttle_out = 0.41
    bridge.signals.accel_m_s2 = np.array([0.0, 0.0, -9.5])
    bridge.tick()
    data = bridge.sample
    expected = np.float32([0.1, -0.2, 0.3, 0.06, -0.02, 0.02, 0.41, 0.0, 0.0, -9.5])
    np.testing.assert_array_equal(np.float32(data[:10]), expected)
    times = [t for t, _, _ in bridge.samples]
    bridge.tick(3)
    times = [t for t, _, _ in bridge.samples]
    assert times == sorted(set(times)) and times[-1] - times[-2] == 10000


@pytest.mark.parametrize("wide_sysid", [False, True], ids=["291-byte", "298-byte"])
def test_decodes_a_pymavlink_table_and_slews_to_it(wide_sysid):
    bridge = Bridge(load_frame("hex_x"), wide_sysid=wide_sysid)
    bridge.tick()
    table = oracle(bridge.frame)
    packet = bridge.send(table, 1)
    assert len(packet) < 12 + 252  # MAVLink 2 trimmed the zero tail: the script pads it back
    bridge.tick()
    assert bridge.sample[7:9] == (1.0, 1.0)
    bridge.tick(ticks_to_slew(nominal_factor_table(bridge.frame), table))
    np.testing.assert_array_equal(bridge.factors, float32(table))
    assert bridge.sample[13] == 0.0  # no slew residual left
    assert "AAC: table 1 accepted" in bridge.texts
    loads = [r for r in bridge.env.logger.records if r[0] == "AACF"]
    assert loads[-6][3][:2] == (1, 1) and np.float32(loads[-6][3][2:]).tolist() == np.float32(table[0]).tolist()


def test_each_update_moves_a_factor_by_at_most_the_slew_limit(hex_bridge):
    nominal = nominal_factor_table(hex_bridge.frame)
    table = nominal.copy()
    table[0, 0] = 0.5  # roll factor of motor 1: -0.25 -> 0.5
    hex_bridge.send(table, 1)
    history = []
    for _ in range(40):
        hex_bridge.tick()
        history.append(hex_bridge.factors[0, 0])
    steps = np.diff([-0.25, *history])
    assert steps.max() == pytest.approx(SLEW_PER_S * TICK_MS / 1000.0, rel=1e-9)
    assert history[-1] == 0.5 and len([s for s in steps if s > 0]) == 30


def test_the_newest_of_several_queued_tables_wins(hex_bridge):
    first, second = oracle(hex_bridge.frame, 3, 0.8), oracle(hex_bridge.frame, 3, 0.6)
    hex_bridge.send(second, 7)
    hex_bridge.send(first, 6)
    hex_bridge.tick(40)
    np.testing.assert_array_equal(hex_bridge.factors, float32(second))
    assert hex_bridge.sample[7] == 7.0 and hex_bridge.refusals() == []


# ---------------------------------------------------------------- rejections


def _bad_values(bridge: Bridge, index: int, value: float) -> list[float]:
    values = list(nominal_factor_table(bridge.frame).T.ravel())
    values[index] = value
    return values


REJECTIONS = {
    "wrong motor count": (lambda b: {"count": 5}, "count"),
    "NaN factor": (lambda b: {"values": _bad_values(b, 2, float("nan"))}, "nonfinite"),
    "+Inf factor": (lambda b: {"values": _bad_values(b, 7, float("inf"))}, "nonfinite"),
    "-Inf throttle": (lambda b: {"values": _bad_values(b, 20, float("-inf"))}, "nonfinite"),
    "roll beyond +1": (lambda b: {"values": _bad_values(b, 0, 1.5)}, "range"),
    "yaw beyond -1": (lambda b: {"values": _bad_values(b, 13, -1.01)}, "range"),
    "throttle below 0": (lambda b: {"values": _bad_values(b, 18, -0.1)}, "range"),
    "throttle above 1": (lambda b: {"values": _bad_values(b, 23, 1.2)}, "range"),
    "too old": (lambda b: {"time_usec": b.samples[-1][0] - 300_000}, "time"),
    "from the future": (lambda b: {"time_usec": b.samples[-1][0] + 1_000_000}, "time"),
}


@pytest.mark.parametrize("case", list(REJECTIONS), ids=list(REJECTIONS))
def test_refused_tables_leave_the_factors_alone(hex_bridge, case):
    make, why = REJECTIONS[case]
    before = hex_bridge.factors
    hex_bridge.send(oracle(hex_bridge.frame), 1, **make(hex_bridge))
    hex_bridge.tick(30)
    np.testing.assert_array_equal(hex_bridge.factors, before)
    assert hex_bridge.refusals() == [(1, WHY[why])]
    assert hex_bridge.sample[7:9] == (0.0, 0.0) and hex_bridge.sample[14] == 1.0
    assert any(t.startswith("AAC: refused table 1: ") for t in hex_bridge.texts)


def test_a_foreign_debug_float_array_is_ignored(hex_bridge):
    hex_bridge.send(oracle(hex_bridge.frame), 1, name=b"OTHER")
    hex_bridge.tick(30)
    np.testing.assert_array_equal(hex_bridge.factors, nominal_factor_table(hex_bridge.frame))
    assert hex_bridge.refusals() == [] and hex_bridge.sample[7] == 0.0


@pytest.mark.parametrize("seq", [5, 4, 5 - 32768 + 65536, 0], ids=["repeated", "older", "half-way back", "zero"])
def test_stale_repeated_or_zero_sequence_numbers_are_refused(hex_bridge, seq):
    accepted = oracle(hex_bridge.frame, 3, 0.8)
    hex_bridge.send(accepted, 5)
    hex_bridge.tick(40)
    hex_bridge.send(oracle(hex_bridge.frame, 3, 0.6), seq)
    hex_bridge.tick(40)
    np.testing.assert_array_equal(hex_bridge.factors, float32(accepted))
    assert hex_bridge.refusals() == [(seq, WHY["seq"])] and hex_bridge.sample[7] == 5.0


def test_sequence_numbers_wrap_from_65535_to_1(hex_bridge):
    for seq in (30000, 60000, 65535):  # each less than half the circle ahead of the last
        hex_bridge.send(oracle(hex_bridge.frame, 3, 0.8), seq)
        hex_bridge.tick()
    table = oracle(hex_bridge.frame, 3, 0.6)
    hex_bridge.send(table, 1)
    hex_bridge.tick(40)
    np.testing.assert_array_equal(hex_bridge.factors, float32(table))
    assert hex_bridge.refusals() == [] and hex_bridge.sample[7] == 1.0


def test_a_truncated_message_struct_is_refused_as_malformed(hex_bridge):
    packet = hex_bridge.packet(oracle(hex_bridge.frame), 1)
    hex_bridge.env.mavlink.deliver(350, message_struct(packet)[:200], 0, hex_bridge.now_ms)
    hex_bridge.tick()
    assert hex_bridge.refusals() == [(0, WHY["header"])]


# ---------------------------------------------------------------- watchdog and errors


def test_watchdog_ramps_back_to_nominal_and_accepts_a_restarted_companion(hex_bridge):
    nominal = nominal_factor_table(hex_bridge.frame)
    table = float32(oracle(hex_bridge.frame))
    hex_bridge.send(table, 40)
    hex_bridge.tick(ticks_to_slew(nominal, table))
    accepted_ms = hex_bridge.now_ms - TICK_MS * ticks_to_slew(nominal, table) + TICK_MS
    np.testing.assert_array_equal(hex_bridge.factors, table)
    states = []
    while hex_bridge.now_ms < accepted_ms + TIMEOUT_MS + RAMP_MS + 50:
        hex_bridge.tick()
        states.append((hex_bridge.now_ms - accepted_ms, hex_bridge.sample[8], hex_bridge.factors.copy()))
    ramp = [(t, f) for t, s, f in states if s == 2.0]
    assert ramp[0][0] == TIMEOUT_MS + TICK_MS  # state 2 from the first tick past the timeout
    assert ramp[-1][0] == TIMEOUT_MS + RAMP_MS  # and back to 0 after RAMP_MS
    halfway = next(f for t, f in ramp if t == TIMEOUT_MS + TICK_MS + RAMP_MS // 2)
    np.testing.assert_allclose(halfway, table + 0.5 * (nominal - table), atol=1e-12)
    assert states[-1][1] == 0.0
    np.testing.assert_array_equal(hex_bridge.factors, nominal)
    assert hex_bridge.sample[7] == 0.0
    assert "AAC: no table 1000 ms, to nominal in 1000 ms" in hex_bridge.texts
    assert "AAC: nominal factors restored" in hex_bridge.texts
    hex_bridge.send(table, 1)  # a restarted companion counts from 1 again
    hex_bridge.tick()
    assert hex_bridge.sample[7:9] == (1.0, 1.0) and hex_bridge.refusals() == []


def test_after_the_watchdog_any_sequence_number_is_taken_again(hex_bridge):
    table = float32(oracle(hex_bridge.frame))
    hex_bridge.send(table, 40)
    hex_bridge.tick(TIMEOUT_MS // TICK_MS + RAMP_MS // TICK_MS + 5)
    assert hex_bridge.sample[7:9] == (0.0, 0.0)
    hex_bridge.send(table, 40000)  # a companion that went on counting while its link was down
    hex_bridge.tick()
    assert hex_bridge.sample[7:9] == (40000.0, 1.0) and hex_bridge.refusals() == []


def test_an_error_inside_the_update_leaves_the_complete_nominal_table_loaded(hex_bridge, monkeypatch):
    table = oracle(hex_bridge.frame)
    hex_bridge.send(table, 1)
    hex_bridge.tick(3)  # part-way through the slew
    assert not np.array_equal(hex_bridge.factors, nominal_factor_table(hex_bridge.frame))
    original = scripting.FactorTable.access
    calls = {"n": 0}

    def failing_access(self, column, name, *args):
        if column == 1:
            calls["n"] += 1
            if calls["n"] == 3:  # pitch of the third motor in the next fill: the work table is half written
                raise scripting.BindingError("injected failure")
        return original(self, column, name, *args)

    monkeypatch.setattr(scripting.FactorTable, "access", failing_access)
    loads = hex_bridge.env.motors_dynamic.loads
    hex_bridge.tick()
    np.testing.assert_array_equal(hex_bridge.factors, nominal_factor_table(hex_bridge.frame))
    assert hex_bridge.env.motors_dynamic.loads == loads + 1  # the nominal table, not the half-written one
    assert any(t.startswith("AAC: nominal after error: ") and "injected failure" in t
               for t in hex_bridge.texts)
    assert hex_bridge.script.running
    monkeypatch.setattr(scripting.FactorTable, "access", original)
    hex_bridge.tick()
    assert hex_bridge.sample[7:9] == (0.0, 0.0)
    hex_bridge.send(table, 1)  # the error reset the sequence: the companion's next table is taken
    hex_bridge.tick(40)
    np.testing.assert_array_equal(hex_bridge.factors, float32(table))


def test_a_script_over_its_instruction_budget_is_stopped_as_ardupilot_does():
    bridge = Bridge(load_frame("hex_x"), budget=2000)
    bridge.tick()
    assert bridge.script.running  # boot (about 1150) and an idle tick fit in 2000
    for seq in range(1, 26):  # a full queue (about 3500 instructions to drain)
        bridge.send(oracle(bridge.frame), seq)
    bridge.now_ms += TICK_MS
    bridge.signals.time_us = bridge.now_ms * 1000
    bridge.script.run_due(bridge.now_ms)
    assert not bridge.script.running
    assert bridge.script.stop_reason == "aac_bridge.lua exceeded time limit (2000 instructions, SCR_VM_I_COUNT)"
    assert bridge.script.instruction_counts[-1] > 2000
    assert "Lua: aac_bridge.lua exceeded time limit" in [
        text for _, text in bridge.env.gcs.outbox]
    np.testing.assert_array_equal(bridge.factors, nominal_factor_table(bridge.frame))
    assert not bridge.script.run_due(bridge.now_ms + 1000)


# ---------------------------------------------------------------- instruction budget by frame size

INSTRUCTIONS: dict[str, dict[str, int]] = {}


@pytest.mark.parametrize("frame_name", ["quad_x", "hex_x", "octo_x", "dodeca_x"])
def test_worst_ticks_stay_inside_the_default_budget(frame_name):
    bridge = Bridge(frame_named(frame_name))
    boot = bridge.script.instruction_counts[0]
    bridge.tick(2)
    idle = bridge.script.instruction_counts[-1]
    frame = bridge.frame
    # a full queue: 24 refusals of every kind, then the newest valid table (slew + load + log)
    bad = [{"count": frame.motor_count + 1}, {"time_usec": 1}, {}, {"name": b"OTHER"}]
    for i in range(24):
        kind = bad[i % 4]
        seq = 1 if "count" not in kind and "time_usec" not in kind and "name" not in kind else 2 + i
        bridge.send(oracle(frame, 1, 0.7), seq, **kind)
    bridge.send(oracle(frame, 2, 0.5), 100)
    bridge.tick()
    full_queue = bridge.script.instruction_counts[-1]
    bridge.tick()
    slewing = bridge.script.instruction_counts[-1]
    # refused table with a bad value at the end: the whole check runs
    values = list(oracle(frame, 2, 0.5).T.ravel())
    values[-1] = 2.0
    bridge.send(oracle(frame), 101, values=values)
    bridge.tick()
    full_check = bridge.script.instruction_counts[-1]
    worst = max(bridge.script.instruction_counts)
    INSTRUCTIONS[frame_name] = {"boot": boot, "idle": idle, "full_queue": full_queue, "slewing": slewing,
                                "full_check": full_check}
    print(f"{frame_name}: {INSTRUCTIONS[frame_name]}")
    assert bridge.script.running and worst < scripting.SCR_VM_I_COUNT
    assert bridge.sample[7] == 100.0  # the valid one of the full queue was taken
