"""Saying when the companion is not learning (issue: silent states): the sample rate against
``rate_hz``, a frozen rate sensor, the resume rule after a fall-back, the ADAPT state and its
shares. In-process and in simulated time (the live ControlLoop, message by message); the
process-level checks are at the end, marked slow."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.bench.throughput import scenario_mapping, write_scenario
from companion.cli import main
from companion.config import ServiceConfig, config_from_mapping
from companion.loop import ControlLoop, LoopState, build_loop
from companion.service import EstimateWorker, RunLimits, Service
from companion.simulation import _AUTOPILOT, _sample, simulate
from mavio.codec import stamp_source
from mavio.tlog import read_tlog
from mixers.allocation import PseudoInverseAllocator
from mixers.errors import ConfigError
from mixers.fields import load_yaml_mapping
from mixers.plants import make_plant
from mixers.safe_adaptation import (
    CAUSE_IMPLAUSIBLE,
    CAUSE_SAFE_SET,
    AdaptationMonitor,
    AdaptState,
    StateShares,
    typical_interval_s,
)
from mixers.scenario import Scenario, load_scenario, resolve_scenario_path, scenario_from_mapping

# --- the sample rate --------------------------------------------------------------------------


def heartbeat() -> mavlink.MAVLink_message:
    return stamp_source(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                          0, 0, mavlink.MAV_STATE_ACTIVE, 3), *_AUTOPILOT)


def without_adaptation(scenario: Scenario) -> Scenario:
    return dataclasses.replace(scenario, adaptation=dataclasses.replace(scenario.adaptation, enabled=False))


def fly_stream(loop_scenario: Scenario, stream_hz: float, *, config: ServiceConfig | None = None,
               oracle: bool = False) -> tuple[ControlLoop, float]:
    """The loop configured for ``loop_scenario`` against its plant sampled and stepped at ``stream_hz``
    (telemetry slower or faster than ``rate_hz``); HIGHRES_IMU on the rigid body, as offline. ``oracle``:
    the pseudo-inverse of the true effectiveness flies. Returns the loop and the RMS of ||x - x_r||
    (rad/s) after the scenario's first fault."""
    plant_scenario = dataclasses.replace(loop_scenario, rate_hz=stream_hz)
    config = config or ServiceConfig(telemetry="highres_imu")
    loop, _ = build_loop(config, loop_scenario, mavlink.MAVLink(None, srcSystem=1, srcComponent=191))
    loop.handle(heartbeat(), 0.0)
    plant, schedule = make_plant(plant_scenario), plant_scenario.fault_schedule()
    fault_s = min(f.time_s for f in loop_scenario.faults)
    squared, count, flown_for = 0.0, 0, None
    u = speeds = None
    for k in range(plant_scenario.step_count):
        t_s = k / stream_hz
        effectiveness = schedule.effectiveness_at(t_s)
        controller = loop.output.controller
        if oracle and (flown_for is None or not np.array_equal(flown_for, effectiveness)):
            flown_for = effectiveness.copy()
            controller.allocator = PseudoInverseAllocator(controller.inputs.M_v * effectiveness)
        x = plant.rates_rad_s
        answered = loop.counters.commands
        loop.handle(_sample(t_s, x, plant, True), t_s)
        controller = loop.output.controller  # a re-design builds a new one
        if loop.counters.commands > answered or u is None:
            u, speeds = controller.output.u.copy(), controller.output.speeds
        if t_s >= fault_s:
            error = x - controller.output.x_r
            squared, count = squared + float(error @ error), count + 1
        plant.step(u, effectiveness, speeds)
    return loop, math.sqrt(squared / count)


