"""The output seam (companion.outputs): #139 beyond 8 motors, and the ardupilot-lua output
driven by a test-side matrix vehicle (no sockets here; test_ardupilot_peer.py has those)."""

import dataclasses
import json
import os
import select
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import ServiceConfig, config_from_mapping
from companion.loop import build_loop
from companion.outputs import OUTPUT_NAMES
from companion.outputs.ardupilot_lua import MAX_FACTOR_STEP, TABLE_EVERY_SAMPLES, table_from_payload
from mixers.ardupilot import nominal_factor_table
from mixers.errors import ConfigError, DesignError
from mixers.factor_adaptation import FACTOR_MAX, FACTOR_MIN, normalised_plant, output_effectiveness
from mixers.geometry import GRAVITY_M_S2, effectiveness_matrix, load_frame
from mixers.scenario import load_scenario, resolve_scenario_path


class Vehicle:
    """Builds what an autopilot (system 1, component 1) sends."""

    def __init__(self, autopilot=mavlink.MAV_AUTOPILOT_PX4):
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.autopilot = autopilot

    def stamp(self, msg):
        msg.pack(self.mav)
        return msg

    def heartbeat(self):
        return self.stamp(self.mav.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, self.autopilot, 0, 0,
                                                    mavlink.MAV_STATE_ACTIVE))

    def attitude(self, t_ms, p=0.0, q=0.0, r=0.0):
        return self.stamp(self.mav.attitude_encode(t_ms, 0, 0, 0, p, q, r))

    def aac_samp(self, time_usec, l, gyro, v, *, seq=0, state=0, a_z=float("nan"), residual=0.0):
        data = [0.0] * 58
        data[0:3] = gyro
        data[3:7] = v
        data[7], data[8], data[9] = float(seq), float(state), a_z
        data[10:13] = [float("nan")] * 3
        data[13] = residual
        return self.stamp(self.mav.debug_float_array_encode(time_usec, b"AAC_SAMP", l, data))


def dodecacopter(tmp_path):
    """A 12-rotor frame (rotors every 30 deg, alternating spin) and a scenario flying it."""
    rotors = [{"azimuth_deg": 15 + 30 * i, "spin": "ccw" if i % 2 == 0 else "cw"} for i in range(12)]
    frame = {"name": "dodeca_x", "inertia_kg_m2": [0.2, 0.2, 0.35], "mass_kg": 4.0, "arm_length_m": 0.5,
             "thrust_coefficient": 8.5e-6, "drag_coefficient": 1.36e-7, "max_rotor_speed_rad_s": 1000.0,
             "motor_time_constant_s": 0.03, "rotors": rotors}
    (tmp_path / "dodeca_x.yaml").write_text(yaml.safe_dump(frame))
    scenario = yaml.safe_load(load_scenario_text("square_fault"))
    scenario["vehicle"] = "dodeca_x.yaml"
    scenario.pop("effectiveness", None)
    scenario["faults"] = []
    path = tmp_path / "dodeca.yaml"
    path.write_text(yaml.safe_dump(scenario))
    return path


def load_scenario_text(name):
    return resolve_scenario_path(name).read_text()


def make_loop(scenario, **config):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    return build_loop(config_from_mapping(config), scenario, mav)


def test_outputs_and_default():
    assert OUTPUT_NAMES == ("px4-actuator-control", "ardupilot-lua", "px4-dds")
    assert ServiceConfig().output == "px4-actuator-control"
    with pytest.raises(ConfigError, match=r"config\.output: 'px4' is not one of px4-actuator-control, ardupilot-lua, "
                                          r"px4-dds"):
        config_from_mapping({"output": "px4"})


def test_output_is_announced_first():
    loop, _ = make_loop(load_scenario("paper"))
    assert loop.events[0] == (mavlink.MAV_SEVERITY_INFO, "companion: output px4-actuator-control")
    loop, _ = make_loop(load_scenario("ardupilot_hex_fault"), output="ardupilot-lua")
    assert loop.events[0][1] == "companion: output ardupilot-lua"


