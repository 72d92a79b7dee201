"""companion --output ardupilot-lua against the stub's ArduPilot personality (separate processes, UDP).

The personality runs the shipped Lua bridge in Lua 5.3 (lupa) beside an ArduPilot-like 400 Hz
rate PID and matrix mixer; these tests check what the issue asks of the companion's end:
the demo's gap closed after the fault, no harm before it, replay of every table, and a
companion killed mid-flight.
"""

import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.bridge.ardupilot.install import install_script
from mixers.scenario import load_scenario

PYTHON = sys.executable
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
#: The bridge script's watchdog (aac_bridge.lua TIMEOUT_MS, RAMP_MS) and its 10 ms tick.
SCRIPT_TIMEOUT_S, SCRIPT_RAMP_S, SCRIPT_TICK_S = 1.0, 1.0, 0.01


@pytest.fixture(scope="module")
def ardupilot_demo(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ardupilot-demo")
    result = subprocess.run([PYTHON, "-m", "companion", "demo", "--autopilot", "ardupilot", "--json",
                             "--tlog", str(folder / "ap.tlog"), "--speedup", "4"],
                            capture_output=True, text=True, timeout=600, cwd=folder, env=ENV, check=False)
    assert result.returncode == 0, result.stderr
    return folder, json.loads(result.stdout)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_demo_adapted_closes_the_gap_after_the_fault_and_costs_nothing_before(ardupilot_demo):
    _, result = ardupilot_demo
    adapted, nominal, oracle = result["adapted"], result["nominal"], result["oracle"]
    # The fault matters (else there is no gap to close): measured nominal 0.292, oracle 0.165 rad/s.
    assert nominal["rms_after_fault_rad_s"] > 1.3 * oracle["rms_after_fault_rad_s"]
    gap = nominal["rms_after_fault_rad_s"] - oracle["rms_after_fault_rad_s"]
    closed = (nominal["rms_after_fault_rad_s"] - adapted["rms_after_fault_rad_s"]) / gap
    assert closed >= 0.7, result  # the issue's requirement; measured 0.875 (0.88 before the tables' low-pass)
    assert result["gap_closed"] == pytest.approx(closed, rel=1e-12)
    assert adapted["rms_before_fault_rad_s"] <= 1.1 * nominal["rms_before_fault_rad_s"], result
    # Nominal and oracle runs: the companion listened and sent nothing; the script loaded only its
    # boot table. Adapted: one table per 4 samples; the script loads nearly all (two tables that
    # reach it in one tick: only the newer is loaded; measured 999-1000 loads of 1000 tables).
    assert nominal["tables_sent"] == oracle["tables_sent"] == 0
    assert nominal["factor_loads"] == oracle["factor_loads"] == 1
    assert adapted["samples"] == 4000 and adapted["tables_sent"] == 1000
    assert adapted["factor_loads"] >= 0.95 * adapted["tables_sent"]


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_replay_of_the_demo_reproduces_every_table_bit_for_bit(ardupilot_demo):
    folder, result = ardupilot_demo
    # As the README says it: no --scenario, the log names the one it was flown with.
    replay = subprocess.run([PYTHON, "-m", "companion", "replay", result["adapted"]["tlog"], "--json"],
                            capture_output=True, text=True, timeout=300, cwd=folder, check=False)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    report = json.loads(replay.stdout)
    assert report["output"] == "ardupilot-lua"
    assert report["commands_recorded"] == report["commands_compared"] == result["adapted"]["tables_sent"]
    assert report["mismatches"] == 0


class Relay:
    """Loopback UDP relay between the stub and the companion that records what the stub sends,
    so the flight can still be watched after the companion is killed."""

    def __init__(self, companion_port):
        self.from_stub = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.from_stub.bind(("127.0.0.1", 0))
        self.to_companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_companion.bind(("127.0.0.1", 0))
        self.companion = ("127.0.0.1", companion_port)
        self.stub = None
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.samples = []  # (time_s, gyro, seq, state)
        self.texts = []  # (time of the last sample, text)
        self.tables = []  # time_usec of the AAC_MIX tables the companion sent
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @property
    def port(self):
        return self.from_stub.getsockname()[1]

    def _run(self):
        while not self._stop.is_set():
            ready, _, _ = select.select([self.from_stub, self.to_companion], [], [], 0.1)
            for sock in ready:
                data, address = sock.recvfrom(65535)
                if sock is self.from_stub:
                    self.stub = address
                    self.to_companion.sendto(data, self.companion)
                    self._record(data)
                elif self.stub is not None:
                    self.from_stub.sendto(data, self.stub)
                    for msg in self.parser.parse_buffer(data) or []:
                        if msg.get_type() == "DEBUG_FLOAT_ARRAY" and msg.name == "AAC_MIX":
                            with self.lock:
                                self.tables.append(msg.time_usec)

    def _record(self, data):
        for msg in self.parser.parse_buffer(data) or []:
            with self.lock:
                if msg.get_type() == "DEBUG_FLOAT_ARRAY" and msg.name == "AAC_SAMP":
                    self.samples.append((msg.time_usec * 1e-6, msg.data[0:3], int(msg.data[7]), int(msg.data[8])))
                elif msg.get_type() == "STATUSTEXT":
                    self.texts.append((self.samples[-1][0] if self.samples else 0.0, msg.text))

    def wait_for_time(self, t_s, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if self.samples and self.samples[-1][0] >= t_s:
                    return
            self._stop.wait(0.05)  # polling our own recorder, not waiting for a peer
        raise AssertionError(f"no sample at {t_s} s within {timeout_s} s")

    def close(self):
        self._stop.set()
        self.thread.join(timeout=5)
        self.from_stub.close()
        self.to_companion.close()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_companion_killed_mid_flight_script_returns_to_nominal_and_vehicle_flies_on(processes, tmp_path):
    scenario = load_scenario("ardupilot_hex_fault")
    scripts = tmp_path / "scripts"
    install_script(scripts, scenario.frame)
    kill_at_s, duration_s = 25.0, 30.0
    companion = subprocess.Popen(
        [PYTHON, "-m", "companion", "run", "--output", "ardupilot-lua", "--scenario", "ardupilot_hex_fault",
         "--connect", "udpin://127.0.0.1:0"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=ENV)
    relay = stub = None
    try:
        port = int(processes.wait_for_line(companion, "listening on ").rsplit(":", 1)[1])
        relay = Relay(port)
        stub = subprocess.Popen(
            [PYTHON, "-m", "sitl_stub", "--autopilot", "ardupilot", "--scenario", "ardupilot_hex_fault",
             "--connect", f"udpout://127.0.0.1:{relay.port}", "--scripts-dir", str(scripts), "--speedup", "4",
             "--duration", repr(duration_s)], stdout=subprocess.PIPE, text=True, env=ENV)
        relay.wait_for_time(kill_at_s, timeout_s=120)
        companion.send_signal(signal.SIGKILL)
        companion.wait(timeout=10)
        stdout, _ = stub.communicate(timeout=120)
        assert stub.returncode == 0
        # The stub has flown to the end; on a loaded machine its last datagrams may still wait in the relay's socket.
        relay.wait_for_time(duration_s - 0.05, timeout_s=10)
    finally:
        if stub is not None:
            processes.stop(stub)
        processes.stop(companion)
        if relay is not None:
            relay.close()
    summary = json.loads(next(line for line in stdout.splitlines() if line.startswith("sitl-stub: summary "))
                         .split("sitl-stub: summary ", 1)[1])
    samples, texts = relay.samples, relay.texts
    last_table_s = max(relay.tables) * 1e-6
    assert kill_at_s - 0.5 < last_table_s < kill_at_s + 0.5
    adapted_until = max(t for t, _, _, state in samples if state == 1)
    nominal_from = min(t for t, _, seq, state in samples if t > last_table_s and state == 0 and seq == 0)
    # The script's stated times: no valid table for 1 s, then a 1 s ramp (plus the freshness of the
    # last table and one tick of slack each).
    # In whole microseconds, as the messages carry them: a gap of exactly three ticks' slack is
    # 2.0300000000000011 s as a float difference, over 1.0 + 1.0 + 0.03.
    gap_us = round((nominal_from - last_table_s) * 1e6)
    assert gap_us <= round((SCRIPT_TIMEOUT_S + SCRIPT_RAMP_S + 3 * SCRIPT_TICK_S) * 1e6)
    assert gap_us >= round((SCRIPT_TIMEOUT_S + SCRIPT_RAMP_S - 3 * SCRIPT_TICK_S) * 1e6)
    assert adapted_until == pytest.approx(last_table_s + SCRIPT_TIMEOUT_S, abs=3 * SCRIPT_TICK_S)
    assert any(text.startswith("AAC: no table") and "to nominal in" in text for _, text in texts)  # the script says so
    assert any("nominal factors restored" in text for _, text in texts)
    # It flies on: samples to the end, rates bounded by those flown while adapted (the square wave's
    # transients), and the personality's RMS after the fault finite.
    assert samples[-1][0] >= duration_s - 0.05
    peak = lambda rows: max(max(abs(v) for v in gyro) for _, gyro, _, _ in rows)  # noqa: E731
    before = [s for s in samples if 20.5 <= s[0] < kill_at_s]
    after = [s for s in samples if s[0] >= nominal_from]
    assert peak(after) <= 1.5 * peak(before)
    assert summary["rms_after_fault_rad_s"] < 1.0