@pytest.fixture(scope="module")
def half_rate_runs() -> dict[str, tuple[ControlLoop, float]]:
    """hover_motor_fault (rate_hz 100, moments_and_thrust, motor 1 at 65 % from 5 s) with telemetry at 50 Hz,
    behind the paper's reference model: without integral action the fixed allocation leaves a gap to close (the
    rigid body's default, INDI, closes it by itself: nominal 0.00456 rad/s against 0.00457 adapted)."""
    mapping = load_yaml_mapping(resolve_scenario_path("hover_motor_fault"), "scenario")
    scenario = scenario_from_mapping({**mapping, "controller": {"feedback": "reference_model"}},
                                     name="hover_motor_fault")
    at_stream = dataclasses.replace(scenario, rate_hz=50.0)
    return {
        "adapted": fly_stream(scenario, 50.0),
        "refused": fly_stream(scenario, 50.0, config=config_from_mapping(
            {"telemetry": "highres_imu", "safety": {"rate_mismatch": "refuse"}})),
        "matched": fly_stream(at_stream, 50.0),
        "nominal": fly_stream(without_adaptation(at_stream), 50.0),
        "oracle": fly_stream(without_adaptation(at_stream), 50.0, oracle=True),
    }


def test_telemetry_at_half_rate_hz_is_redesigned_and_closes_the_gap(half_rate_runs) -> None:
    """The must-show: a PX4-output config whose telemetry comes at half rate_hz learns at the stream's
    rate. Measured (the scenario's autopilot-bandwidth reference model): adapted 0.037245, matched (configured
    at 50 Hz) 0.037245, nominal 0.12676, oracle 0.0028822 rad/s: 72.3 % of the nominal-oracle gap closed, equal
    to the matched run to 1e-15."""
    rms = {name: run[1] for name, run in half_rate_runs.items()}
    loop = half_rate_runs["adapted"][0]
    closed = (rms["nominal"] - rms["adapted"]) / (rms["nominal"] - rms["oracle"])
    print(f"half rate: {rms}, gap closed {100 * closed:.1f} %")
    assert closed >= 0.7, rms
    assert rms["adapted"] <= 1.01 * rms["matched"], "as good as the config written for the stream's rate"
    assert loop.rate_check is not None and loop.rate_check["action"] == "redesigned"
    assert loop.scenario.rate_hz == 50.0 and loop.design is not None and loop.design.period_s == 0.02
    texts = [text for _, text in loop.events if "rate samples" in text]
    assert texts == ["companion: rate samples arrive at 50 Hz, not rate_hz 100 Hz: re-designed for 50 Hz "
                     "(sample gate, reference model, learning-rate bound)"], "once, naming both rates"
    shares = loop.adapt_shares.total_shares(35.0)
    assert shares[AdaptState.LEARNING] > 0.95  # measured 0.971 (the first second measures the rate)


def test_refuse_policy_says_so_and_never_adapts(half_rate_runs) -> None:
    loop, rms = half_rate_runs["refused"]
    assert loop.rate_check is not None and loop.rate_check["action"] == "refused"
    assert loop.rate_check["text"] == ("companion: rate samples arrive at 50 Hz, not rate_hz 100 Hz: adaptation "
                                       "refused, fixed px4 allocation behind px4_rate flies")
    assert (loop.adapt_state, loop.adapt_reason) == (
        AdaptState.OFF, "rate samples arrive at 50 Hz, not rate_hz 100 Hz: adaptation refused")
    assert np.all(loop.theta_hat == 0.0), "nothing learnt, before the decision (2 periods apart) or after it"
    # Refusing flies the fall-back controller (PX4's rate loop and allocation), which holds the degraded vehicle
    # better than the reference model behind a fixed pseudo-inverse (measured 0.0874 against 0.1268 rad/s) and
    # worse than learning at the stream's rate.
    assert half_rate_runs["adapted"][1] < rms < half_rate_runs["nominal"][1]


def test_a_stream_at_rate_hz_stamped_in_whole_milliseconds_agrees() -> None:
    """400 Hz ATTITUDE stamped in ms (intervals of 2 and 3 ms) is 400 Hz: nothing re-designed."""
    scenario = load_scenario("hover_motor_fault_hex_x")
    loop, _ = build_loop(ServiceConfig(), scenario, mavlink.MAVLink(None, srcSystem=1, srcComponent=191))
    loop.handle(heartbeat(), 0.0)
    for k in range(500):
        t_ms = (k * 5) // 2  # 0, 2, 5, 7, 10, ...
        loop.handle(stamp_source(mavlink.MAVLink_attitude_message(t_ms, 0, 0, 0, 0.0, 0.0, 0.0), *_AUTOPILOT),
                    t_ms * 1e-3)
    assert loop.rate_check is not None
    assert (loop.rate_check["action"], loop.rate_check["measured_hz"]) == ("agrees", pytest.approx(400.0, rel=1e-3))
    assert loop.scenario is scenario


