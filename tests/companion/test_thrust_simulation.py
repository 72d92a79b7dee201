"""Closed loop with moments and thrust allocated (issue 9): hover with a failed motor, the square
fault on the rigid body, the generalised Lyapunov function, and the paper unchanged."""

import dataclasses
import math

import numpy as np
import pytest

from companion.simulation import simulate
from companion.trajectory import run_summary
from mixers.scenario import ControllerChoice, Fault, load_scenario


def configured(name, *, axes=None, allocator=None, enabled=True, eta0="keep", faults=None, paper_feedback=False):
    """The scenario with its allocation form, allocator, learning and faults changed; ``paper_feedback``: the
    paper's reference-model law (no integrator) instead of the rigid body's default (INDI)."""
    scenario = load_scenario(name)
    if paper_feedback:
        scenario = dataclasses.replace(
            scenario, control=ControllerChoice(feedback="reference_model", product_default=False),
            adaptation=dataclasses.replace(scenario.adaptation, law="paper"))
    allocation = scenario.allocation
    if axes is not None:
        allocation = dataclasses.replace(allocation, axes=axes, allocator=allocator)
    adaptation = dataclasses.replace(scenario.adaptation, enabled=enabled)
    if eta0 != "keep":
        adaptation = dataclasses.replace(adaptation, eta0=eta0, eta0_override=False)
    scenario = dataclasses.replace(scenario, allocation=allocation, adaptation=adaptation)
    return scenario if faults is None else dataclasses.replace(scenario, faults=faults)


def fly(scenario):
    design = scenario.design()
    controller = scenario.controller(design)
    trajectory = simulate(scenario, design=design, controller=controller)
    return trajectory, run_summary(trajectory, scenario, controller)


ABLATION_MOTORS = (1, 4)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["hover_motor_fault", "hover_motor_fault_hex_x"])
@pytest.mark.parametrize("motor", range(1, 7))
def test_hover_with_a_motor_at_65_percent(name, motor):
    """ArduPilot's StabilityPatch case: one motor at 65 % from t = 5 s for 30 s, zero rate command."""
    faults = (Fault(time_s=5.0, motor=motor, effectiveness=0.65),)
    scenario = configured(name, faults=faults)
    assert scenario.allocation.axes == "moments_and_thrust" and scenario.adaptation.eta0 == "auto"
    assert scenario.rate_hz == {"hover_motor_fault": 100.0, "hover_motor_fault_hex_x": 400.0}[name]
    _, thrust = fly(scenario)
    print(f"{name} motor {motor}: thrust form tilt {thrust['max_tilt_deg']:.3f} deg, final "
          f"{thrust['final_error_rad_s']:.3g} rad/s, EFF {np.round(thrust['effectiveness_estimate'], 4).tolist()}")
    # The rigid body's default (INDI, adaptive allocation, filtered law, priority desaturation), every motor:
    # measured tilt 0.406 deg on paper_hexacopter and 0.511-0.619 on hex_x, final ||e|| 4.0-5.2e-6 and
    # 5.8-8.1e-6 rad/s; bounds about 1.5 times the largest.
    tilt_bound, final_bound, eff_atol = {"hover_motor_fault": (0.6, 8e-6, 0.02),
                                         "hover_motor_fault_hex_x": (0.9, 1.2e-5, 0.045)}[name]
    assert thrust["max_tilt_deg"] < tilt_bound
    assert thrust["final_error_rad_s"] < final_bound
    # The diagnosis names the failed motor and is close to the truth on every motor (with 0.05 m/s^2
    # accelerometer noise, measured within 0.0114 on paper_hexacopter and 0.0283 on hex_x).
    estimate = np.array(thrust["effectiveness_estimate"])
    truth = np.ones(6)
    truth[motor - 1] = 0.65
    assert int(np.argmin(estimate)) == motor - 1
    np.testing.assert_allclose(estimate, truth, rtol=0, atol=eff_atol)
    # Beside it, the paper's law (no integrator, the autopilot-bandwidth reference model) leaves the vehicle
    # tilting (measured 30.4 deg on paper_hexacopter, 10.3-12.6 deg on hex_x over every motor), and its
    # pseudo-inverse flips it (168-174 deg). These two ablation rows are flown for a front and a rear motor
    # only: on every motor they cost two thirds of this test's time (about 40 s of the suite) and moved by
    # less than the bounds' margins from motor to motor.
    if motor not in ABLATION_MOTORS:
        return
    _, paper = fly(configured(name, axes="moments", eta0=None, faults=faults, paper_feedback=True))
    _, baseline = fly(configured(name, axes="moments", enabled=False, faults=faults, paper_feedback=True))
    print(f"paper form tilt {paper['max_tilt_deg']:.1f} deg, final {paper['final_error_rad_s']:.3g}; "
          f"pseudo-inverse tilt {baseline['max_tilt_deg']:.1f} deg, final {baseline['final_error_rad_s']:.3g}")
    assert paper["max_tilt_deg"] > {"hover_motor_fault": 20.0, "hover_motor_fault_hex_x": 7.0}[name]
    assert baseline["max_tilt_deg"] > 120.0


