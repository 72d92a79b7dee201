"""``companion bench``: every key of issue 12 with finite figures, counts that add up.

No timing asserts: the figures are only checked to exist, be finite and be consistent.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import ardupilotmega as ardupilot_mavlink
from pymavlink.dialects.v20 import common as mavlink

from companion.bench import latency
from companion.bench.allocator import bench_controller, bench_health_estimate, law_controller
from companion.bench.ardupilot_side import FakeArdupilot, table_refusal
from companion.bench.peers import FakeAutopilot, due_and_missed, percentile_us, reply_time_usec
from companion.bench.runner import format_table
from companion.bridge.ardupilot.install import install_script
from companion.outputs.ardupilot_lua import TABLE_EVERY_SAMPLES, table_payload
from mixers.allocation import AdaptiveAllocator, ArduPilotMatrixAllocator, Px4Allocator, WlsAllocator
from mixers.ardupilot import nominal_factor_table
from mixers.feedback import FEEDBACK_LAWS
from mixers.scenario import load_scenario

ALLOCATOR_SIZES = ("3x6", "4x6", "4x8", "6x12")
ALLOCATOR_KEYS = ("adaptive_us", "pinv_us", "floor_us")
STEP_KEYS = ("step_us", "peak_alloc_bytes")
#: A feedback law's row: with its autopilot's allocator, and with the adaptive allocation.
CONTROLLER_KEYS = (*STEP_KEYS, "adaptive_step_us", "adaptive_peak_alloc_bytes")
RATES = ("100", "250", "1000")
LOOP_KEYS = ("p50_us", "p99_us", "max_us", "missed", "cpu_percent", "echo_p50_us", "echo_p99_us",
             "echo_cpu_percent", "mavsdk_p50_us", "mavsdk_p99_us", "mavsdk_cpu_percent")
THRUST_KEYS = ("thrust_p50_us", "thrust_p99_us", "thrust_max_us", "thrust_missed", "thrust_cpu_percent")
ARDUPILOT_LUA_KEYS = ("ardupilot_lua_p50_us", "ardupilot_lua_p99_us", "ardupilot_lua_max_us", "ardupilot_lua_missed",
                      "ardupilot_lua_cpu_percent", "ardupilot_lua_answered")
PX4_DDS_RATES = ("100", "400")
PX4_DDS_KEYS = tuple(f"{prefix}{key}" for prefix in ("px4_139_", "px4_dds_")
                     for key in ("p50_us", "p99_us", "max_us", "missed", "cpu_percent"))
SIM_KEYS = ("linear_x_realtime", "rigid_body_x_realtime", "rigid_body_lockstep_x_realtime")


def encoded_command(time_usec: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    return mavlink.MAVLink_set_actuator_control_target_message(time_usec, 0, 1, 1, [0.0] * 8).pack(mav)


@pytest.mark.parametrize("time_usec", [0, 1, 1_000_000, 2**40 + 7])
def test_reply_time_usec_reads_the_field_pymavlink_wrote(time_usec: int) -> None:
    # time_usec = 0 with all-zero controls: MAVLink 2 trims the payload to one byte.
    assert reply_time_usec(encoded_command(time_usec)) == time_usec


def test_reply_time_usec_ignores_other_messages_and_junk() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    attitude = mavlink.MAVLink_attitude_message(1000, 0, 0, 0, 0, 0, 0).pack(mav)
    assert reply_time_usec(attitude) is None
    assert reply_time_usec(b"\xfd\x00") is None
    assert reply_time_usec(b"\xfe" + encoded_command(5)[1:]) is None


def test_percentile_is_nearest_rank_in_microseconds() -> None:
    values_ns = [1000 * k for k in range(1, 101)]  # 1..100 us
    assert percentile_us(values_ns, 0.50) == 50.0
    assert percentile_us(values_ns, 0.99) == 99.0
    assert percentile_us(values_ns, 1.0) == 100.0
    assert math.isnan(percentile_us([], 0.5))


def test_due_and_missed_follows_the_peers_count_of_every_fourth_sample() -> None:
    times = list(range(100, 120))  # samples 0..19; 0..7 before the measured window
    # Answered 3 (warm-up), then 7, 11, 15, 19: every due sample answered.
    assert due_and_missed(times, {103, 107, 111, 115, 119}, first=8, every=4) == (3, 0)
    # 15 not answered: one missed of three due.
    assert due_and_missed(times, {103, 107, 111, 119}, first=8, every=4) == (3, 1)
    # Sample 13 never reached the peer: its count moved and it answered 16, then 20 would be
    # next. 11 due and answered, 15 due and missed (the grid had not moved yet), 16 the new grid.
    assert due_and_missed(times, {103, 107, 111, 116}, first=8, every=4) == (3, 1)
    # Every sample due (PX4): the missed ones are the unanswered ones.
    assert due_and_missed(times, set(times) - {110, 112}, first=8, every=1) == (12, 2)


def test_due_and_missed_without_an_answer_before_the_window_starts_at_the_first_answer() -> None:
    times = list(range(10))
    assert due_and_missed(times, {6}, first=0, every=4) == (1, 0)
    assert due_and_missed(times, set(), first=0, every=4) == (0, 0)


def test_due_and_missed_counts_only_up_to_the_end_of_a_window() -> None:
    times = list(range(100, 120))
    answered = set(times) - {104, 115}
    assert due_and_missed(times, answered, first=2, every=1, end=10) == (8, 1)  # 104 in, 115 after
    assert due_and_missed(times, answered, first=10, every=1) == (10, 1)
    assert due_and_missed(times, {103, 107, 111, 115}, first=4, every=4, end=12) == (2, 0)  # 107, 111


def test_autopilot_clock_catches_up_with_the_wall_time_waited_since_its_last_sample() -> None:
    autopilot = FakeAutopilot(("127.0.0.1", 9), 100.0)  # the discard port: nothing listens
    try:
        autopilot.catch_up_clock()  # nothing sent yet: nothing to catch up
        assert autopilot.sample_ms == 1000.0
        autopilot._send_sample(measured=False)
        assert autopilot.sample_ms == 1010.0
        autopilot.catch_up_clock()  # on schedule (well within a period): no jump
        assert 1010.0 <= autopilot.sample_ms < 1010.0 + 5.0
        autopilot.last_sample_s = time.perf_counter() - 0.5  # half a second without a sample
        before = autopilot.sample_ms
        autopilot.catch_up_clock()
        # The next sample is stamped 0.5 s after the last one: 10 ms of it the period already added.
        assert 490.0 <= autopilot.sample_ms - before < 490.0 + 50.0
    finally:
        autopilot.close()


class _RecordingEcho:
    """A peer in this process: answers each ATTITUDE with a #139 carrying its time and records
    (arrival time, message type, time_boot_ms) of everything that reaches it."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.arrivals: list[tuple[float, str, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        while not self._stop.is_set():
            if not select.select([self.sock], [], [], 0.05)[0]:
                continue
            data, sender = self.sock.recvfrom(2048)
            now = time.perf_counter()
            for msg in parser.parse_buffer(data) or []:
                self.arrivals.append((now, msg.get_type(), getattr(msg, "time_boot_ms", -1)))
                if msg.get_type() == "ATTITUDE":
                    self.sock.sendto(encoded_command(msg.time_boot_ms * 1000), sender)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.sock.close()


