"""The ArduPilot personality: rate PID, mixer, the shipped script flying the vehicle, and end to end
over UDP with a separate ``sitl-stub --autopilot ardupilot`` process."""

import math
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from companion.bridge.ardupilot.install import render_script
from mixers.ardupilot import nominal_factor_table, oracle_factor_table
from mixers.geometry import load_frame
from mixers.scenario import load_scenario
from sitl_stub.ardupilot.control import RateGains, RatePid, mix
from sitl_stub.ardupilot.vehicle import ArduPilotConfig, ArduPilotVehicle

PYTHON = sys.executable

SCENARIO = "ardupilot_hex_fault"  # hex_x, square wave within authority, motor 3 at 60 % from t = 20 s


# ---------------------------------------------------------------- mixer and PID


def test_mixer_without_rate_demand_gives_every_motor_the_throttle():
    table = nominal_factor_table(load_frame("hex_x"))
    outputs, limits = mix(table, np.zeros(3), 0.4)
    np.testing.assert_allclose(outputs, 0.4, atol=1e-15)
    assert not limits.rpy.any() and not limits.throttle_upper


def test_mixer_adds_roll_with_the_factor_table():
    table = nominal_factor_table(load_frame("hex_x"))
    outputs, limits = mix(table, np.array([0.2, 0.0, 0.0]), 0.4)
    np.testing.assert_allclose(outputs, 0.4 + 0.2 * table[:, 0], atol=1e-15)
    assert not limits.rpy.any()


def test_mixer_scales_roll_pitch_yaw_to_fit_and_flags_the_limits():
    table = nominal_factor_table(load_frame("hex_x"))
    outputs, limits = mix(table, np.array([1.5, 1.0, 0.0]), 0.4)
    assert outputs.min() == pytest.approx(0.0, abs=1e-12) and outputs.max() <= 1.0
    assert limits.rpy.all()
    # scaled, not clipped: the outputs still follow roll 1.5 : pitch 1.0, with a scale below 1
    rpy = 1.5 * table[:, 0] + 1.0 * table[:, 1]
    ratio = (outputs - outputs.mean()) / (rpy - rpy.mean())
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)
    assert 0.0 < ratio[0] < 1.0


def test_mixer_limits_yaw_to_the_room_left():
    table = nominal_factor_table(load_frame("hex_x"))
    outputs, limits = mix(table, np.array([0.0, 0.0, 2.0]), 0.5)
    assert limits.rpy[2] and outputs.max() <= 1.0 and outputs.min() >= 0.0


def test_pid_integrator_stops_at_imax_and_is_held_while_the_mixer_is_limited():
    gains = RateGains(p=0.1, i=1.0, d=0.0, imax=0.2, filt_t_hz=0.0, filt_d_hz=0.0)
    pid = RatePid((gains, gains, gains))
    for _ in range(400):
        out, _ = pid.update(np.array([1.0, 1.0, -1.0]), np.zeros(3), 0.0025, np.zeros(3, dtype=bool))
    np.testing.assert_allclose(pid.integrator, [0.2, 0.2, -0.2])
    np.testing.assert_allclose(out, [0.3, 0.3, -0.3])
    pid = RatePid((gains, gains, gains))
    for _ in range(10):
        pid.update(np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.0025, np.array([True, False, False]))
    assert pid.integrator[0] == 0.0  # limited: the integrator may not grow in the error's direction


# ---------------------------------------------------------------- the personality in process


def _vehicle(oracle: bool = False) -> ArduPilotVehicle:
    scenario = load_scenario(SCENARIO)
    config = ArduPilotConfig(scripts=(("aac_bridge.lua", render_script(scenario.frame)),), oracle=oracle)
    return ArduPilotVehicle(scenario, config)


def test_heartbeat_is_ardupilots_and_the_script_streams_samples():
    vehicle = _vehicle()
    heartbeat = vehicle.heartbeat()
    assert heartbeat.autopilot == apm.MAV_AUTOPILOT_ARDUPILOTMEGA and heartbeat.type == apm.MAV_TYPE_HEXAROTOR
    assert heartbeat.base_mode & apm.MAV_MODE_FLAG_SAFETY_ARMED and heartbeat.custom_mode == 1  # ACRO
    samples = []
    for _ in range(400):
        samples += [m for m in vehicle.step() if m.get_type() == "DEBUG_FLOAT_ARRAY"]
    assert len(samples) == 100  # one per 10 ms script tick
    assert {m.name for m in samples} == {"AAC_SAMP"} and {m.array_id for m in samples} == {6}
    times = [m.time_usec for m in samples]
    assert times[1] - times[0] == 10_000 and times == sorted(times)
    assert vehicle.environment.motors_dynamic.initialised
    np.testing.assert_array_equal(vehicle.factor_table(), nominal_factor_table(vehicle.frame))


def _fly(vehicle: ArduPilotVehicle, seconds: float) -> dict:
    for _ in range(round(seconds * 400)):
        vehicle.step()
    return vehicle.statistics.as_dict()


@pytest.mark.slow
def test_oracle_table_beats_the_nominal_one_after_the_fault():
    nominal = _fly(_vehicle(), 40.0)
    oracle = _fly(_vehicle(oracle=True), 40.0)
    print(f"nominal {nominal}, oracle {oracle}")
    # identical before the fault (the oracle of an intact vehicle is the nominal table)
    assert oracle["rms_before_fault_rad_s"] == pytest.approx(nominal["rms_before_fault_rad_s"], rel=1e-9)
    # measured: oracle 0.55-0.6 of nominal after a 40 % loss with ArduPilot's default gains
    assert oracle["rms_after_fault_rad_s"] < 0.75 * nominal["rms_after_fault_rad_s"]
    assert nominal["rms_after_fault_rad_s"] > 1.3 * nominal["rms_before_fault_rad_s"]


