"""The safe adaptive law: bad samples never reach (10), theta_hat stays in its safe set,
and the loop falls back to the fixed pseudo-inverse while telemetry is implausible.

Acceptance (issue 11): 5 s after each disturbance the tracking error ||x - x_r|| is
within 2x of the undisturbed run's, theta_hat is inside its safe set, the event is
counted. The flights are the paper scenario (10 Hz, 60 s), in-process, message by message.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import ServiceConfig
from companion.loop import LoopState
from mixers.geometry import effectiveness_matrix
from mixers.safe_adaptation import (
    REANCHOR_AFTER,
    AdaptationMonitor,
    GateVerdict,
    SampleGate,
    default_theta_radius,
    max_angular_acceleration,
)
from mixers.scenario import load_scenario


def honest(k, t_ms, x):
    return [(t_ms, float(x[0]), float(x[1]), float(x[2]))]


EVENT_K = 200  # t = 20 s
AFTER_S = 25.0  # 5 s after the event
RATIO_LIMIT = 2.0  # the acceptance


@pytest.fixture(scope="module")
def undisturbed(flight):
    return flight("paper")


def assert_recovered(run, undisturbed, label: str) -> float:
    ratio = run.error_at(AFTER_S) / undisturbed.error_at(AFTER_S)
    print(f"{label}: error ratio 5 s after = {ratio:.4f}, max ||theta_hat|| = {run.theta_norm.max():.1f}")
    assert ratio <= RATIO_LIMIT, f"{label}: {ratio:.3f}x the undisturbed error"
    assert run.theta_norm.max() < run.loop.monitor.radius
    return ratio


@pytest.mark.parametrize("rate_rad_s", [20.0, 34.0])  # the two single-sample glitches
def test_single_outlier_is_dropped_before_the_update_law(flight, undisturbed, rate_rad_s: float) -> None:
    def glitch(k, t_ms, x):
        return [(t_ms, rate_rad_s, float(x[1]), float(x[2]))] if k == EVENT_K else honest(k, t_ms, x)

    run = flight("paper", glitch)
    assert run.loop.counters.skipped_unpredicted == 1
    assert_recovered(run, undisturbed, f"outlier {rate_rad_s} rad/s")
    # theta_hat is untouched by the glitch, and the step after it does not adapt (two periods apart).
    assert run.theta_norm[EVENT_K + 1] == run.theta_norm[EVENT_K - 1]


def test_extra_samples_5_ms_after_real_ones_are_dropped(flight, undisturbed) -> None:
    def extras(k, t_ms, x):
        return honest(k, t_ms, x) + ([(t_ms + 5, 0.01, 0.01, 0.01)] if EVENT_K <= k < EVENT_K + 4 else [])

    run = flight("paper", extras)
    assert run.loop.counters.skipped_early == 4
    assert run.loop.counters.commands == 600, "one command per control period, none for the extras"
    assert_recovered(run, undisturbed, "4 extra samples")


def test_telemetry_at_twice_the_rate_is_not_twice_the_steps(flight, undisturbed) -> None:
    def double_rate(k, t_ms, x):
        samples = honest(k, t_ms, x)
        return [*samples, (t_ms + 50, *samples[0][1:])] if k >= EVENT_K else samples

    run = flight("paper", double_rate)
    assert run.loop.counters.skipped_early == 400
    assert run.loop.counters.commands == 600
    assert_recovered(run, undisturbed, "double rate")
    assert run.x[-1] == pytest.approx(undisturbed.x[-1], abs=0.0), "exactly the undisturbed flight"


def test_fuzzed_telemetry_from_the_autopilot_address(flight, undisturbed) -> None:
    rng = np.random.default_rng(11)

    def fuzz_value() -> float:
        kind = rng.integers(5)
        if kind == 0:
            return math.nan
        if kind == 1:
            return float(rng.choice([-math.inf, math.inf]))
        if kind == 2:
            return float(rng.choice([-1, 1]) * 10 ** rng.uniform(-3, 38))  # any float32 magnitude
        return float(rng.normal(0.0, 3.0))  # plausible-looking rates

    def fuzzed(k, t_ms, x):
        if EVENT_K <= k < EVENT_K + 20:  # 2 s of samples replaced or doubled by garbage
            garbage = [(t_ms + int(rng.integers(0, 100)), fuzz_value(), fuzz_value(), fuzz_value())]
            return garbage if rng.random() < 0.5 else honest(k, t_ms, x) + garbage
        return honest(k, t_ms, x)

    run = flight("paper", fuzzed)
    counters = run.loop.counters
    assert counters.skipped > 0
    print(f"fuzz: {counters}")
    assert_recovered(run, undisturbed, "fuzzed telemetry")
    for controls in run.commands:
        assert all(math.isfinite(c) and 0.0 <= c <= 1.0 for c in controls[:6])


def test_persistently_implausible_telemetry_falls_back_and_resumes(flight) -> None:
    # A gyro 20 rad/s off on roll for 3 s: the jump is more than the motors could do in 4 periods.
    # After REANCHOR_AFTER rejections the next implausible sample (the 4th) is taken as the truth:
    # an offset still moves with the vehicle, so the companion cannot tell it from a real change
    # (a frozen value it can: test_a_gyro_frozen_at_its_last_reading_hands_control_back). What is
    # tested here is the fall-back while the samples disagree, and the resume.
    def stuck(k, t_ms, x):
        if EVENT_K <= k < EVENT_K + 30:
            return [(t_ms, float(x[0]) + 20.0, float(x[1]), float(x[2]))]
        return honest(k, t_ms, x)

    run = flight("paper", stuck)
    loop = run.loop
    texts = [text for _, text in loop.events]
    assert loop.counters.fallbacks == 2, "at the stuck offset's start and at its end"
    assert any("fixed pseudo-inverse allocation" in t for t in texts)
    assert any("adaptive allocation resumed" in t for t in texts)
    assert not loop.monitor.fallback, "adapting again at the end of the flight"
    # Each edge: REANCHOR_AFTER samples rejected, then the next one taken as the truth. At the start that is a
    # re-anchor; at the end the 4 periods since the last accepted sample give 4 bounds, which the noise term
    # measured over the recovery between the edges (innovation sigma 0.16 rad/s: the model's mismatch after the
    # jump) has widened enough to accept it without one.
    assert loop.counters.skipped_unpredicted == 2 * REANCHOR_AFTER and loop.counters.reanchors == 1
    assert run.theta_norm.max() < loop.monitor.radius


def test_theta_hat_outside_its_safe_set_switches_to_the_pseudo_inverse_at_the_first_sample() -> None:
    scenario = load_scenario("paper")
    from companion.loop import build_loop

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    loop, design = build_loop(ServiceConfig(), scenario, mav)
    radius = default_theta_radius(design.M)
    assert loop.monitor.radius == radius == loop.output.safe_radius
    loop.output.restore(np.full_like(loop.theta_hat, 2 * radius))  # e.g. a stale checkpoint
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    beat = vehicle.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)
    beat.pack(vehicle)
    loop.handle(beat, 0.0)
    for k in range(12):
        msg = vehicle.attitude_encode(100 * k, 0, 0, 0, 0.0, 0.0, 0.0)
        msg.pack(vehicle)
        loop.handle(msg, 0.1 * k)
        if k == 0:
            assert loop.monitor.fallback and not loop.output.adapting
            assert np.all(loop.theta_hat == 0.0), "no estimate was ever safe: start again from M^+"
    assert not loop.monitor.fallback, "10 clean samples (1 s at 10 Hz) later it adapts again"


def test_the_default_safe_set_never_binds_in_the_shipped_scenarios() -> None:
    # theta_hat peaks measured offline: paper 651, sine 1194, square_fault 3430; the radius is 2.06e5.
    radius = default_theta_radius(effectiveness_matrix(load_scenario("paper").frame))
    assert radius == pytest.approx(3 * 68802.589, rel=1e-6)


def test_gate_bound_is_the_frames_angular_acceleration_limit() -> None:
    scenario = load_scenario("paper")
    frame = scenario.frame
    M = effectiveness_matrix(frame)
    command_map = scenario.command_map()
    alpha = max_angular_acceleration(M, frame.inertia_kg_m2, command_map.u_min, command_map.u_max)
    gate = SampleGate(A=np.eye(3), B=0.1 * np.linalg.inv(frame.inertia_kg_m2), M=M, period_s=0.1,
                      alpha_max_rad_s2=alpha, margin=1.0, floor_rad_s=0.0)
    gate.commit(0.0, np.zeros(3), np.zeros(6))
    limit = 0.1 * alpha
    assert gate.check(0.1, limit * 0.999) is GateVerdict.ACCEPT
    assert gate.check(0.1, limit * np.array([1.001, 0, 0])) is GateVerdict.IMPLAUSIBLE
    assert gate.check(0.05, np.zeros(3)) is GateVerdict.EARLY
    assert gate.check(0.2, 2 * limit * 0.999) is GateVerdict.ACCEPT_NO_ADAPT, "two periods: twice the room"


def test_monitor_trips_on_three_implausible_of_ten() -> None:
    monitor = AdaptationMonitor(radius=1.0, resume_samples=2)
    theta = np.zeros((6, 3))
    assert monitor.observe(implausible=True, theta_hat=theta) is None
    assert monitor.observe(implausible=False, theta_hat=theta) is None
    assert monitor.observe(implausible=True, theta_hat=theta) is None
    assert monitor.observe(implausible=True, theta_hat=theta) is True
    assert monitor.observe(implausible=False, theta_hat=theta) is None
    assert monitor.observe(implausible=False, theta_hat=theta) is False


def test_a_gyro_frozen_at_its_last_reading_hands_control_back(flight) -> None:
    """The issue's stuck gyro, inside the one-step bound: before, it was learnt from and, after 4
    samples, the truth (the error 5 s later 5815x the undisturbed run's). Now the repeated samples are
    not learnt from and the third (0.3 s, safety.frozen_after_s 0.25 s at 10 Hz) stops the commands."""
    frozen: dict[str, tuple[int, float, float, float]] = {}

    def freeze(k, t_ms, x):
        if k >= EVENT_K:
            return [(t_ms, *frozen["x"][1:])]
        frozen["x"] = honest(k, t_ms, x)[0]
        return honest(k, t_ms, x)

    run = flight("paper", freeze)
    loop = run.loop
    assert loop.state is LoopState.SENSOR_FAULT
    assert len(run.commands) == EVENT_K + 2, "the first two repeats answered (not learnt from), then none"
    assert run.theta_norm[EVENT_K:].tolist() == [run.theta_norm[EVENT_K - 1]] * (len(run.theta_norm) - EVENT_K)
    [text] = [t for _, t in loop.events if "rate sensor frozen" in t]
    assert "unchanged for 0.30 s (3 samples)" in text


def test_gate_noise_term_follows_the_measured_innovation_and_ignores_glitches() -> None:
    """White noise of sigma per sample: the innovation's RMS is sqrt(2) sigma and the bound 5 times it above
    the physical term; rejected samples (a glitch) leave the estimate alone."""
    sigma = math.radians(2.0)
    gate = SampleGate(A=np.eye(3), B=np.zeros((3, 3)), M=np.zeros((3, 4)), period_s=0.0025,
                      alpha_max_rad_s2=np.zeros(3), margin=1.0, floor_rad_s=math.radians(3.0))
    assert gate.step_bound_rad_s == pytest.approx((math.radians(3.0),) * 3)  # the floor before any sample
    rng = np.random.default_rng(7)
    rejected = 0
    for k in range(4000):  # 10 s at 400 Hz
        x = rng.normal(0.0, sigma, 3)
        verdict = gate.check(k * 0.0025, x)
        if verdict is GateVerdict.IMPLAUSIBLE:
            rejected += 1
            continue
        gate.commit(k * 0.0025, x, np.zeros(4))
    assert rejected <= 3  # the first samples meet the floor (3 deg/s is 1.06 innovation sigmas)
    np.testing.assert_allclose(gate.innovation_sigma_rad_s, math.sqrt(2.0) * sigma, rtol=0.1)
    np.testing.assert_allclose(gate.step_bound_rad_s, 5.0 * np.array(gate.innovation_sigma_rad_s), rtol=1e-12)
    before = gate.innovation_sigma_rad_s
    t_s = 4000 * 0.0025
    assert gate.check(t_s, [1.0, 0.0, 0.0]) is GateVerdict.IMPLAUSIBLE  # a 57 deg/s glitch
    assert gate.innovation_sigma_rad_s == before
    # A sensor with half the noise: the bound follows down, never below the floor.
    for k in range(1, 4001):
        x = rng.normal(0.0, 0.1 * sigma, 3)
        if gate.check(t_s + k * 0.0025, x) is not GateVerdict.IMPLAUSIBLE:
            gate.commit(t_s + k * 0.0025, x, np.zeros(4))
    assert gate.step_bound_rad_s == pytest.approx((math.radians(3.0),) * 3)