def test_twelve_rotors_go_out_in_two_consecutive_groups(tmp_path):
    scenario = load_scenario(dodecacopter(tmp_path))
    assert scenario.frame.motor_count == 12
    loop, design = make_loop(scenario, actuator_group=2)
    vehicle = Vehicle()
    loop.handle(vehicle.heartbeat(), 0.0)
    first, second = loop.handle(vehicle.attitude(0), 0.0)
    assert (first.group_mlx, second.group_mlx) == (2, 3)
    assert first.time_usec == second.time_usec == 0
    # The same step offline: hover plus (M^+ + 0) v_d(0), mapped to 0..1.
    controller = scenario.controller(design)
    output = controller.step(np.zeros(3), scenario.reference_samples()[0])
    expected = scenario.command_map().to_normalised(output.u, np.empty(12), output.speeds)
    sent = np.array(first.controls + second.controls[:4])
    assert_allclose(sent, expected, rtol=1e-7)  # float32 on the wire
    assert second.controls[4:] == [0.0] * 4
    assert not np.allclose(sent[8:], 0.0), "motors 9-12 are commanded, not left at 0"
    # Later samples keep working (today's crash was at the first sample).
    for k in range(1, 20):
        assert len(loop.handle(vehicle.attitude(100 * k, 0.001 * k), 0.1 * k)) == 2


def test_groups_beyond_255_are_refused_naming_the_key(tmp_path):
    scenario = load_scenario(dodecacopter(tmp_path))
    with pytest.raises(ConfigError, match="actuator_group: 255 leaves no room for the 2 consecutive groups"):
        make_loop(scenario, actuator_group=255)
    make_loop(scenario, actuator_group=254)


# --- ardupilot-lua -------------------------------------------------------------------------


def test_normalised_plant_of_hex_x():
    frame = load_frame("hex_x")
    F = nominal_factor_table(frame)
    plant = normalised_plant(frame, F, 0.01)
    assert_allclose(plant.M_n @ F, np.eye(4), rtol=0, atol=1e-12)
    G = output_effectiveness(frame)
    w2 = frame.max_rotor_speed_rad_s**2
    # Hand-derived: rotor 1 at azimuth 30 deg, 0.215 m: roll -y k_l w^2, specific force -k_l w^2 / m.
    assert_allclose(G[0, 0], -0.215 * 0.5 * 8.54858e-6 * w2, rtol=1e-12)
    assert_allclose(G[3], -8.54858e-6 * w2 / 1.5, rtol=1e-12)
    # Hover throttle from the thrust row: 6 k_l w^2 T = m g.
    assert_allclose(-GRAVITY_M_S2 / plant.D[3, 3], 1.5 * GRAVITY_M_S2 / (6 * 8.54858e-6 * w2), rtol=1e-12)
    assert_allclose(plant.eta0_max, 2.0 / (4.0 * np.linalg.eigvalsh(plant.M_n @ plant.M_n.T).max()), rtol=1e-15)
    assert_allclose(plant.D[:3, :3], effectiveness_matrix(frame) * w2 @ F[:, :3], rtol=1e-12)


def test_learning_rate_above_the_normalised_bound_is_refused(tmp_path):
    scenario = load_scenario("ardupilot_hex_fault")
    too_fast = dataclasses.replace(scenario, adaptation=dataclasses.replace(scenario.adaptation, eta0=0.5))
    with pytest.raises(DesignError, match=r"eta0: 0.5 must be > 0 and below the learning-rate bound \(19\) "
                                          r"eta0_max = 0.375 of the normalised design"):
        make_loop(too_fast, output="ardupilot-lua")


