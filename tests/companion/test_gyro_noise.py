"""Gyro noise and the windowed noise-robust update law of mixers.allocation.noise_robust (docs/thrust_allocation.md,
'Gyro noise'): the hover and square-fault targets with 0.2 deg/s (1 sigma) of white gyro noise on both frames,
no drift over a long noisy hover, the law's own Lyapunov statements, and the options' parsing."""

import dataclasses

import numpy as np
import pytest

from companion.simulation import simulate
from companion.trajectory import run_summary
from mixers.allocation import AdaptiveAllocator
from mixers.errors import ConfigError
from mixers.scenario import ControllerChoice, Fault, load_scenario, scenario_from_mapping

NOISE_DEG_S = 0.2
#: ||e|| of a perfect controller is the noise itself, sqrt(3) sigma (rad/s); the final-error bounds are a
#: multiple of it, per frame (below).
NOISE_FLOOR_RAD_S = np.sqrt(3.0) * np.deg2rad(NOISE_DEG_S)
#: Hover, motor 1-6 at 65 %, seed 1 (test_hover_with_gyro_noise_each_motor): tilt (deg) and final ||e|| (times
#: the floor) at about 1.5 times the largest measured, within issue 9's 2 deg target. Measured: tilt 0.66-0.81 deg,
#: final 1.21-1.90 times the floor on paper_hexacopter; 1.08-1.60 deg, 0.97-1.17 times on hex_x.
HOVER_BOUNDS = {"hover_motor_fault": (1.2, 2.8), "hover_motor_fault_hex_x": (2.0, 1.8)}


#: The paper's reference model, which the hover scenarios had when these figures were measured.
PAPER_A_M = [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]


def windowed(scenario):
    """The controller this file is about: the paper's reference-model feedback with the windowed law (10w)/(10l)
    and clipped commands (the rigid body's defaults are INDI and the filtered law now; tests/companion/
    test_noise_baselines.py holds those)."""
    return dataclasses.replace(
        scenario, control=ControllerChoice(feedback="reference_model", product_default=False),
        continuous_A=np.array(PAPER_A_M),
        adaptation=dataclasses.replace(scenario.adaptation, law="windowed"),
        allocation=dataclasses.replace(scenario.allocation, desaturation="clip"))


def load(name):
    return windowed(load_scenario(name))


def with_options(scenario, *, gyro_noise_deg_s=None, faults=None, duration_s=None, **adaptation):
    if adaptation:
        scenario = dataclasses.replace(scenario, adaptation=dataclasses.replace(scenario.adaptation, **adaptation))
    if gyro_noise_deg_s is not None:
        scenario = dataclasses.replace(scenario, simulation=dataclasses.replace(
            scenario.simulation, gyro_noise_rad_s=np.deg2rad(gyro_noise_deg_s), seed=1))
    if faults is not None:
        scenario = dataclasses.replace(scenario, faults=faults)
    if duration_s is not None:
        scenario = dataclasses.replace(scenario, duration_s=duration_s)
    return scenario


def plain(scenario):
    """The one-step law (10') without window, axis gains or leak: what flew before the noise-robust law."""
    return with_options(scenario, window_s=0.0, axis_gain=np.ones(3), leak_time_s=None)


def fly(scenario):
    design = scenario.design()
    controller = scenario.controller(design)
    trajectory = simulate(scenario, design=design, controller=controller)
    return trajectory, run_summary(trajectory, scenario, controller), controller


def hover_with_noise(name, motor):
    faults = (Fault(time_s=5.0, motor=motor, effectiveness=0.65),)
    return with_options(load(name), gyro_noise_deg_s=NOISE_DEG_S, faults=faults)


def check_flight(name, summary):
    tilt_deg, floor_multiple = HOVER_BOUNDS[name]
    assert summary["max_tilt_deg"] < tilt_deg
    assert summary["final_error_rad_s"] < floor_multiple * NOISE_FLOOR_RAD_S


def names_the_motor(summary, motor):
    return int(np.argmin(summary["effectiveness_estimate"])) == motor - 1


def check_hover(name, summary, motor):
    check_flight(name, summary)
    assert names_the_motor(summary, motor), f"EFF {np.round(summary['effectiveness_estimate'], 3).tolist()}"


@pytest.mark.parametrize("name", ["hover_motor_fault", "hover_motor_fault_hex_x"])
def test_hover_with_gyro_noise_on_both_frames(name):
    """Motor 1 at 65 %, 0.2 deg/s of gyro noise, eta0: auto and the default (auto) robustness: the one-step law
    diverged here (54 and 91 rad/s); measured tilt 0.716 / 1.379 deg, final 1.37 / 0.97 times the noise floor.
    Seed 1; over seeds 1-8 hex_x reaches 2.005 deg (seed 3, attitude wander at the end of the run)."""
    scenario = hover_with_noise(name, 1)
    assert scenario.adaptation.eta0 == "auto" and scenario.adaptation.window_s == "auto"
    _, summary, controller = fly(scenario)
    assert isinstance(controller.allocator, AdaptiveAllocator) and controller.allocator.learning is not None
    check_hover(name, summary, 1)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["hover_motor_fault", "hover_motor_fault_hex_x"])