@pytest.mark.parametrize(("intervals", "expected"), [
    ([0.002, 0.003] * 50, 0.0025),  # ms clock ticks average out
    ([0.01] * 40 + [0.02] + [0.005, 0.005], 0.01),  # a dropped sample and an extra one leave it
    ([0.1] * 10, 0.1),
])
def test_typical_interval(intervals, expected) -> None:
    assert typical_interval_s(intervals) == pytest.approx(expected, rel=1e-12)


def test_ardupilot_config_whose_rate_hz_is_not_the_bridges_is_refused_at_start(tmp_path, capsys) -> None:
    """The must-show for ArduPilot: rate_hz 400 against the bridge's 100 Hz AAC_SAMP exits 2 naming both,
    before any process starts (the issue's run sent 1000 tables and the script loaded one)."""
    mapping = yaml.safe_load(Path(__file__).parents[2].joinpath("scenarios/ardupilot_hex_fault.yaml").read_text())
    mapping["rate_hz"] = 400
    scenario_path = tmp_path / "ardupilot_400.yaml"
    scenario_path.write_text(yaml.safe_dump(mapping))
    message = ("rate_hz: 400 Hz (scenario 'ardupilot_400') disagrees with the autopilot's sample rate 100 Hz (the "
               "ArduPilot bridge sends AAC_SAMP at its tick): set rate_hz: 100")
    for argv in (["demo", "--autopilot", "ardupilot", "--scenario", str(scenario_path)],
                 ["run", "--output", "ardupilot-lua", "--scenario", str(scenario_path), "--duration", "1"]):
        assert main(argv) == 2
        assert capsys.readouterr().err == f"companion: error: {message}\n"
    with pytest.raises(ConfigError, match="disagrees with the autopilot's sample rate 100 Hz"):
        build_loop(config_from_mapping({"output": "ardupilot-lua"}), load_scenario(scenario_path),
                   mavlink.MAVLink(None))
    # A bridge that ticks at 400 Hz is said so in the config.
    build_loop(config_from_mapping({"output": "ardupilot-lua", "sample_rate_hz": 400}), load_scenario(scenario_path),
               mavlink.MAVLink(None))
    with pytest.raises(ConfigError, match=r"rate_hz: 10 Hz .* sample rate 50 Hz \(config sample_rate_hz\)"):
        build_loop(config_from_mapping({"sample_rate_hz": 50}), load_scenario("paper"), mavlink.MAVLink(None))


# --- a frozen rate sensor ---------------------------------------------------------------------


def stuck_scenario(at_s: float = 10.0) -> Scenario:
    """ardupilot_hex_fault flown by px4-actuator-control (hex X, 100 Hz, square-wave rates: the vehicle
    keeps moving), its gyro frozen from ``at_s`` on."""
    scenario = load_scenario("ardupilot_hex_fault")
    return dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, gyro_stuck_at_s=at_s))


def test_a_frozen_gyro_stops_the_commands_and_freezes_theta_hat() -> None:
    """The must-show, offline: frozen from 10 s on, the commands stop 0.24 s later (measured: the 25th
    repeated sample, safety.frozen_after_s 0.25 s), theta_hat does not move after the onset (measured
    change 0.0; in the second before it moved by 10.2 with the rigid body's filtered law, 3480 with the paper's
    law (10)), and the event names the rate sensor."""
    scenario = stuck_scenario(10.0)
    trajectory = simulate(scenario)
    chain = trajectory.chain
    assert chain is not None
    onset = round(10.0 * scenario.rate_hz)
    last_command_s = (chain["commands"] - 1) / scenario.rate_hz
    print(f"last command {last_command_s - 10.0:.3f} s after the onset")
    assert 10.0 <= last_command_s < 10.5  # within 1 s, the must-show; 0.25 s configured
    theta = trajectory.theta_hat
    assert np.array_equal(theta[onset:], np.broadcast_to(theta[onset - 1], theta[onset:].shape))
    assert np.abs(theta[onset - 1] - theta[onset - 101]).max() > 1.0, "it was learning until then"
    assert chain["frozen_sensor"] == 1 and chain["repeated"] == 25
    [text] = [t for t in chain["events"] if "rate sensor" in t]
    assert text.startswith("companion: rate sensor frozen: p, q, r = ")
    assert text.endswith("unchanged for 0.25 s (25 samples) while the model predicted motion: actuator commands "
                         "stopped, adaptation frozen, autopilot has control")


