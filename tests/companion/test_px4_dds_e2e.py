"""``companion run --output px4-dds`` against the stub's PX4 personality, two processes on loopback DDS.

The personality (``sitl-stub --autopilot px4``) knows only its release's message definitions and
PX4's topic names; the companion discovers them. It reports what arrived (which rate samples were
answered by an ActuatorMotors, the heartbeat's flags and rate, the commands and who sent them, the
controls) and what commander did, with wall times; the test kills the companion and reads when
PX4's failsafe engaged. The companion's DDS participant takes its configuration from
``CYCLONEDDS_URI`` (the loopback XML here), as the contract says.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest
import yaml

from ddsio import loopback_config
from mixers.scenario import resolve_scenario_path

pytestmark = pytest.mark.slow

PYTHON = sys.executable
FLIGHT_S = 12.0  # simulated (= wall) seconds the personality flies
START_S = 30.0  # interpreter starts and DDS discovery on a loaded 2-core machine


def _scenario(tmp_path, environment: str) -> str:
    mapping = yaml.safe_load(resolve_scenario_path("px4_hover_fault").read_text())
    mapping["simulation"] = {"environment": environment}
    mapping["vehicle"] = "hex_x"
    path = tmp_path / f"px4_hover_fault_{environment}.yaml"
    path.write_text(yaml.safe_dump(mapping))
    return str(path)


def _config(tmp_path, scenario: str, domain_id: int, **px4) -> str:
    config = {"scenario": scenario, "connect": "udpin://127.0.0.1:0", "output": "px4-dds",
              "px4_dds": {"domain_id": domain_id, **px4}}
    path = tmp_path / "companion.yaml"
    path.write_text(yaml.safe_dump(config))
    return str(path)


def _start(tmp_path, scenario: str, domain_id: int, release: str, namespace: str, *stub_args: str,
           **px4) -> tuple[subprocess.Popen, subprocess.Popen]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "CYCLONEDDS_URI": loopback_config()}
    config = _config(tmp_path, scenario, domain_id, release=release, namespace=namespace or None, **px4)
    companion = subprocess.Popen([PYTHON, "-m", "companion", "run", "--config", config, "--duration", "60",
                                  "--summary-json", str(tmp_path / "companion.json")],
                                 stdout=subprocess.PIPE, text=True, env=env)
    stub = subprocess.Popen([PYTHON, "-m", "sitl_stub", "--autopilot", "px4", "--scenario", scenario, "--release",
                             release, "--namespace", namespace, "--domain-id", str(domain_id), "--loopback",
                             "--planner-hz", "50", "--duration", repr(FLIGHT_S), *stub_args],
                            stdout=subprocess.PIPE, text=True, env=env)
    return companion, stub


def _summary(stub: subprocess.Popen) -> dict:
    out, _ = stub.communicate(timeout=START_S + 3 * FLIGHT_S)
    assert stub.returncode == 0
    for line in out.splitlines():
        if line.startswith("summary "):
            return json.loads(line.removeprefix("summary "))
    raise AssertionError(f"no summary from the personality: {out[-2000:]}")


@pytest.fixture
def domain_id() -> int:
    return random.SystemRandom().randint(100, 230)


@pytest.mark.timeout(180)
def test_pilot_switches_and_the_companion_flies_px4_1_16(tmp_path, domain_id, processes):
    scenario = _scenario(tmp_path, "calm")
    record = tmp_path / "companion.ddsrec"
    companion, stub = _start(tmp_path, scenario, domain_id, "1.16", "", "--pilot-offboard", record=str(record))
    try:
        ready = json.loads(processes.wait_for_line(companion, "companion: px4-dds ready", timeout_s=START_S))
        summary = _summary(stub)
    finally:
        processes.stop(stub)
        assert processes.stop(companion) == 0
    assert ready["topics"]["vehicle_status"] == "rt/fmu/out/vehicle_status_v1"
    answered = summary["answered"]["vehicle_odometry"]
    # Measured 0.999 (1076 of 1077 samples once the pilot had switched; the last one comes as the
    # personality stops). The contract asks at least 95 %.
    assert answered["share"] >= 0.95 and answered["published"] > 900
    heartbeat = summary["heartbeat"]
    assert heartbeat["count"] == heartbeat["only_direct_actuator"] > 0
    assert heartbeat["rate_hz"] > 2.0  # measured 100 Hz: one per rate sample
    assert summary["vehicle_commands"] == []  # engage is off: the pilot switched
    assert summary["out_of_range_controls"] == 0 and summary["nan_controls"] == 0
    motors = summary["last_motors"]
    assert all(0.0 <= c <= 1.0 for c in motors[:6]) and motors[6:] == [None] * 6
    assert summary["offboard_at_s"] and summary["offboard_at_s"][0] < 5.0  # before the fault
    assert summary["failsafe_at_s"] == [] and summary["false_landing_at_s"] == []
    flight = summary["flight"]
    # Rates to rest after motor 1 fell to 65 % at 5 s (calm air): the last second's RMS rate norm,
    # measured 3.5e-5 rad/s; the largest tilt after the fault 0.57 deg, altitude error 0.107 m.
    assert flight["rms_last_second_rad_s"] < 0.01
    assert flight["max_tilt_after_fault_deg"] < 2.0 and flight["max_altitude_error_after_fault_m"] < 0.3
    result = json.loads((tmp_path / "companion.json").read_text())
    assert result["output"] == "px4-dds" and result["output_state"]["owns_motors"]
    assert record.stat().st_size > 0


@pytest.mark.timeout(180)
@pytest.mark.parametrize("stop", [signal.SIGKILL, signal.SIGTERM], ids=["kill", "term"])
def test_engage_on_1_18_and_the_failsafe_after_the_companion_stops(tmp_path, domain_id, processes, stop):
    scenario = _scenario(tmp_path, "calm")
    companion, stub = _start(tmp_path, scenario, domain_id, "1.18", "uav3", engage=True)
    try:
        ready = json.loads(processes.wait_for_line(companion, "companion: px4-dds ready", timeout_s=START_S))
        time.sleep(7.0)  # the companion engages and flies through the fault at 5 s
        killed_unix_s = time.time()
        companion.send_signal(stop)
        summary = _summary(stub)
    finally:
        processes.stop(stub)
        code = processes.stop(companion)
    assert code == (-signal.SIGKILL if stop == signal.SIGKILL else 0)
    assert ready["topics"]["vehicle_status"] == "rt/uav3/fmu/out/vehicle_status_v4"
    assert ready["topics"]["setpoints"] == "rt/uav3/companion/attitude_setpoint"
    commands = [(c["source_system"], c["source_component"], c["command"], c["count"])
                for c in summary["vehicle_commands"]]
    assert commands == [(1, 191, 176, 1), (1, 191, 400, 1)]  # once each, from the companion
    assert summary["heartbeat"]["last_unix_s"] < killed_unix_s + 0.05  # nothing after the kill
    failsafe = [e for e in summary["events"] if e["text"].startswith("failsafe")]
    assert len(failsafe) == 1
    # COM_OF_LOSS_T is 1 s: measured 1.004-1.013 s from SIGKILL to the failsafe (3 runs), 1.015-1.017 s
    # from SIGTERM (2 runs: the heartbeat ends with the last answer before the shutdown); the contract
    # asks 1.5 s at most.
    assert 0.9 < failsafe[0]["unix_s"] - killed_unix_s < 1.5
    assert summary["nav_state"] == 18 and summary["failsafe"]  # AUTO_LAND, PX4's own controllers
    assert summary["answered"]["vehicle_odometry"]["share"] < 1.0  # not answered after the kill


@pytest.mark.timeout(300)
def test_demo_holds_altitude_and_level_after_the_fault_and_replays_bit_for_bit(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    demo = subprocess.run([PYTHON, "-m", "companion", "demo", "--autopilot", "px4", "--json"], capture_output=True,
                          text=True, timeout=240, cwd=tmp_path, env=env, check=False)
    assert demo.returncode == 0, demo.stderr
    result = json.loads(demo.stdout)
    assert result["scenario"] == "px4_hover_fault" and result["first_fault_s"] == 5.0
    adapted, px4, oracle = result["adapted"], result["px4"], result["oracle"]
    for run in (adapted, px4, oracle):
        assert set(run) >= {"rms_before_fault_rad_s", "rms_after_fault_rad_s", "max_tilt_after_fault_deg",
                            "max_altitude_error_after_fault_m"}
    # outdoor_hover, motor 1 at 65 % from 5 s, the adapted run in lockstep. Measured (3 runs at load 7-8):
    # the companion 0.92-0.94 deg and 0.110-0.113 m; PX4's own controllers 5.69 deg, 0.109 m; the oracle
    # behind PX4's loops 2.63 deg, 0.002 m. The contract: under 2 deg and within 0.3 m with the companion.
    assert adapted["max_tilt_after_fault_deg"] < 2.0 and adapted["max_altitude_error_after_fault_m"] < 0.3
    assert adapted["max_tilt_after_fault_deg"] < px4["max_tilt_after_fault_deg"]
    assert adapted["offboard_at_s"] < result["first_fault_s"] and adapted["answered_share"] >= 0.95
    assert px4["offboard_at_s"] is None and oracle["offboard_at_s"] is None

    replay = subprocess.run([PYTHON, "-m", "companion", "replay", adapted["record"], "--scenario", "px4_hover_fault",
                             "--json"], capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env, check=False)
    assert replay.returncode == 0, replay.stderr
    report = json.loads(replay.stdout)
    assert report["output"] == "px4-dds" and report["mismatches"] == 0
    # Every ActuatorMotors and VehicleThrustSetpoint the companion sent, recomputed to the bit.
    assert report["commands_compared"] == report["commands_recorded"] > 2 * 1000