@pytest.mark.parametrize(("arguments", "said"), [
    (["--target", "127.0.0.1:9"], "needs a --watch-pid for each --target"),
    (["--target", "127.0.0.1:9", "--watch-pid", "1", "--target", "127.0.0.1:10"], "found 2 --target and 1 --watch-pid"),
    (["--watch-pid", "1"], "found 0 --target"),
    (["--target", "127.0.0.1:9", "--watch-pid", "1", "--rounds", "0"],
     "--rounds: expected 1 to --samples (1000), found 0"),
    (["--target", "127.0.0.1:9", "--watch-pid", "1", "--samples", "3", "--rounds", "4"], "found 4"),
])
def test_autopilot_refuses_targets_without_their_pids_and_impossible_rounds(arguments: list[str], said: str) -> None:
    done = subprocess.run([sys.executable, "-m", "companion.bench.peers", "autopilot", *arguments],
                          capture_output=True, text=True, timeout=30, check=False)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.count("\n") == 1 and said in done.stderr, done.stderr


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_autopilot_against_several_peers_gives_them_turns_and_each_its_own_figures() -> None:
    rate_hz, samples, rounds, warmup = 100.0, 300, 2, 50  # windows of 2 s: 50 warm-up + 150 measured
    peers = [_RecordingEcho(), _RecordingEcho()]
    targets = [arg for peer in peers for arg in ("--target", f"127.0.0.1:{peer.port}", "--watch-pid", str(os.getpid()))]
    try:
        done = subprocess.run(
            [sys.executable, "-m", "companion.bench.peers", "autopilot", *targets,
             "--rate-hz", str(rate_hz), "--samples", str(samples), "--warmup", str(warmup), "--rounds", str(rounds)],
            capture_output=True, text=True, timeout=50, check=False)
    finally:
        for peer in peers:
            peer.close()
    assert done.returncode == 0, done.stderr
    results = json.loads(done.stdout.splitlines()[-1])["peers"]
    assert len(results) == 2
    for result in results:
        assert (result["samples"], result["due"], result["answered"], result["missed"]) == (samples,) * 3 + (0,)
        # An answer to the last warm-up sample may come inside the window: one more #139 a window.
        assert result["windows"] == rounds and samples <= result["replies_139"] <= samples + rounds
        # Its own windows' wall time (3 s of samples), not the run's (the other's windows too: 6 s more).
        assert result["wall_s"] == pytest.approx(samples / rate_hz, rel=0.5)

    # Turns: the ATTITUDE streams alternate, handshakes first (A B), then a window each per round.
    attitudes = sorted((t, index) for index, peer in enumerate(peers)
                       for t, kind, _ in peer.arrivals if kind == "ATTITUDE")
    turns = [index for k, (_, index) in enumerate(attitudes) if k == 0 or attitudes[k - 1][1] != index]
    assert turns == [0, 1] * (rounds + 1)
    for index, peer in enumerate(peers):
        stream = [(t, ms) for t, kind, ms in peer.arrivals if kind == "ATTITUDE"]
        # The clock jumps by the wall time waited for a turn (the other's 2 s window), as a
        # real autopilot's would across a telemetry gap.
        jumps = [(t1 - t0, (ms1 - ms0) * 1e-3) for (t0, ms0), (t1, ms1) in itertools.pairwise(stream)
                 if t1 - t0 > 1.0]
        assert len(jumps) == rounds - 1 + index  # B also waited for A's first window
        for wall_s, clock_s in jumps:
            assert clock_s == pytest.approx(wall_s, abs=0.05)  # delivery jitter; without the jump: 2 s off
        # A peer waiting for its turn still gets its 1 Hz heartbeat.
        beats = [t for t, kind, _ in peer.arrivals if kind == "HEARTBEAT"]
        assert max(b - a for a, b in itertools.pairwise(beats)) < 1.3