def test_a_sensor_that_moves_again_resumes_after_a_hold_that_doubles() -> None:
    scenario = load_scenario("ardupilot_hex_fault")
    loop, _ = build_loop(ServiceConfig(), scenario, mavlink.MAVLink(None, srcSystem=1, srcComponent=191))
    loop.handle(heartbeat(), 0.0)
    plant = make_plant(scenario)

    def sample(k: int, rates: np.ndarray) -> list:
        t_s = k / scenario.rate_hz
        return loop.handle(_sample(t_s, rates, plant, False), t_s)

    k, answered = 0, []
    for _ in range(2):
        for _ in range(200):  # moving
            answered.append(bool(sample(k, np.array([0.1, 0.0, 0.0]) * math.sin(0.05 * k) + 0.01)))
            k += 1
        frozen = np.array([0.3, -0.2, 0.1])
        while loop.state is not LoopState.SENSOR_FAULT:
            sample(k, frozen)
            k += 1
            assert k < 2000
        assert loop.adapt_state is AdaptState.FALLBACK and loop.adapt_reason == "rate sensor frozen"
        assert sample(k, frozen) == [], "no command while frozen"
        k += 1
        resumed_at = None
        for _ in range(500):
            if sample(k, np.array([0.1, 0.0, 0.0]) * math.sin(0.05 * k) + 0.01):
                resumed_at = k
                break
            k += 1
        assert resumed_at is not None and loop.state is LoopState.ACTIVE
        k += 1
    assert loop.counters.frozen_sensor == 2
    texts = [text for _, text in loop.events if "moving again" in text]
    assert texts == ["companion: rate sensor moving again for 1 s: actuator control resumed, tracking re-synchronised",
                     "companion: rate sensor moving again for 2 s: actuator control resumed, tracking re-synchronised"]


# --- the resume rule --------------------------------------------------------------------------


def test_the_benchs_lockstep_scenario_trips_once_and_never_oscillates(tmp_path) -> None:
    """Before: theta_hat pressed against its projection bound, the monitor froze the law, resumed 1 s
    later and tripped at the next step, 17 times in 20 s. Now: the held estimate is at its bound, outside
    the resume ball (half the radius), so the one trip is final and logged once with its cause."""
    # The bench's scenario as it was flown then: the paper's reference model, form and law (the rigid body's defaults,
    # INDI and the filtered law behind it, do not trip on it at all: asserted at the end).
    mapping = {**scenario_mapping("rigid_body", 20.0), "controller": {"feedback": "reference_model"},
               "allocation": {"axes": "moments"}}
    mapping["adaptation"] = {**mapping["adaptation"], "law": "paper"}
    scenario = scenario_from_mapping(mapping, name="bench_rigid_body_paper_form")
    chain = simulate(scenario).chain
    assert chain is not None
    assert chain["fallbacks"] == 1
    trips = [t for t in chain["events"] if "adaptation frozen" in t]
    assert trips == ["companion: theta_hat left its safe set (||theta_hat||_F at 100 % of its bound): fixed "
                     "px4 allocation behind px4_rate, adaptation frozen, stays frozen until restart (the held estimate "
                     "is outside half its bound) (trip 1 for this cause)"]
    assert not [t for t in chain["events"] if "resumed" in t]
    default = simulate(load_scenario(write_scenario(tmp_path, "rigid_body", 20.0))).chain
    assert default is not None and default["fallbacks"] == 0
    assert chain["adapt_shares"]["monitor"] > 0.8  # measured 0.83 (tripped at 3.4 s)


