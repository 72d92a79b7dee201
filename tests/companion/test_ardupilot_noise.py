"""The ArduPilot demo with gyro noise, and on a quadrotor (issue 22).

``companion demo --autopilot ardupilot`` compares three flights of the stub's ArduPilot personality
(the shipped Lua bridge in Lua 5.3, ArduPilot's AC_PID and AP_MotorsMatrix at 400 Hz) against
``companion run --output ardupilot-lua``: adapted, nominal (nothing sent) and oracle (the table of
the true effectiveness). The issue asks, with 2 deg/s of white gyro noise: before the fault the
adapted RMS within 1.1 times nominal's, after it at least 70 % of the nominal-oracle gap closed.

Two forms drive the same code:

- in process (:func:`fly`): :class:`~sitl_stub.ardupilot.vehicle.ArduPilotVehicle` and
  :class:`~companion.loop.ControlLoop` exchange the encoded MAVLink bytes batch by batch as the
  stub's endpoint does (4 steps of 400 Hz, then what they produced; the companion's tables reach
  the script before its next tick). Measured against the demo over UDP at 2 deg/s, seed 0: the
  same figures to 4 digits (adapted 0.1605 / 0.1695 rad/s before / after the fault in both);
- end to end: ``companion demo --autopilot ardupilot`` itself, the personality and the companion
  as separate processes over loopback UDP.

The noise cost came from the tables, not the law's bound: the one-step estimate follows each gyro
sample (the throttle column's regressor is the hover throttle, so the noise terms telescope into a
jitter ``-g n(k) v^T``) and a table sent from it every 4 samples fed that jitter to the motors.
Before the tables went through a 0.1 s low-pass (:data:`companion.outputs.ardupilot_lua.TABLE_TIME_CONSTANT_S`)
quad_x at 2 deg/s flew 1.03-1.14 times nominal's RMS before the fault (seeds 0-6; 1.139 at seed 4).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import ardupilotmega as apm

from companion.bridge.ardupilot.install import render_script
from companion.config import config_from_mapping
from companion.loop import build_loop
from companion.outputs.ardupilot_lua import TABLE_TIME_CONSTANT_S
from mixers.ardupilot import nominal_factor_table
from mixers.design import ETA0_MAX_FRACTION
from mixers.factor_adaptation import FactorTableAdapter, normalised_plant
from mixers.geometry import load_frame
from mixers.scenario import load_scenario, resolve_scenario_path
from sitl_stub.ardupilot.endpoint import BATCH_STEPS
from sitl_stub.ardupilot.vehicle import LOOP_RATE_HZ, ArduPilotConfig, ArduPilotVehicle

PYTHON = sys.executable
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
#: (name, the companion adapts, the personality mixes with the oracle table): the demo's three runs.
RUNS = (("adapted", True, False), ("nominal", False, False), ("oracle", False, True))
NOISE_DEG_S = 2.0


def noisy_mapping(scenario: str, noise_deg_s: float, seed: int) -> dict:
    """The shipped scenario file with ``simulation: {gyro_noise_deg_s, seed}`` added."""
    mapping = yaml.safe_load(resolve_scenario_path(scenario).read_text(encoding="utf-8"))
    mapping["simulation"] = {**mapping.get("simulation", {}), "gyro_noise_deg_s": noise_deg_s, "seed": seed}
    return mapping


def fly(scenario: str, noise_deg_s: float, seed: int, run: str) -> dict[str, float]:
    """One of the demo's runs in process; the personality's RMS before and after the fault (rad/s).

    Only the adapted run needs the companion: in the nominal one it sends nothing (adaptation
    disabled), and the oracle table ignores the script's tables (the oracle flight needs no script:
    the personality mixes with the oracle table from the start, the same physics).
    """
    _, adapts, oracle = next(r for r in RUNS if r[0] == run)
    loaded = load_scenario(scenario)
    flown = dataclasses.replace(loaded, simulation=dataclasses.replace(
        loaded.simulation, gyro_noise_rad_s=float(np.deg2rad(noise_deg_s)), seed=seed))
    scripts = () if oracle else (("aac_bridge.lua", render_script(flown.frame)),)
    vehicle = ArduPilotVehicle(flown, ArduPilotConfig(scripts=scripts, oracle=oracle))
    companion_mav = apm.MAVLink(None, srcSystem=1, srcComponent=191)
    loop = build_loop(config_from_mapping({"output": "ardupilot-lua"}), flown, companion_mav)[0] if adapts else None
    to_companion, to_vehicle = apm.MAVLink(None), apm.MAVLink(None)
    to_companion.robust_parsing = to_vehicle.robust_parsing = True
    steps = round(flown.duration_s * LOOP_RATE_HZ)
    tables = 0
    while vehicle.step_index < steps:
        batch = []
        for _ in range(BATCH_STEPS):
            if vehicle.step_index % round(LOOP_RATE_HZ) == 0:
                batch.append(vehicle.heartbeat())
            batch.extend(vehicle.step())
        if loop is None:
            continue
        for msg in batch:
            for received in to_companion.parse_buffer(vehicle.encode(msg)) or []:
                for reply in loop.handle(received, vehicle.time_s):
                    tables += 1
                    for back in to_vehicle.parse_buffer(bytes(reply.pack(companion_mav))) or []:
                        vehicle.receive(back)
    result = vehicle.statistics.as_dict()
    return {"before": result["rms_before_fault_rad_s"], "after": result["rms_after_fault_rad_s"],
            "tables": tables, "loads": vehicle.environment.motors_dynamic.loads}


def compare(cases: list[tuple[str, float, int]]) -> dict[tuple[str, float, int], dict]:
    """The three runs of each case, with the ratio before the fault and the gap closed after it."""
    results: dict[tuple[str, float, int], dict] = {case: {run: fly(*case, run) for run, _, _ in RUNS} for case in cases}
    for runs in results.values():
        before = runs["adapted"]["before"] / runs["nominal"]["before"]
        gap = runs["nominal"]["after"] - runs["oracle"]["after"]
        runs["before_ratio"] = before
        runs["gap_closed"] = (runs["nominal"]["after"] - runs["adapted"]["after"]) / gap
    return results


HEX = ("ardupilot_hex_fault", NOISE_DEG_S, 1)  # the e2e test below flies seed 0
QUAD = ("ardupilot_quad_fault", NOISE_DEG_S, 4)  # the seed that flew 1.139 x nominal before the fault


@pytest.fixture(scope="module")
def in_process():
    return compare([HEX, QUAD])


def _print(name: str, runs: dict) -> None:
    print(f"{name}: " + ", ".join(f"{run} {runs[run]['before']:.4f} / {runs[run]['after']:.4f}" for run, _, _ in RUNS)
          + f" rad/s before / after the fault; before ratio {runs['before_ratio']:.3f}, gap closed "
            f"{runs['gap_closed']:.3f}")


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_in_process_hex_at_2_deg_s_keeps_nominal_before_and_closes_the_gap_after(in_process):
    runs = in_process[HEX]
    _print("hex_x, 2 deg/s, seed 1", runs)
    # The fault matters: measured nominal 0.2914, oracle 0.1650 rad/s after it.
    assert runs["nominal"]["after"] > 1.3 * runs["oracle"]["after"], runs
    assert runs["before_ratio"] <= 1.1, runs  # the bound; measured 0.947 (0.977 before the low-pass)
    assert runs["gap_closed"] >= 0.7, runs  # the bound; measured 1.017 (1.035 before the low-pass)
    assert runs["adapted"]["tables"] == 1000
    assert runs["adapted"]["loads"] >= 950  # the script loads nearly every table (measured 1000)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_in_process_quad_at_2_deg_s_keeps_nominal_before_and_closes_the_gap_after(in_process):
    """quad_x through the same bridge: 4-motor factor table, script and personality."""
    runs = in_process[QUAD]
    _print("quad_x, 2 deg/s, seed 4", runs)
    # The fault matters: measured nominal 0.2893, oracle 0.1274 rad/s after it.
    assert runs["nominal"]["after"] > 1.5 * runs["oracle"]["after"], runs
    assert runs["before_ratio"] <= 1.1, runs  # the bound; measured 1.000 (1.139 before the low-pass)
    assert runs["gap_closed"] >= 0.7, runs  # the bound; measured 0.950 (0.930 before the low-pass)
    assert runs["adapted"]["tables"] == 1000
    assert runs["adapted"]["loads"] >= 950  # measured 1000


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_demo_at_2_deg_s_over_udp_keeps_nominal_before_and_closes_the_gap_after(tmp_path):
    """``companion demo --autopilot ardupilot`` on ardupilot_hex_fault with 2 deg/s of white gyro noise
    (seed 0): the personality and the companion as separate processes over loopback UDP."""
    scenario = tmp_path / "ardupilot_hex_fault_noise.yaml"
    mapping = noisy_mapping("ardupilot_hex_fault", NOISE_DEG_S, 0)
    scenario.write_text(yaml.safe_dump(mapping), encoding="utf-8")
    result = subprocess.run([PYTHON, "-m", "companion", "demo", "--autopilot", "ardupilot", "--scenario",
                             str(scenario), "--json", "--tlog", str(tmp_path / "ap.tlog"), "--speedup", "4"],
                            capture_output=True, text=True, timeout=540, cwd=tmp_path, env=ENV, check=False)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    adapted, nominal, oracle = report["adapted"], report["nominal"], report["oracle"]
    print({name: (report[name]["rms_before_fault_rad_s"], report[name]["rms_after_fault_rad_s"])
           for name, _, _ in RUNS}, report["gap_closed"])
    # The fault matters: measured nominal 0.2915, oracle 0.1647 rad/s after it.
    assert nominal["rms_after_fault_rad_s"] > 1.3 * oracle["rms_after_fault_rad_s"], report
    ratio = adapted["rms_before_fault_rad_s"] / nominal["rms_before_fault_rad_s"]
    assert ratio <= 1.1, report  # the bound; measured 0.981 (0.997 before the low-pass)
    assert report["gap_closed"] >= 0.7, report  # the bound; measured 0.962 (0.948 before the low-pass)
    assert adapted["samples"] == 4000 and adapted["tables_sent"] == 1000
    assert nominal["tables_sent"] == oracle["tables_sent"] == 0


def test_tables_carry_the_estimate_through_the_low_pass_not_its_noise():
    """The adapter alone, fed prediction errors of white noise along a constant command: the estimate
    jitters with each sample, the table's correction by sqrt(a / (2 - a)) of it (0.22 at 0.1 s, 100 Hz)."""
    frame = load_frame("quad_x")
    plant = normalised_plant(frame, nominal_factor_table(frame), 0.01)
    P = np.eye(3)
    eta0 = ETA0_MAX_FRACTION * plant.eta0_max
    smooth = FactorTableAdapter(plant, P=P, eta0=eta0, table_time_s=TABLE_TIME_CONSTANT_S)
    raw = FactorTableAdapter(plant, P=P, eta0=eta0)
    rng = np.random.default_rng(0)
    v = np.array([0.0, 0.0, 0.0, 0.4])
    noise = rng.normal(0.0, np.deg2rad(2.0), (4000, 3))
    estimates, tables = [], []
    for k in range(1, noise.shape[0]):
        eps = np.r_[noise[k] - noise[k - 1], 0.0]
        for adapter in (smooth, raw):
            adapter.adapt(eps, v, np.zeros(3))
        np.testing.assert_array_equal(smooth.theta_hat, raw.theta_hat)  # the law itself is unchanged
        np.testing.assert_array_equal(raw.theta_table, raw.theta_hat)  # 0 s: the table is the estimate itself
        # the roll/pitch/yaw factors sent are F_nominal + theta_table (the throttle column is scaled into 0..1)
        np.testing.assert_array_equal(smooth.table()[:, :3], (plant.F_nominal + smooth.theta_table)[:, :3])
        estimates.append(smooth.theta_hat[:, 3])
        tables.append(smooth.theta_table[:, 3])
    late = slice(500, None)
    jitter_estimate = np.std(np.array(estimates)[late], axis=0)
    jitter_table = np.std(np.array(tables)[late], axis=0)
    a = 1.0 - np.exp(-0.01 / TABLE_TIME_CONSTANT_S)
    # measured 0.230-0.236 per motor against sqrt(a / (2 - a)) = 0.224
    np.testing.assert_allclose(jitter_table / jitter_estimate, np.sqrt(a / (2.0 - a)), rtol=0.15)
    # restore() (checkpoint, fall-back) starts the low-pass at the restored estimate
    smooth.restore(np.full((4, 4), -0.01))
    np.testing.assert_array_equal(smooth.theta_table, np.full((4, 4), -0.01))