NOMINAL_HEX = nominal_factor_table(load_scenario("ardupilot_hex_fault").frame)


@pytest.mark.parametrize(("change", "why"), [
    ({}, None),
    ({"count": 4}, "motor count"),
    ({"sequence": 0}, "old sequence"),
    ({"sequence": 5, "last": 5}, "old sequence"),
    ({"sequence": 1, "last": 65535}, None),  # wraps 65535 -> 1
    ({"age_us": 200_001}, "stale time"),
    ({"age_us": -1}, "stale time"),
    ({"factor": (0, 0, math.nan)}, "non-finite"),
    ({"factor": (0, 0, 1.01)}, "out of range"),
    ({"factor": (0, 3, -0.01)}, "out of range"),  # throttle below 0
    ({"factor": (0, 3, 1.0)}, None),
])
def test_table_refusal_has_the_scripts_reasons(change: dict, why: str | None) -> None:
    table = NOMINAL_HEX.copy()
    if "factor" in change:
        motor, axis, value = change["factor"]
        table[motor, axis] = value
    data = table_payload(table)
    if "count" in change:
        data[0] = float(change["count"])
    assert table_refusal(tuple(data), 6, change.get("sequence", 7), change.get("last", 6),
                         change.get("age_us", 10_000)) == why


@pytest.fixture
def fake_ardupilot(tmp_path: Path) -> Iterator[FakeArdupilot]:
    """Only its packets are used: nothing is sent to the (discard) port."""
    autopilot = FakeArdupilot(("127.0.0.1", 9), 100.0, str(latency.ardupilot_scenario(tmp_path, 100.0)))
    yield autopilot
    autopilot.close()