def test_each_trip_of_a_cause_doubles_its_hold() -> None:
    monitor = AdaptationMonitor(radius=1.0, resume_samples=2)
    theta = np.zeros((6, 3))
    holds = []
    for _ in range(3):
        for _ in range(3):
            change = monitor.observe(implausible=True, theta_hat=theta)
        assert change is True and monitor.cause == CAUSE_IMPLAUSIBLE
        clean = 0
        while monitor.observe(implausible=False, theta_hat=theta) is not False:
            clean += 1
        holds.append(clean + 1)
    assert holds == [2, 4, 8]
    assert monitor.trips_by_cause == {CAUSE_SAFE_SET: 0, CAUSE_IMPLAUSIBLE: 3}


def test_a_safe_set_trip_resumes_only_from_inside_half_the_radius() -> None:
    monitor = AdaptationMonitor(radius=1.0, resume_samples=2)
    inside, at_bound = np.full((2, 2), 0.2), np.full((2, 2), 0.5)  # norms 0.4 and 1.0
    assert monitor.observe(implausible=False, theta_hat=np.full((2, 2), 0.45)) is None  # 0.9: in S
    assert monitor.observe(implausible=False, theta_hat=at_bound) is True
    held = monitor.restart_point(at_bound)
    assert np.linalg.norm(held) == pytest.approx(0.9) and not monitor.resumable(held)
    assert all(monitor.observe(implausible=False, theta_hat=held) is None for _ in range(100)), "never resumes"
    fresh = AdaptationMonitor(radius=1.0, resume_samples=2)
    assert fresh.observe(implausible=False, theta_hat=np.full((2, 2), np.nan)) is True
    held = fresh.restart_point(np.full((2, 2), np.nan))
    assert np.all(held == 0.0) and fresh.resumable(held), "no safe estimate seen: start again from 0"
    assert fresh.observe(implausible=False, theta_hat=held) is None
    assert fresh.observe(implausible=False, theta_hat=held) is False
    assert fresh.resumable(inside)


# --- ADAPT and its shares ---------------------------------------------------------------------


def test_state_shares_over_the_last_minute() -> None:
    shares = StateShares(3, window_s=60.0)
    shares.enter(0, 0.0)
    shares.enter(1, 30.0)
    shares.enter(0, 40.0)
    # Exact to one 1 s bucket: at 60.5 s the window holds 1.0..60.5 s.
    assert shares.window_shares(60.5) == pytest.approx([49.5 / 59.5, 10 / 59.5, 0.0])
    assert shares.window_shares(100.0) == pytest.approx([1.0, 0.0, 0.0]), "older than a minute: forgotten"
    assert shares.total_shares(100.0) == pytest.approx([0.9, 0.1, 0.0])
    shares.enter(2, 100.0)
    assert shares.window_shares(130.0) == pytest.approx([29 / 59, 0.0, 30 / 59])


def test_adapt_state_and_reason_follow_the_samples() -> None:
    scenario = load_scenario("paper")
    loop, _ = build_loop(ServiceConfig(), scenario, mavlink.MAVLink(None, srcSystem=1, srcComponent=191))
    assert loop.adapt_state is AdaptState.FALLBACK
    loop.handle(heartbeat(), 0.0)
    assert loop.adapt_reason == "no rate sample yet"
    plant = make_plant(scenario)

    def step(k: int, t_s: float | None = None) -> None:
        t_s = k / scenario.rate_hz if t_s is None else t_s
        loop.handle(_sample(t_s, plant.rates_rad_s, plant, False), t_s)
        plant.step(loop.output.controller.output.u.copy(), np.ones(6))

    step(0)
    assert (loop.adapt_state, loop.adapt_reason) == (AdaptState.GATE, "first sample")
    step(1)
    step(2)
    assert (loop.adapt_state, loop.adapt_reason) == (AdaptState.LEARNING, "")
    step(3, 0.5)  # 0.3 s after the last: three periods, within the stale gap of five
    assert (loop.adapt_state, loop.adapt_reason) == (AdaptState.GATE, "3.0 periods since the last accepted sample")
    loop.check_stale(2.0)
    assert (loop.adapt_state, loop.adapt_reason) == (AdaptState.FALLBACK, "telemetry stale")
    report = loop.adaptation_report(2.0)
    assert report["state"] == "fallback" and set(report["shares_last_60_s"]) == {
        "learning", "gate", "monitor", "fallback", "off"}
    assert sum(report["shares_last_60_s"].values()) == pytest.approx(1.0, abs=1e-3)
    [adapt] = [m for m in loop.health_messages(0) if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "ADAPT"]
    assert adapt.value == float(AdaptState.FALLBACK)
    off, _ = build_loop(ServiceConfig(), without_adaptation(scenario), mavlink.MAVLink(None))
    off.handle(heartbeat(), 0.0)
    off.handle(_sample(0.0, np.zeros(3), plant, False), 0.0)
    assert (off.adapt_state, off.adapt_reason) == (AdaptState.OFF, "adaptation disabled by the scenario")