# ---------------------------------------------------------------- end to end over UDP


class Peer:
    """The test's MAVLink end on a UDP socket: a companion that knows the oracle table."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.address = ("127.0.0.1", port)
        self.mav = apm.MAVLink(None, srcSystem=1, srcComponent=191)
        self.mav.robust_parsing = True
        self.last_sample = None
        self.samples: list = []  # (time_s, data)
        self.errors: list = []  # (time_s, |desired - achieved|^2 summed over axes)
        self.texts: list[str] = []
        self._pid: dict[int, float] = {}

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.address)

    def heartbeat(self) -> None:
        self.send(apm.MAVLink_heartbeat_message(apm.MAV_TYPE_ONBOARD_CONTROLLER, apm.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def send_table(self, table: np.ndarray, seq: int) -> None:
        data = [float(table.shape[0]), *table.T.ravel().tolist()]
        self.send(apm.MAVLink_debug_float_array_message(self.last_sample.time_usec, b"AAC_MIX", seq,
                                                        data + [0.0] * (58 - len(data))))

    def receive(self) -> None:
        data = self.sock.recv(65536)
        for msg in self.mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "DEBUG_FLOAT_ARRAY" and msg.name == "AAC_SAMP":
                self.last_sample = msg
                self.samples.append((msg.time_usec * 1e-6, list(msg.data)))
            elif kind == "PID_TUNING":
                self._pid[msg.axis] = (msg.desired - msg.achieved) ** 2
                if msg.axis == 3 and self.last_sample is not None:
                    self.errors.append((self.last_sample.time_usec * 1e-6, sum(self._pid.values())))
            elif kind == "STATUSTEXT":
                self.texts.append(msg.text)

    @property
    def time_s(self) -> float:
        return self.last_sample.time_usec * 1e-6 if self.last_sample is not None else 0.0

    def rms(self, start_s: float, end_s: float) -> float:
        values = [e for t, e in self.errors if start_s <= t < end_s]
        assert len(values) > 100
        return math.sqrt(sum(values) / len(values))


@pytest.mark.slow
def test_end_to_end_tables_over_udp_change_the_rate_error_and_the_watchdog_returns_to_nominal(tmp_path, processes):
    scenario = load_scenario(SCENARIO)
    frame = scenario.frame
    subprocess.run([PYTHON, "-m", "companion", "bridge", "ardupilot", "--install", str(tmp_path), "--scenario",
                    SCENARIO], check=True, capture_output=True, timeout=60)
    stub = subprocess.Popen(
        [PYTHON, "-m", "sitl_stub", "--autopilot", "ardupilot", "--scenario", SCENARIO, "--scripts-dir", str(tmp_path),
         "--connect", "udpin://127.0.0.1:0", "--speedup", "3", "--duration", "46"],
        stdout=subprocess.PIPE, text=True)
    try:
        port = int(processes.wait_for_line(stub, "listening on udpin://127.0.0.1:", timeout_s=30))
        peer = Peer(port)
        lam = np.ones(frame.motor_count)
        lam[2] = 0.6
        oracle = oracle_factor_table(frame, lam)
        seq, loaded_at, watchdog_states = 0, None, []
        deadline = time.monotonic() + 120
        next_table_s = 30.0
        while peer.time_s < 45.5 and time.monotonic() < deadline:
            if peer.time_s < 40.0:
                peer.heartbeat()
            try:
                peer.receive()
            except TimeoutError:
                continue
            now = peer.time_s
            if 30.0 <= now < 40.0 and now >= next_table_s:  # the companion's 25 Hz
                seq += 1
                peer.send_table(oracle, seq)
                next_table_s += 0.04
            data = peer.last_sample.data if peer.last_sample is not None else None
            if data is not None and loaded_at is None and data[7] >= 1.0 and data[8] == 1.0:
                loaded_at = now
            if data is not None and now >= 40.0:
                watchdog_states.append((now, data[7], data[8]))
    finally:
        code = processes.stop(stub)
        if "peer" in locals():
            peer.sock.close()
    assert code == 0
    assert loaded_at is not None and 30.0 <= loaded_at < 30.2  # seen loaded (data[7] seq, data[8] adapted)
    nominal_after = peer.rms(20.0, 30.0)  # nominal table after the fault
    oracle_after = peer.rms(30.5, 40.0)  # oracle table loaded (same square-wave phase content)
    print(f"before {peer.rms(10.0, 20.0):.4f} nominal after {nominal_after:.4f} oracle after {oracle_after:.4f}")
    assert oracle_after < 0.9 * nominal_after  # measured 0.79 (PID_TUNING target - achieved, 50 Hz)
    # peer gone at 40 s: timeout 1 s, ramp 1 s -> nominal (state 0, seq 0) by 42.02 s, samples keep coming
    ramping = [t for t, _, state in watchdog_states if state == 2.0]
    back = [t for t, s, state in watchdog_states if state == 0.0 and s == 0.0]
    assert ramping and 40.9 < ramping[0] < 41.2
    assert back and back[0] <= 42.1
    assert "AAC: nominal factors restored" in peer.texts
    assert watchdog_states[-1][0] > 45.0  # still flying, still sampled
    gyro = np.array([d[:3] for t, d in peer.samples if t > 43.0])
    assert np.abs(gyro).max() < 1.0  # rad/s: the square wave of 10 deg/s, no divergence