def test_fake_ardupilot_reads_the_outputs_table_and_flies_it_from_the_next_tick(fake_ardupilot: FakeArdupilot) -> None:
    autopilot = fake_ardupilot
    mav = ardupilot_mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    table = NOMINAL_HEX.copy()
    table[:, :3] += 0.01  # the throttle column is at its upper limit 1 already
    first, key = autopilot.sample_packet()
    answer = ardupilot_mavlink.MAVLink_debug_float_array_message(key, b"AAC_MIX", 1, table_payload(table)).pack(mav)
    assert autopilot.read_answer(answer) == key
    decoder = ardupilot_mavlink.MAVLink(None)
    before = decoder.parse_char(first)
    after = decoder.parse_char(autopilot.sample_packet()[0])
    assert (before.data[7], before.data[8]) == (0.0, 0.0)  # nominal in force, state nominal
    assert (after.data[7], after.data[8], after.data[13], after.data[14]) == (1.0, 1.0, 0.0, 0.0)
    assert autopilot.report()["tables_accepted"] == 1
    assert autopilot.report()["flown_change_from_nominal_max"] == pytest.approx(0.01, abs=1e-6)  # float32


def test_fake_ardupilot_counts_a_refused_table_in_its_samples(fake_ardupilot: FakeArdupilot) -> None:
    autopilot = fake_ardupilot
    mav = ardupilot_mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    _, key = autopilot.sample_packet()
    stale = key - 300_000
    autopilot.read_answer(ardupilot_mavlink.MAVLink_debug_float_array_message(
        stale, b"AAC_MIX", 1, table_payload(NOMINAL_HEX)).pack(mav))
    sample = ardupilot_mavlink.MAVLink(None).parse_char(autopilot.sample_packet()[0])
    assert (sample.data[7], sample.data[14]) == (0.0, 1.0)
    assert autopilot.report()["tables_refused"]["stale time"] == 1


def test_fake_ardupilot_joins_statustext_chunks(fake_ardupilot: FakeArdupilot) -> None:
    autopilot = fake_ardupilot
    mav = ardupilot_mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    text = "companion: ArduPilot bridge answering, 6 motors, nominal table in force"
    for seq, start in enumerate(range(0, len(text), 50)):
        chunk = text[start:start + 50].encode()
        assert autopilot.read_answer(ardupilot_mavlink.MAVLink_statustext_message(6, chunk, 7, seq).pack(mav)) is None
    autopilot.read_answer(ardupilot_mavlink.MAVLink_statustext_message(6, b"short", 0, 0).pack(mav))
    assert autopilot.report()["texts"] == [text, "short"]


def test_bench_scenarios_allocate_thrust_and_degrade_the_ardupilot_vehicle(tmp_path: Path) -> None:
    thrust = load_scenario(latency.thrust_scenario(tmp_path, 250.0))
    assert thrust.allocation.axes == "moments_and_thrust" and thrust.rate_hz == 250.0
    ardupilot = load_scenario(latency.ardupilot_scenario(tmp_path, 1000.0))
    assert ardupilot.rate_hz == 1000.0 and not ardupilot.faults
    assert ardupilot.effectiveness.tolist() == latency.ARDUPILOT_EFFECTIVENESS