def test_health_file_and_log_line_carry_the_adaptation_state(tmp_path) -> None:
    health = tmp_path / "health.json"
    config = ServiceConfig(health_file=health)
    service = Service(config, load_scenario("paper"))
    loop = service.loop
    loop.handle(heartbeat(), 0.0)
    plant = make_plant(load_scenario("paper"))
    for k in range(30):
        loop.handle(_sample(k / 10, plant.rates_rad_s, plant, False), k / 10)
        plant.step(loop.output.controller.output.u.copy(), np.ones(6))
    service._write_health_file(3.0)
    data = json.loads(health.read_text())
    assert data["adapt"]["state"] == "learning" and data["adapt"]["reason"] == ""
    # The first sample (0 to 0.1 s) is not learnt from: there is no step before it.
    assert data["adapt"]["shares_last_60_s"]["learning"] == pytest.approx(2.9 / 3.0, abs=1e-4)
    assert data["sample_rate"] == {"rate_hz": 10.0, "measured_hz": pytest.approx(10.0), "action": "agrees",
                                   "text": None}
    assert (data["fallbacks"], data["frozen_sensor"]) == (0, 0)
    assert service.status_line(3.0) == ("companion: ACTIVE, 30 commands, 0 skipped, adapt learning; last 60 s: "
                                        "learning 97 %, gate 3 %")


def test_effectiveness_worker_answers_without_being_waited_for() -> None:
    scenario = load_scenario("hover_motor_fault")
    loop, _ = build_loop(ServiceConfig(telemetry="highres_imu"), scenario, mavlink.MAVLink(None))
    assert loop.output.effectiveness_is_costly, "moments_and_thrust: a linear programme"
    worker = EstimateWorker()
    jobs = []

    def job():
        jobs.append(loop.output.effectiveness_job())
        return jobs[-1]

    try:
        assert worker.latest(job) is None, "submitting does not wait for the worker's answer"
        assert worker.latest(job) is None and len(jobs) == 1, "one estimate at a time"
        deadline = time.monotonic() + 60.0
        while (result := worker.latest(job)) is None:
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        worker.close()
    np.testing.assert_array_equal(result, loop.output.effectiveness_estimate())
    paper, _ = build_loop(ServiceConfig(), load_scenario("paper"), mavlink.MAVLink(None))
    assert not paper.output.effectiveness_is_costly
    np.testing.assert_array_equal(paper.output.effectiveness_job()(), paper.output.effectiveness_estimate())


# --- processes (real time, loopback) ----------------------------------------------------------