@pytest.mark.parametrize("motor", range(1, 7))
def test_hover_with_gyro_noise_each_motor(name, motor):
    _, summary, _ = fly(hover_with_noise(name, motor))
    print(f"{name} motor {motor}: tilt {summary['max_tilt_deg']:.3f} deg, "
          f"final {summary['final_error_rad_s']:.3g} rad/s, "
          f"EFF {np.round(summary['effectiveness_estimate'], 3).tolist()}")
    check_hover(name, summary, motor)
    # The health estimate (mixers.health) reads the weak motor, not only names it: issue 22's bound.
    truth = np.ones(6)
    truth[motor - 1] = 0.65
    assert np.max(np.abs(np.array(summary["effectiveness_estimate"]) - truth)) <= 0.05


@pytest.mark.parametrize("name", ["square_fault_rigid_body", "square_fault_rigid_body_hex_x"])
def test_square_fault_with_gyro_noise(name):
    """0.2 deg/s of noise: measured RMS 0.00823 and 0.00883 rad/s, final ||e|| 1.37 and 1.44 times the noise
    floor; bounds about 1.5 times that (issue 9's RMS target was 0.05)."""
    _, summary, _ = fly(with_options(load(name), gyro_noise_deg_s=NOISE_DEG_S))
    rms_bound = {"square_fault_rigid_body": 0.0125, "square_fault_rigid_body_hex_x": 0.0135}[name]
    assert summary["rms_error_rad_s"] < rms_bound
    assert summary["final_error_rad_s"] < 2.2 * NOISE_FLOOR_RAD_S


@pytest.mark.parametrize("name", ["hover_motor_fault", "hover_motor_fault_hex_x"])
def test_no_drift_over_a_long_noisy_hover(name):
    """60 s of hover without a fault, 0.2 deg/s of noise: the one-step law's theta_hat drifts until the motors
    saturate and the vehicle spins up; the noise-robust law's stays below the norm the fault itself needs."""
    noisy = with_options(load(name), gyro_noise_deg_s=NOISE_DEG_S, faults=(), duration_s=60.0)
    _, one_step, _ = fly(plain(noisy))
    assert one_step["final_error_rad_s"] > 50.0  # measured 107 and 177 rad/s
    trajectory, robust, _ = fly(noisy)
    fault_trajectory, _, _ = fly(load(name))  # noise-free, motor 1 at 65 %
    needed = np.linalg.norm(fault_trajectory.theta_hat[-1])
    # ||theta_hat||_F per 10 s: stationary noise, no trend (measured RMS 0.71-0.76 and 0.97-1.08 times the norm
    # the fault needs in every segment, largest over smallest 1.07 and 1.12; peaks 2.22 and 2.34 times it).
    segments = np.array_split(np.linalg.norm(trajectory.theta_hat, axis=(1, 2)), 6)
    rms = np.array([np.sqrt(np.mean(segment**2)) for segment in segments])
    assert rms.max() < 1.25 * rms.min()
    assert max(segment.max() for segment in segments) < 3.0 * needed
    # Measured final 1.47 and 1.83 times the floor, tilt 0.366 and 1.33 deg.
    assert robust["final_error_rad_s"] < 2.8 * NOISE_FLOOR_RAD_S
    assert robust["max_tilt_deg"] < {"hover_motor_fault": 0.55, "hover_motor_fault_hex_x": 2.0}[name]


def parameter_lyapunov(scenario, trajectory, controller):
    """W(k) = tr(theta_tilde^T Lambda theta_tilde) and the Lambda-norm of theta_tilde's and theta*'s moment
    columns, with theta* = (M Lambda)^+ [I 0] - M_T^+ (M Lambda (M_T^+ + theta*) = [I 0])."""
    inputs = controller.inputs
    lam = np.diag(scenario.effectiveness)
    theta_star = np.linalg.pinv(inputs.M @ lam) @ np.eye(3, 4) - np.linalg.pinv(inputs.M_v)
    tilde = trajectory.theta_hat - theta_star
    W = np.einsum("kij,ii,kij->k", tilde, lam, tilde)
    moments = np.sqrt(np.einsum("kij,ii,kij->k", tilde[:, :, :3], lam, tilde[:, :, :3]))
    star = np.sqrt(np.trace(theta_star[:, :3].T @ lam @ theta_star[:, :3]))
    return W, moments, star