@pytest.mark.parametrize("name", ["square_fault_rigid_body", "square_fault_rigid_body_hex_x"])
def test_square_fault_on_the_rigid_body(name):
    scenario = load_scenario(name)
    assert scenario.model == "rigid_body" and scenario.rate_hz >= 100.0
    trajectory, summary = fly(scenario)
    # The default controller: measured RMS 9.16e-3 / final 4.7e-8 rad/s at 100 Hz, 5.82e-3 / 4.0e-8 on hex_x at
    # 400 Hz (the square command's steps through the -20 1/s model; the paper's law with the windowed rule
    # reached RMS 2.8e-3 there by learning the response, without an integrator).
    rms_bound, final_bound = {"square_fault_rigid_body": (0.0137, 7e-8),
                              "square_fault_rigid_body_hex_x": (0.0087, 6e-8)}[name]
    assert summary["rms_error_rad_s"] < rms_bound  # 1.5 times the measured RMS
    assert summary["final_error_rad_s"] < final_bound  # 1.5 times the measured final error
    assert trajectory.theta_hat.shape[1:] == (6, 4)


@pytest.mark.parametrize("name", ["paper", "square_fault", "sine"])
@pytest.mark.parametrize("gamma", [0.1, 1.0, 5.0])
def test_generalised_lyapunov_function_never_increases(name, gamma, lyapunov):
    """V(k) of (15) in the scaled coordinates of the generalised law, with a theta* known in simulation:
    theta* = (M Lambda)^+ [I 0] - M_T^+ satisfies M Lambda (M_T^+ + theta*) = [I 0].
    On the linear model (the proof's world), whose moment includes the trim moment M Lambda w_h^2
    when it is given absolute squared speeds: the thrust column of theta* absorbs it."""
    scenario = configured(name, axes="moments_and_thrust", allocator="adaptive", eta0=None)
    # (15) assumes a constant Lambda; the one-step law (10') itself, without the noise-robust window, axis
    # gains and leak (their own Lyapunov argument: tests/companion/test_gyro_noise.py).
    plain = dataclasses.replace(scenario.adaptation, window_s=0.0, axis_gain=np.ones(3), leak_time_s=None)
    scenario = dataclasses.replace(scenario, faults=(), adaptation=plain)
    design = scenario.design()
    controller = scenario.controller(design)
    eta0 = controller.allocator.learning_rate
    assert type(controller.allocator).__name__ == "AdaptiveAllocator"
    trajectory = simulate(scenario, design=design, controller=controller)
    assert trajectory.theta_hat.shape[1:] == (6, 4)
    inputs, M, lam = controller.inputs, controller.inputs.M, np.diag(scenario.effectiveness)
    theta_star = np.linalg.pinv(M @ lam) @ np.eye(3, 4) - np.linalg.pinv(inputs.M_v)
    V = lyapunov(trajectory.x - trajectory.x_r, trajectory.theta_hat, theta_star, P=design.P, B=inputs.B, lam=lam,
                 eta0=eta0, gamma=gamma, lambda_max_mmt=np.linalg.eigvalsh(M @ M.T).max(), m_star=inputs.m_star)
    increase = np.diff(V)
    assert increase.max() <= 1e-12 * np.abs(V).max(), f"V rose by {increase.max():.3g}"
    assert V[-1] < V[0]
    # Measured 3.39e-6 (paper), 3.04e-5 (square_fault), 8.81e-5 (sine) rad/s: about 1.5 times that.
    bound = {"paper": 5e-6, "square_fault": 4.5e-5, "sine": 1.3e-4}[name]
    assert trajectory.error_norm_rad_s[-1] < bound


def test_paper_unchanged_from_its_printed_values():
    """The default allocation (moments, adaptive) is the paper's arithmetic: these are the values
    `companion simulate paper` printed before moments_and_thrust existed, on an Intel Xeon, where they
    came out equal in every bit through the sixth session. On another CPU OpenBLAS and numpy's SIMD
    loops pick other kernels and round differently in the last bits (an AMD EPYC with AVX-512:
    theta_hat[0][0] 9 ulps off, the rms 2 ulps, the rest equal), so the comparison allows 1e-13
    relative: a change of the law (a term, a factor, the order of its updates) moves these by far more
    over the run; a reordered sum, like the other CPU's kernels, stays within it."""
    scenario = load_scenario("paper")
    assert scenario.allocation.axes == "moments" and scenario.allocator_name == "adaptive"
    _, summary = fly(scenario)

    def same(value: float, printed: float) -> bool:
        return math.isclose(value, printed, rel_tol=1e-13, abs_tol=0.0)

    assert same(summary["final_error_rad_s"], 0.00023569849919988616)
    assert same(summary["rms_error_rad_s"], 0.005293104576851862)
    printed_theta_hat = [-41.97025418302832, 158.90120529651315, 29.52131216625128]
    assert all(map(same, summary["theta_hat"][0], printed_theta_hat)), summary["theta_hat"][0]
    assert summary["eta0"] == 8.3585e5 and summary["eta0_max"] == 834909.1680486522