def _statustexts(tlog: Path, component: int = 191) -> list[str]:
    """The STATUSTEXT lines ``component`` wrote, MAVLink 2 chunks (same ``id``) joined."""
    texts: list[str] = []
    chunked: dict[int, str] = {}
    for _, msg in read_tlog(tlog):
        if msg.get_type() != "STATUSTEXT" or msg.get_srcComponent() != component:
            continue
        if msg.id == 0:
            texts.append(msg.text)
        elif msg.chunk_seq == 0:
            chunked[msg.id] = msg.text
            texts.append(msg.text)
        else:
            chunked[msg.id] += msg.text
            texts[-1] = chunked[msg.id]
    return texts


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_frozen_gyro_on_the_stub_hands_control_back_within_a_second(tmp_path) -> None:
    """The must-show over UDP in real time: the stub's gyro frozen from 10 s on (simulation.gyro_stuck_at_s;
    the plant keeps moving): the companion's last command within 1 s of the onset, a STATUSTEXT naming the
    rate sensor, theta_hat unchanged after the onset."""
    scenario_path = tmp_path / "stuck.yaml"
    mapping = yaml.safe_load(Path(__file__).parents[2].joinpath("scenarios/ardupilot_hex_fault.yaml").read_text())
    mapping.update(duration_s=13.0, simulation={"gyro_stuck_at_s": 10.0})
    scenario_path.write_text(yaml.safe_dump(mapping))
    scenario = load_scenario(scenario_path)
    tlog = tmp_path / "stuck.tlog"
    config = ServiceConfig(scenario=str(scenario_path), connect="udpin://127.0.0.1:0", tlog=tlog)
    service = Service(config, scenario, limits=RunLimits(duration_s=30.0), record=True)

    async def body() -> None:
        task = asyncio.create_task(service.run())
        while service.link is None or service.link.local_address is None:
            await asyncio.sleep(0.01)
        stub = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "sitl_stub", "--scenario", str(scenario_path),
            "--connect", f"udpout://127.0.0.1:{service.link.local_address[1]}", "--duration", "12",
            stdout=asyncio.subprocess.DEVNULL)
        try:
            async with asyncio.timeout(60):
                await stub.wait()
        finally:
            service.stop()
            await task

    asyncio.run(body())
    trajectory = service.trajectory()
    assert trajectory is not None
    commanded_s = trajectory.t_s  # reference time of each answered sample (0 = the first)
    onset_s = 10.0 - (service.loop._t0_s or 0.0)
    last_s = float(commanded_s[-1])
    print(f"last command {last_s - onset_s:.3f} s after the onset")
    assert onset_s <= last_s < onset_s + 1.0
    after = commanded_s > onset_s  # the stub's sample at 10 s is live, the next repeats it
    assert np.array_equal(trajectory.theta_hat[after], np.broadcast_to(trajectory.theta_hat[~after][-1],
                                                                        trajectory.theta_hat[after].shape))
    assert [t for t in _statustexts(tlog) if t.startswith("companion: rate sensor frozen")]
    assert service.loop.state is LoopState.SENSOR_FAULT


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_stub_streaming_at_half_rate_hz_is_redesigned_over_udp(tmp_path) -> None:
    """sitl-stub --telemetry-hz 50 against a 100 Hz scenario: the companion says once, in STATUSTEXT and
    its health file, that it re-designed for 50 Hz, and learns (ADAPT learning)."""
    health = tmp_path / "health.json"
    tlog = tmp_path / "half.tlog"
    scenario_path = tmp_path / "half.yaml"
    mapping = yaml.safe_load(Path(__file__).parents[2].joinpath("scenarios/hover_motor_fault.yaml").read_text())
    mapping["duration_s"] = 6.0
    scenario_path.write_text(yaml.safe_dump(mapping))
    config = ServiceConfig(scenario=str(scenario_path), connect="udpin://127.0.0.1:0", tlog=tlog,
                           health_file=health, telemetry="highres_imu")
    service = Service(config, load_scenario(scenario_path), limits=RunLimits(duration_s=30.0))

    async def body() -> None:
        task = asyncio.create_task(service.run())
        while service.link is None or service.link.local_address is None:
            await asyncio.sleep(0.01)
        stub = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "sitl_stub", "--scenario", str(scenario_path), "--connect",
            f"udpout://127.0.0.1:{service.link.local_address[1]}", "--telemetry-hz", "50", "--highres-imu",
            "--duration", "5", stdout=asyncio.subprocess.DEVNULL)
        try:
            async with asyncio.timeout(60):
                while not health.exists() or json.loads(health.read_text())["commands"] < 150:
                    await asyncio.sleep(0.1)
        finally:
            stub.terminate()
            await stub.wait()
            service.stop()
            await task

    asyncio.run(body())
    text = "companion: rate samples arrive at 50 Hz, not rate_hz 100 Hz: re-designed for 50 Hz (sample gate, " \
           "reference model, learning-rate bound)"
    assert _statustexts(tlog).count(text) == 1
    data = json.loads(health.read_text())
    assert data["sample_rate"]["action"] == "redesigned" and data["sample_rate"]["text"] == text
    assert data["adapt"]["state"] == "learning"
    assert service.loop.scenario.rate_hz == 50.0