def linear_thrust_form(name, **adaptation):
    scenario = load(name)
    scenario = dataclasses.replace(
        scenario, faults=(),  # the argument assumes a constant Lambda
        allocation=dataclasses.replace(scenario.allocation, axes="moments_and_thrust", allocator="adaptive"),
        adaptation=dataclasses.replace(scenario.adaptation, eta0=None, eta0_override=False, **adaptation))
    return scenario


@pytest.mark.parametrize("name", ["paper", "square_fault", "sine"])
@pytest.mark.parametrize("window_s", [0.0, 0.3])
def test_windowed_gain_step_never_increases_the_parameter_lyapunov_function(name, window_s):
    """Without the leak, (10w) with the frame's axis gains and eta0 just under (19'): W never increases, on the
    linear model (the proof's world) fed absolute squared speeds."""
    scenario = linear_thrust_form(name, window_s=window_s, leak_time_s=None)
    trajectory, _, controller = fly(scenario)
    assert isinstance(controller.allocator, AdaptiveAllocator) and controller.allocator.learning is not None
    W, _, _ = parameter_lyapunov(scenario, trajectory, controller)
    # W moves once per window, at every update (measured 599 of 599 steps on paper, 199 with 3-step windows).
    updates = (len(W) - 1) // scenario.noise_robustness().window_steps
    assert abs(np.count_nonzero(np.diff(W)) - updates) <= 1
    assert np.diff(W).max() <= 1e-12 * W.max(), f"W rose by {np.diff(W).max():.3g}"
    assert W[-1] < W[0]


@pytest.mark.parametrize("name", ["paper", "square_fault", "sine"])
@pytest.mark.parametrize("leak_time_s", [0.3, 3.0])
def test_leak_keeps_the_parameter_error_bounded(name, leak_time_s):
    """With the leak (10l): at every step W does not increase, or the moment part of theta_tilde is already
    inside the ball of theta*'s moment part (the sigma-modification statement of the module docstring)."""
    scenario = linear_thrust_form(name, window_s=0.3, leak_time_s=leak_time_s)
    trajectory, summary, controller = fly(scenario)
    W, moments, star = parameter_lyapunov(scenario, trajectory, controller)
    rose = np.flatnonzero(np.diff(W) > 1e-12 * W.max())
    assert np.all(moments[rose + 1] < star * (1.0 + 1e-12))
    assert W.max() <= W[0] * (1.0 + 1e-12) or moments.max() < star
    # Measured final ||e|| 1.38e-4 and 1.21e-4 (paper), 4.25e-4 and 4.07e-4 (square_fault), 6.13e-4 (sine) rad/s.
    bound = {"paper": 2e-4, "square_fault": 6.5e-4, "sine": 9e-4}[name]
    assert np.isfinite(summary["final_error_rad_s"]) and summary["final_error_rad_s"] < bound


BASE = {"vehicle": "paper_hexacopter", "rate_hz": 400, "duration_s": 1, "controller": {"feedback": "reference_model"},
        "reference_model": {"continuous_A": [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]},
        "reference": {"type": "constant", "value_deg_s": [0, 0, 0]}, "adaptation": {}}


def test_auto_is_the_paper_law_for_moments_and_robust_for_moments_and_thrust():
    moments = scenario_from_mapping(BASE)
    assert moments.noise_robustness().is_plain
    allocator = moments.controller(moments.design()).allocator
    assert isinstance(allocator, AdaptiveAllocator) and allocator.learning is None
    thrust = scenario_from_mapping({**BASE, "allocation": {"axes": "moments_and_thrust"},
                                    "adaptation": {"law": "windowed"}})
    robust = thrust.noise_robustness()
    assert robust.window_steps == 2 and robust.leak_per_update == pytest.approx(2 / (400 * 0.3))
    # sqrt of the authority ratio: roll and pitch near 1, yaw much lower (docs/thrust_allocation.md: 0.93, 1, 0.28).
    assert robust.axis_gain.max() == 1.0
    np.testing.assert_allclose(robust.axis_gain, [0.9306, 1.0, 0.2835], rtol=0, atol=5e-5)
    assert thrust.controller(thrust.design()).allocator.learning is not None


def test_explicit_options_and_bad_values():
    scenario = scenario_from_mapping({**BASE, "adaptation": {"window_s": 0.01, "axis_gain": [1, 1, 0.5],
                                                              "leak_time_s": None}})
    robust = scenario.noise_robustness()
    assert robust.window_steps == 4 and robust.axis_gain.tolist() == [1.0, 1.0, 0.5] and robust.leak_per_update == 0
    bad = [("window_s", -1, "-1"), ("axis_gain", [1, 0, 1], "0.0"), ("axis_gain", [1, 1.5, 1], "1.5"),
           ("leak_time_s", 0, "0")]
    for key, value, shown in bad:
        with pytest.raises(ConfigError, match=rf"{key}.*{shown}"):
            scenario_from_mapping({**BASE, "adaptation": {key: value}})