def test_ardupilot_lua_refusals_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match="reference_source: 'mavlink' cannot be used with output ardupilot-lua"):
        make_loop(load_scenario("ardupilot_hex_fault"), output="ardupilot-lua", reference_source="mavlink")
    rotors = [{"azimuth_deg": 360 / 16 * i, "spin": "ccw" if i % 2 == 0 else "cw"} for i in range(16)]
    frame = {"name": "hexadeca", "inertia_kg_m2": [0.2, 0.2, 0.35], "mass_kg": 4.0, "arm_length_m": 0.5,
             "thrust_coefficient": 8.5e-6, "drag_coefficient": 1.36e-7, "max_rotor_speed_rad_s": 1000.0,
             "motor_time_constant_s": 0.03, "rotors": rotors}
    (tmp_path / "hexadeca.yaml").write_text(yaml.safe_dump(frame))
    scenario = yaml.safe_load(load_scenario_text("ardupilot_hex_fault"))
    scenario["vehicle"] = "hexadeca.yaml"
    scenario.pop("effectiveness", None)
    scenario["faults"] = []
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(scenario))
    with pytest.raises(ConfigError, match=r"output: ardupilot-lua drives at most 12 motors .* 'hexadeca' has 16"):
        make_loop(load_scenario(tmp_path / "s.yaml"), output="ardupilot-lua")


class MatrixVehicle:
    """A test-side ArduPilot stand-in: rate PID at 400 Hz, matrix mixer, rigid-body rates, motor lag.

    Enough physics to check the companion's learning (the stub's personality is the real peer)."""

    def __init__(self, frame, effectiveness):
        self.frame = frame
        self.G = output_effectiveness(frame)
        self.J = frame.inertia_kg_m2
        self.lam = np.asarray(effectiveness, dtype=float)
        self.F = nominal_factor_table(frame)
        self.hover = -GRAVITY_M_S2 / (self.G[3] @ self.F[:, 3])
        self.w = np.zeros(3)
        self.c = self.F[:, 3] * self.hover
        self.integ = np.zeros(3)
        self.v = np.array([0.0, 0.0, 0.0, self.hover])
        self.a_z = -GRAVITY_M_S2

    def tick(self, r, dt=0.01, sub=4):
        """One 100 Hz script tick; returns the rate error at its end."""
        h = dt / sub
        gains = np.array([0.15, 0.15, 0.6])
        for _ in range(sub):
            e = r - self.w
            self.integ = np.clip(self.integ + e * h, -2.0, 2.0)
            self.v[:3] = np.clip(gains * e + gains / 10 * self.integ, -1.0, 1.0)
            command = np.clip(self.F @ self.v, 0.0, 1.0)
            self.c += (command - self.c) * (1.0 - np.exp(-h / self.frame.motor_time_constant_s))
            self.w = self.w + np.linalg.solve(self.J, (self.G[:3] * self.lam) @ self.c) * h
            self.a_z = float((self.G[3] * self.lam) @ self.c)
        return r - self.w