def test_fake_ardupilot_speaks_as_the_personality_running_the_shipped_script(
        tmp_path: Path, fake_ardupilot: FakeArdupilot) -> None:
    """The fake's HEARTBEAT and AAC_SAMP against those of sitl-stub --autopilot ardupilot, which
    runs aac_bridge.lua itself: same ids, fields and slots (values differ: other vehicles)."""
    scripts = tmp_path / "scripts"
    install_script(scripts, load_scenario("ardupilot_hex_fault").frame)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        stub = subprocess.Popen(
            [sys.executable, "-m", "sitl_stub", "--autopilot", "ardupilot", "--scenario", "ardupilot_hex_fault",
             "--connect", f"udpout://127.0.0.1:{sock.getsockname()[1]}", "--scripts-dir", str(scripts),
             "--duration", "20"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            real = first_heartbeat_and_sample(sock)
        finally:
            stub.terminate()
            stub.wait(timeout=15)
    autopilot = fake_ardupilot
    decoder = ardupilot_mavlink.MAVLink(None)
    fake = {"HEARTBEAT": decoder.parse_char(autopilot.heartbeat().pack(autopilot.mav)),
            "DEBUG_FLOAT_ARRAY": decoder.parse_char(autopilot.sample_packet()[0])}
    for name in ("HEARTBEAT", "DEBUG_FLOAT_ARRAY"):
        assert (fake[name].get_srcSystem(), fake[name].get_srcComponent()) == (
            real[name].get_srcSystem(), real[name].get_srcComponent())
    for field in ("type", "autopilot", "base_mode", "custom_mode", "system_status"):
        assert getattr(fake["HEARTBEAT"], field) == getattr(real["HEARTBEAT"], field), field
    fake_sample, real_sample = fake["DEBUG_FLOAT_ARRAY"], real["DEBUG_FLOAT_ARRAY"]
    assert (fake_sample.name, fake_sample.array_id) == (real_sample.name, real_sample.array_id) == ("AAC_SAMP", 6)
    fake_data, real_data = np.array(fake_sample.data), np.array(real_sample.data)
    assert np.array_equal(np.isnan(fake_data), np.isnan(real_data))  # desired rates 10..12
    assert np.array_equal(fake_data[7:9], real_data[7:9])  # at boot: nominal table (0), state nominal (0)
    assert np.array_equal(fake_data[13:], real_data[13:])  # residual, refusals, unused slots
    assert real_data[9] == pytest.approx(fake_data[9], abs=0.5)  # a_z about -g in hover


def first_heartbeat_and_sample(sock: socket.socket) -> dict:
    decoder = ardupilot_mavlink.MAVLink(None)
    found: dict = {}
    for _ in range(2000):
        if not select.select([sock], [], [], 30.0)[0]:
            break
        for msg in decoder.parse_buffer(sock.recv(4096)) or ():
            if msg.get_type() == "HEARTBEAT" or (msg.get_type() == "DEBUG_FLOAT_ARRAY" and msg.name == "AAC_SAMP"):
                found.setdefault(msg.get_type(), msg)
        if len(found) == 2:
            return found
    raise AssertionError(f"the personality sent no HEARTBEAT and AAC_SAMP: {sorted(found)}")


def run_against_fake_ardupilot(tmp_path: Path, processes, effectiveness: list[float]) -> dict:
    scenario = latency.ardupilot_scenario(tmp_path, 100.0)
    mapping = yaml.safe_load(scenario.read_text())
    mapping["effectiveness"] = effectiveness
    scenario.write_text(yaml.safe_dump(mapping))
    companion = subprocess.Popen([sys.executable, "-m", "companion", "run", "--output", "ardupilot-lua", "--scenario",
                                  str(scenario), "--connect", "udpin://127.0.0.1:0", "--duration", "60"],
                                 stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        port = int(processes.wait_for_line(companion, "listening on ").rsplit(":", 1)[1])
        done = subprocess.run([sys.executable, "-m", "companion.bench.peers", "autopilot-ardupilot", "--target",
                               f"127.0.0.1:{port}", "--rate-hz", "100", "--samples", "200", "--warmup", "50",
                               "--watch-pid", str(companion.pid), "--scenario", str(scenario)],
                              capture_output=True, text=True, timeout=60, check=False)
    finally:
        processes.stop(companion)
    assert done.returncode == 0, done.stderr
    (result,) = json.loads(done.stdout.splitlines()[-1])["peers"]
    return result


@pytest.mark.timeout(120)
def test_ardupilot_lua_figure_times_tables_the_script_takes_and_that_learn_the_weak_motor(tmp_path: Path,
                                                                                         processes) -> None:
    weak = run_against_fake_ardupilot(tmp_path, processes, latency.ARDUPILOT_EFFECTIVENESS)
    # One table per TABLE_EVERY_SAMPLES samples: 50 of 200 due (51 if a lost sample moved the grid).
    assert weak["due"] in (200 // TABLE_EVERY_SAMPLES, 200 // TABLE_EVERY_SAMPLES + 1)
    assert weak["answered"] + weak["missed"] == weak["due"] and weak["answered"] > 0.9 * weak["due"]
    assert math.isfinite(weak["p50_us"]) and weak["p50_us"] <= weak["p99_us"] <= weak["max_us"]
    # None refused but for age: a table older than 200 ms is, after the VM stalls (4-270 ms, a
    # few times a minute); such stalls are rare, not a protocol fault.
    refused = weak["tables_refused"]
    assert {why for why, count in refused.items() if count} <= {"stale time"}, refused
    assert refused["stale time"] <= 0.05 * weak["tables_accepted"], refused
    assert weak["tables_accepted"] >= weak["answered"] and weak["flown_sequence"] == weak["tables_accepted"]
    assert "companion: ArduPilot bridge answering, 6 motors, nominal table in force" in weak["texts"]
    assert not any("refused" in text for text in weak["texts"])
    # Learnt: motor 3 at 60 % moved the flown table (measured 0.32 after 2.5 s); an intact
    # vehicle leaves it nominal (measured 4e-10).
    assert weak["flown_change_from_nominal_max"] > 0.1
    intact = run_against_fake_ardupilot(tmp_path, processes, [1.0] * 6)
    assert intact["tables_accepted"] > 0 and intact["flown_change_from_nominal_max"] < 1e-3


def results_with_1khz(ours: tuple[float, float], echo: tuple[float, float], mavsdk: tuple[float, float]) -> dict:
    """A bench result with every key the table prints; (p50 us, CPU %) of the three compared rows."""
    row: dict = {"samples": 60000, "compared_windows": 12, "mavsdk_set_actuator_control_on_wire_percent": 0.04,
                 "ardupilot_lua_answered": 15000, "ardupilot_lua_due": 15000, "ardupilot_lua_tables_accepted": 15125,
                 "ardupilot_lua_tables_refused": 0, "ardupilot_lua_flown_change_from_nominal_max": 0.318}
    for prefix, (p50_us, cpu_percent) in (("", ours), ("echo_", echo), ("mavsdk_", mavsdk), ("thrust_", ours),
                                          ("ardupilot_lua_", ours), ("mavsdk_asyncio_", mavsdk)):
        row.update({f"{prefix}p50_us": p50_us, f"{prefix}p99_us": 2.0 * p50_us, f"{prefix}max_us": 10.0 * p50_us,
                    f"{prefix}missed": 0, f"{prefix}cpu_percent": cpu_percent})
    health = {"samples": 24000, "health_rate_hz": 50.0, "compared_windows": 12, "p99_added_us": 3.5}
    for what, (p50_us, cpu_percent) in (("on", ours), ("off", ours)):
        health.update({f"{what}_p50_us": p50_us, f"{what}_p90_us": 1.5 * p50_us, f"{what}_p99_us": 2.0 * p50_us,
                       f"{what}_max_us": 10.0 * p50_us,
                       f"{what}_missed": 0, f"{what}_cpu_percent": cpu_percent})
    return {"allocator": {"3x6": {"adaptive_us": 6.1, "pinv_us": 3.2, "floor_us": 0.7}},
            "controller": {"px4_rate": {"step_us": 27.0, "peak_alloc_bytes": 1928.0, "adaptive_step_us": 93.5,
                                        "adaptive_peak_alloc_bytes": 2520.0}},
            "health_estimate": {"step_us": 61.5, "peak_alloc_bytes": 5120.0}, "loop": {"1000": row},
            "health": {"400": health},
            "sim": dict.fromkeys((*SIM_KEYS, "rigid_body_lockstep_echo_x_realtime"), 50.0),
            "machine": {"cpu_model": "cpu", "platform": "linux", "cpu_count": 2, "load_average_1min": 0.1,
                        "python": "3.11.7", "duration_s": 1342.0}}


def test_table_prints_the_added_figures_and_the_ratios_the_targets_compare() -> None:
    table = format_table(results_with_1khz(ours=(68.0, 5.07), echo=(59.8, 3.40), mavsdk=(132.6, 10.87)))
    assert "  px4_rate" in table and "px4   27.0            1928" in table  # the law, its allocator, step, bytes
    assert "adaptive   93.5            2520" in table  # and behind the adaptive allocation
    assert "  health estimate (EFF_i, per sample)               -   61.5            5120" in table
    assert "    health at 50 Hz                    68      102      136      680       0   5.1" in table
    assert "    p99 added by health: 3.5 us" in table
    assert "added over the echo: p50 8.2 us (MAVSDK 72.8 us), p99 16.4 us, CPU 1.7 % (MAVSDK 7.5 %)" in table
    assert "ours over MAVSDK's: added p50 0.11, added CPU 0.22" in table  # 8.2 / 72.8, 1.67 / 7.47
    # Ours at the echo's median prints as a small difference, never as "-0".
    table = format_table(results_with_1khz(ours=(80.6, 6.73), echo=(81.1, 4.67), mavsdk=(161.4, 13.78)))
    assert "p50 -0.5 us (MAVSDK 80.3 us)" in table and "added p50 -0.01, added CPU 0.23" in table
    table = format_table(results_with_1khz(ours=(80.0, 6.0), echo=(81.0, 5.0), mavsdk=(79.0, 4.0)))
    assert "added p50 n/a (MAVSDK added none), added CPU n/a (MAVSDK added none)" in table


def test_table_prints_the_px4_dds_rows_of_a_rate_that_has_only_them() -> None:
    results = results_with_1khz(ours=(68.0, 5.07), echo=(59.8, 3.40), mavsdk=(132.6, 10.87))
    results["loop"]["400"] = {"px4_dds_samples": 24000, "px4_139_p50_us": 90.0, "px4_139_p99_us": 200.0,
                              "px4_139_max_us": 900.0, "px4_139_missed": 0, "px4_139_cpu_percent": 20.0,
                              "px4_dds_p50_us": 240.5, "px4_dds_p99_us": 610.0, "px4_dds_max_us": 2000.0,
                              "px4_dds_missed": 3, "px4_dds_cpu_percent": 26.5, "px4_dds_added_p50_us": 150.5,
                              "px4_dds_added_p99_us": 410.0, "px4_dds_added_cpu_percent": 6.5}
    table = format_table(results)
    assert "  400 Hz, px4_hover_fault, 24000 samples" in table
    assert "    companion run, px4-dds            240      610     2000       3  26.5" in table
    assert "px4-dds added over #139: p50 150.5 us, p99 410.0 us, CPU 6.5 %" in table


@pytest.mark.parametrize("name", list(FEEDBACK_LAWS))
def test_controller_step_of_every_feedback_law_has_its_figures(name: str) -> None:
    row = bench_controller(name, calls=20)
    assert set(row) == set(CONTROLLER_KEYS)
    assert all(isinstance(value, float) and math.isfinite(value) and value > 0.0 for value in row.values())


#: The allocator class each law's baseline row is timed behind (docs/baselines.md, the registry's pairs).
OWN_ALLOCATOR = {"reference_model": AdaptiveAllocator, "px4_rate": Px4Allocator,
                 "ardupilot_rate": ArduPilotMatrixAllocator, "indi": WlsAllocator, "indi_on_demand": WlsAllocator}


@pytest.mark.parametrize("name", list(FEEDBACK_LAWS))
def test_each_law_is_timed_behind_its_autopilots_allocator_and_behind_the_adaptive_one(name: str) -> None:
    assert type(law_controller(name, FEEDBACK_LAWS[name].allocator).allocator) is OWN_ALLOCATOR[name]
    assert type(law_controller(name, "adaptive").allocator) is AdaptiveAllocator


def test_health_estimate_step_has_its_figures() -> None:
    row = bench_health_estimate(calls=20)
    assert set(row) == set(STEP_KEYS)
    assert all(isinstance(value, float) and math.isfinite(value) and value > 0.0 for value in row.values())


def test_json_into_a_missing_directory_is_refused_before_running(tmp_path: Path) -> None:
    out = tmp_path / "missing" / "bench.json"
    done = subprocess.run([sys.executable, "-m", "companion", "bench", "--quick", "--json", str(out)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "--json" in done.stderr and "does not exist" in done.stderr
    assert not out.parent.exists()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_quick_bench_writes_every_key_with_finite_figures(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    done = subprocess.run([sys.executable, "-m", "companion", "bench", "--quick", "--json", str(out)],
                          capture_output=True, text=True, timeout=280, check=False)
    assert done.returncode == 0, done.stderr
    for label in ("companion run", "companion run, thrust axis", "companion run, ardupilot-lua", "bare echo"):
        assert f"    {label} " in done.stdout, label  # the table
    results = json.loads(out.read_text())

    assert set(results["allocator"]) == set(ALLOCATOR_SIZES)
    for size in ALLOCATOR_SIZES:
        for key in ALLOCATOR_KEYS:
            value = results["allocator"][size][key]
            assert isinstance(value, float) and math.isfinite(value) and value > 0.0, (size, key, value)

    assert set(results["controller"]) == set(FEEDBACK_LAWS)
    for name in FEEDBACK_LAWS:
        for key in CONTROLLER_KEYS:
            value = results["controller"][name][key]
            assert isinstance(value, float) and math.isfinite(value) and value > 0.0, (name, key, value)

    for key in STEP_KEYS:
        value = results["health_estimate"][key]
        assert isinstance(value, float) and math.isfinite(value) and value > 0.0, (key, value)

    assert set(results["loop"]) == set(RATES) | set(PX4_DDS_RATES)
    for rate in PX4_DDS_RATES:
        row = results["loop"][rate]
        for key in PX4_DDS_KEYS:
            assert isinstance(row[key], (int, float)) and math.isfinite(row[key]), (rate, key, row[key])
        assert row["px4_dds_samples"] == round(1.5 * int(rate))
        assert row["px4_dds_missed"] < row["px4_dds_samples"]
        assert row["px4_dds_added_p99_us"] == row["px4_dds_p99_us"] - row["px4_139_p99_us"]
        assert row["px4_dds_p50_us"] <= row["px4_dds_p99_us"] <= row["px4_dds_max_us"]
    for rate in RATES:
        row = results["loop"][rate]
        for key in LOOP_KEYS:
            assert isinstance(row[key], (int, float)) and math.isfinite(row[key]), (rate, key, row[key])
        samples = row["samples"]
        assert samples == round(1.5 * int(rate))  # --quick: 1.5 s per figure
        assert row["compared_windows"] == 1  # --quick: one turn each
        # Every #139 peer is due an answer to every sample: each is answered or counted missed, once.
        for prefix in ("", "echo_", "mavsdk_", "mavsdk_asyncio_", "thrust_"):
            assert row[f"{prefix}missed"] >= 0 and row[f"{prefix}answered"] >= 0, (rate, prefix)
            assert row[f"{prefix}answered"] + row[f"{prefix}missed"] == samples, (rate, prefix)
        for prefix in ("", "echo_", "mavsdk_", "mavsdk_asyncio_"):
            if row[f"{prefix}missed"] < samples:  # percentiles of what was answered, in order
                assert row[f"{prefix}p50_us"] <= row[f"{prefix}p99_us"] <= row[f"{prefix}max_us"]
        assert 0.0 <= row["mavsdk_set_actuator_control_on_wire_percent"] <= 100.0 + 1e-9
        for key in THRUST_KEYS + ARDUPILOT_LUA_KEYS:
            assert isinstance(row[key], (int, float)) and math.isfinite(row[key]), (rate, key, row[key])
        # One table per TABLE_EVERY_SAMPLES samples (one more if a lost sample moved the grid).
        assert row["ardupilot_lua_due"] in (samples // TABLE_EVERY_SAMPLES, samples // TABLE_EVERY_SAMPLES + 1)
        assert row["ardupilot_lua_answered"] + row["ardupilot_lua_missed"] == row["ardupilot_lua_due"]
        assert 0 < row["ardupilot_lua_answered"] <= row["ardupilot_lua_tables_accepted"]
        # The tables learnt motor 3 at 60 % (measured 0.31-0.32 from nominal after 2-2.5 s).
        assert row["ardupilot_lua_flown_change_from_nominal_max"] > 0.1
        for prefix in ("thrust_", "ardupilot_lua_"):
            assert row[f"{prefix}p50_us"] <= row[f"{prefix}p99_us"] <= row[f"{prefix}max_us"]

    row = results["health"]["400"]
    assert row["samples"] == 600 and row["health_rate_hz"] == 50.0 and row["compared_windows"] == 1
    for what in ("on", "off"):
        assert row[f"{what}_missed"] >= 0 and row[f"{what}_answered"] + row[f"{what}_missed"] == row["samples"]
        assert row[f"{what}_p50_us"] <= row[f"{what}_p90_us"] <= row[f"{what}_p99_us"] <= row[f"{what}_max_us"]
    assert row["p99_added_us"] == row["on_p99_us"] - row["off_p99_us"]

    assert set(SIM_KEYS) <= set(results["sim"])
    for key in SIM_KEYS:
        assert math.isfinite(results["sim"][key]) and results["sim"][key] > 0.0

    assert results["machine"]["fastcrc_used_by_pymavlink"] is True