def fly(loop, vehicle_model, steps, *, load_tables=True):
    """Closed loop through ControlLoop.handle: samples in, AAC_MIX tables applied as the script would."""
    autopilot = Vehicle(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    loop.handle(autopilot.heartbeat(), 0.0)
    seq, tables, errors = 0, [], []
    for k in range(steps):
        t = 0.01 * (k + 1)
        r = np.deg2rad(30.0) * np.sign(np.sin(2 * np.pi * 0.25 * t + 1e-9)) * np.array([1.0, 1.0, 0.5])
        errors.append(np.linalg.norm(vehicle_model.tick(r)))
        sample = autopilot.aac_samp(round(t * 1e6), vehicle_model.F.shape[0], vehicle_model.w.tolist(),
                                    vehicle_model.v.tolist(), seq=seq, state=1 if seq else 0, a_z=vehicle_model.a_z)
        for msg in loop.handle(sample, t):
            tables.append((k, msg))
            if load_tables:
                vehicle_model.F = table_from_payload(np.asarray(msg.data, dtype=np.float32).tolist())
                seq = msg.array_id
    return np.array(errors), tables


def test_ardupilot_lua_tables_follow_the_protocol():
    scenario = load_scenario("ardupilot_hex_fault")
    loop, _ = make_loop(scenario, output="ardupilot-lua")
    lam = np.ones(6)
    lam[2] = 0.6
    model = MatrixVehicle(scenario.frame, lam)
    _, tables = fly(loop, model, 400)
    assert [k for k, _ in tables] == list(range(TABLE_EVERY_SAMPLES - 1, 400, TABLE_EVERY_SAMPLES))
    assert [msg.array_id for _, msg in tables] == list(range(1, len(tables) + 1))
    previous = nominal_factor_table(scenario.frame)
    for k, msg in tables:
        assert msg.name == "AAC_MIX" and msg.time_usec == round(0.01 * (k + 1) * 1e6)
        assert msg.data[0] == 6.0 and msg.data[25:] == [0.0] * 33
        table = table_from_payload(msg.data)
        assert np.all(table >= FACTOR_MIN) and np.all(table <= FACTOR_MAX)
        assert np.abs(table - previous).max() <= MAX_FACTOR_STEP + 2**-23  # + one float32 ulp of a factor near 1
        previous = table
    assert np.abs(previous - nominal_factor_table(scenario.frame)).max() > 0.05, "the table has moved"


def test_ardupilot_lua_closes_the_gap_on_a_weak_motor():
    """Motor 3 at 60 % from the start, soft rate gains, 30 deg/s square wave: over the last 15 s
    the adapted tables close at least 70 % of the RMS gap between nominal and oracle (the
    issue's requirement; measured here: nominal 0.637, oracle 0.334, adapted 0.329 rad/s, 1.02
    of the gap; 0.328 before the tables' low-pass)."""
    scenario = load_scenario("ardupilot_hex_fault")
    lam = np.ones(6)
    lam[2] = 0.6
    steps = 3000
    adapted, _ = fly(make_loop(scenario, output="ardupilot-lua")[0], MatrixVehicle(scenario.frame, lam), steps)
    nominal, none_sent = fly(make_loop(dataclasses.replace(
        scenario, adaptation=dataclasses.replace(scenario.adaptation, enabled=False)), output="ardupilot-lua")[0],
        MatrixVehicle(scenario.frame, lam), steps)
    assert none_sent == [], "adaptation disabled: the script keeps its nominal table"
    from mixers.ardupilot import oracle_factor_table

    oracle_model = MatrixVehicle(scenario.frame, lam)
    oracle_model.F = oracle_factor_table(scenario.frame, lam)
    oracle, _ = fly(make_loop(load_scenario("ardupilot_hex_fault"), output="ardupilot-lua")[0], oracle_model, steps,
                    load_tables=False)
    late = slice(1500, None)
    rms = {name: float(np.sqrt(np.mean(e[late] ** 2))) for name, e in
           {"adapted": adapted, "nominal": nominal, "oracle": oracle}.items()}
    assert rms["nominal"] > 1.1 * rms["oracle"], rms  # the fault matters in this model
    closed = (rms["nominal"] - rms["adapted"]) / (rms["nominal"] - rms["oracle"])
    assert closed >= 0.7, rms


def test_no_learning_while_the_flown_table_is_unknown():
    scenario = load_scenario("ardupilot_hex_fault")
    loop, _ = make_loop(scenario, output="ardupilot-lua")
    autopilot = Vehicle(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    loop.handle(autopilot.heartbeat(), 0.0)
    v = [0.1, -0.1, 0.05, 0.41]
    for k, (seq, state, residual) in enumerate([(0, 2, 0.0), (0, 2, 0.0), (7, 1, 0.0), (7, 1, 0.0),
                                                  (0, 0, 0.3), (0, 0, 0.3)]):
        loop.handle(autopilot.aac_samp(10_000 * (k + 1), 6, [0.5, -0.5, 0.2], v, seq=seq, state=state, a_z=-9.0,
                                       residual=residual), 0.0)
    assert np.array_equal(loop.output.theta_hat, np.zeros((6, 4))), "ramping, unknown table 7, slewing"
    # Rates that the frame can reach in one period (the sample gate drops a 0.2 rad/s yaw jump in 10 ms).
    loop.handle(autopilot.aac_samp(70_000, 6, [0.45, -0.45, 0.18], v, a_z=-9.0), 0.0)
    loop.handle(autopilot.aac_samp(80_000, 6, [0.5, -0.5, 0.2], v, a_z=-9.0), 0.0)
    assert np.abs(loop.output.theta_hat).max() > 0.0, "nominal table known: learning resumes"


def test_sequence_numbers_wrap_from_65535_to_1():
    scenario = load_scenario("ardupilot_hex_fault")
    loop, _ = make_loop(scenario, output="ardupilot-lua")
    loop.output._sequence = 65534  # 262k samples would be needed to get here
    _, tables = fly(loop, MatrixVehicle(scenario.frame, np.ones(6)), 3 * TABLE_EVERY_SAMPLES)
    assert [msg.array_id for _, msg in tables] == [65535, 1, 2]


def test_samples_for_another_motor_count_are_not_samples():
    loop, _ = make_loop(load_scenario("ardupilot_hex_fault"), output="ardupilot-lua")
    autopilot = Vehicle(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    loop.handle(autopilot.heartbeat(), 0.0)
    for k in range(8):
        loop.handle(autopilot.aac_samp(10_000 * (k + 1), 4, [0.0] * 3, [0.0, 0.0, 0.0, 0.4]), 0.0)
    assert loop.counters.samples == 0


# --- over real UDP: companion run as a process, this test as the autopilot -----------------


class UdpAutopilot:
    """The test's end of the bridge protocol on a loopback socket (what the Lua script sends)."""

    def __init__(self, port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.peer = ("127.0.0.1", port)
        self.vehicle = Vehicle(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True

    def send(self, msg):
        self.sock.sendto(msg.get_msgbuf(), self.peer)

    def receive(self, wanted, timeout_s=10.0):
        """Messages until one for which ``wanted(msg)`` holds (bounded by ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.sock], [], [], deadline - time.monotonic())
            if not ready:
                break
            for msg in self.parser.parse_buffer(self.sock.recv(65535)) or []:
                if wanted(msg):
                    return msg
        raise AssertionError("the companion did not answer in time")

    def close(self):
        self.sock.close()


def fly_over_udp(processes, tmp_path, scenario_path, steps, lam):
    """companion run --output ardupilot-lua against this test's matrix vehicle; returns the tlog
    and the tables received."""
    tlog = tmp_path / "ardupilot.tlog"
    companion = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--output", "ardupilot-lua", "--scenario", str(scenario_path),
         "--connect", "udpin://127.0.0.1:0", "--tlog", str(tlog), "--max-steps", str(steps)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    autopilot = None
    tables = []
    try:
        port = int(processes.wait_for_line(companion, "listening on ").rsplit(":", 1)[1])
        autopilot = UdpAutopilot(port)
        autopilot.send(autopilot.vehicle.heartbeat())
        autopilot.receive(lambda m: m.get_type() == "STATUSTEXT" and "locked onto" in m.text)
        model = MatrixVehicle(load_scenario(scenario_path).frame, lam)
        seq = 0
        for k in range(steps):
            t = 0.01 * (k + 1)
            r = np.deg2rad(30.0) * np.sign(np.sin(2 * np.pi * 0.25 * t + 1e-9)) * np.array([1.0, 1.0, 0.5])
            model.tick(r)
            autopilot.send(autopilot.vehicle.aac_samp(round(t * 1e6), 6, model.w.tolist(), model.v.tolist(), seq=seq,
                                                      state=1 if seq else 0, a_z=model.a_z))
            if (k + 1) % TABLE_EVERY_SAMPLES == 0:  # wait for the answer: a script would load it next tick
                table = autopilot.receive(lambda m: m.get_type() == "DEBUG_FLOAT_ARRAY" and m.name == "AAC_MIX")
                model.F = table_from_payload(table.data)
                seq = table.array_id
                tables.append(table)
        assert companion.wait(timeout=60) == 0, companion.stderr.read()
    finally:
        if autopilot is not None:
            autopilot.close()
        processes.stop(companion)
        companion.stderr.close()
    return tlog, tables


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_replay_of_an_ardupilot_lua_run_reproduces_every_table(processes, tmp_path):
    scenario_path = resolve_scenario_path("ardupilot_hex_fault")
    lam = np.ones(6)
    lam[2] = 0.6
    steps = 800
    tlog, tables = fly_over_udp(processes, tmp_path, scenario_path, steps, lam)
    assert len(tables) == steps // TABLE_EVERY_SAMPLES
    # No --scenario: the log names the scenario it was flown with (and the output).
    replay = subprocess.run([sys.executable, "-m", "companion", "replay", str(tlog), "--json"], capture_output=True,
                            text=True, timeout=120, check=False)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    report = json.loads(replay.stdout)
    assert report["output"] == "ardupilot-lua"
    assert report["samples"] == steps
    assert report["commands_recorded"] == report["commands_compared"] == len(tables)
    assert report["mismatches"] == 0
    # The comparison can fail: another learning rate (0.1 instead of 0.375) gives other tables (--scenario wins
    # over the log's).
    slower = yaml.safe_load(scenario_path.read_text())
    slower["vehicle"] = "hex_x"
    slower["adaptation"]["eta0"] = 0.1
    (tmp_path / "slower.yaml").write_text(yaml.safe_dump(slower))
    replay = subprocess.run([sys.executable, "-m", "companion", "replay", str(tlog), "--scenario",
                             str(tmp_path / "slower.yaml"), "--json"], capture_output=True, text=True, timeout=120,
                            check=False)
    assert replay.returncode == 1
    report = json.loads(replay.stdout)
    assert report["commands_compared"] == len(tables) and report["mismatches"] > 0


def test_what_the_script_reports_becomes_events():
    loop, _ = make_loop(load_scenario("ardupilot_hex_fault"), output="ardupilot-lua")
    autopilot = Vehicle(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    loop.handle(autopilot.heartbeat(), 0.0)
    loop.events.clear()
    v = [0.0, 0.0, 0.0, 0.41]
    for k, (seq, state) in enumerate([(0, 0), (0, 0), (1, 1), (1, 1), (1, 2), (0, 0)]):
        loop.handle(autopilot.aac_samp(10_000 * (k + 1), 6, [0.0] * 3, v, seq=seq, state=state, a_z=-9.8), 0.0)
    assert [text for _, text in loop.events] == [
        "companion: ArduPilot bridge answering, 6 motors, nominal table in force",
        "companion: script flies our table 1",
        "companion: script ramps back to nominal (no table of ours accepted in time)",
        "companion: script back on its nominal table",
    ]


def test_ardupilot_lua_theta_hat_survives_a_checkpoint(tmp_path):
    from companion.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

    scenario = load_scenario("ardupilot_hex_fault")
    loop, _ = make_loop(scenario, output="ardupilot-lua")
    lam = np.ones(6)
    lam[2] = 0.6
    fly(loop, MatrixVehicle(scenario.frame, lam), 400)
    learnt = loop.output.theta_hat
    assert learnt.shape == (6, 4) and np.abs(learnt).max() > 0.0
    path = tmp_path / "theta.json"
    save_checkpoint(path, learnt, frame_name="hex_x", M=loop.output.checkpoint_M, steps=400)
    fresh, _ = make_loop(scenario, output="ardupilot-lua")
    fresh.output.restore(load_checkpoint(path, frame_name="hex_x", M=fresh.output.checkpoint_M))
    assert np.array_equal(fresh.output.theta_hat, learnt)
    # A #139 checkpoint of the same frame does not fit the factor table (another M, 6 x 3).
    px4, _ = make_loop(scenario)
    with pytest.raises(CheckpointError, match="learnt on frame 'hex_x'"):
        load_checkpoint(path, frame_name="hex_x", M=px4.output.checkpoint_M)
