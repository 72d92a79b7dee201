"""The autopilot baselines in closed loop on the rigid body (docs/baselines.md): hover, motor 1 to 70 %.

Figures are the true (noise-free) body-rate error ``||w - r||`` after the fault at 5 s; each bound is the
measured value plus about 20 %, so that a regression of 2x fails. The baselines survey's rate-loop table (its 4.3) is an
unpublished sketch on another vehicle: docs/baselines.md sets these figures beside it, no test asserts it.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from companion.simulation import simulate
from mixers.allocation.px4_mixer import px4_mix
from mixers.fields import load_yaml_mapping
from mixers.geometry import GRAVITY_M_S2, effectiveness_matrix
from mixers.plants import make_plant
from mixers.scenario import resolve_scenario_path, scenario_from_mapping

FAULT_S = 5.0


class TrueRates:
    """The scenario's plant, keeping the true body rates of every step."""

    def __init__(self, plant) -> None:
        self.plant = plant
        self.rates: list[np.ndarray] = []

    def __getattr__(self, name):
        return getattr(self.plant, name)

    def step(self, u, effectiveness, speeds) -> None:
        self.rates.append(np.array(self.plant.true_rates_rad_s))
        self.plant.step(u, effectiveness, speeds)


def fly(base: str, feedback: str, allocator: str | None = None, *, eta: float = 0.7, duration_s: float = 12.0,
        adaptation: dict | None = None):
    """(scenario, controller, trajectory, true error deg/s per step) of one hover run with motor 1 at ``eta``."""
    mapping = copy.deepcopy(load_yaml_mapping(resolve_scenario_path(base), "scenario"))
    # The product's rule pinned to the one these figures were measured with (moments_and_thrust: (10w)),
    # so that a change of the rigid body's default learning rule does not move them.
    mapping["adaptation"].update({"law": "windowed", **(adaptation or {})})
    mapping["controller"] = {"feedback": feedback}
    mapping["allocation"].pop("allocator", None)
    if allocator is not None:
        mapping["allocation"]["allocator"] = allocator
    mapping["faults"] = [{"time_s": FAULT_S, "motor": 1, "effectiveness": eta}]
    mapping["duration_s"] = duration_s
    scenario = scenario_from_mapping(mapping, name=base)
    design = scenario.design()
    controller = scenario.controller(design)
    plant = TrueRates(make_plant(scenario))
    trajectory = simulate(scenario, design=design, controller=controller, plant=plant)
    error = np.rad2deg(np.linalg.norm(np.array(plant.rates) - trajectory.r, axis=1))
    return scenario, controller, trajectory, error


def peak_and_settle(trajectory, error, threshold_deg_s: float = 2.0) -> tuple[float, float]:
    after = trajectory.t_s >= FAULT_S
    above = np.flatnonzero(after & (error > threshold_deg_s))
    return float(error[after].max()), float(trajectory.t_s[above[-1]] - FAULT_S) if above.size else 0.0


def test_px4_stock_integrator_removes_the_trim_moment_of_the_degraded_motor():
    scenario, controller, trajectory, error = fly("hover_motor_fault_hex_x", "px4_rate", duration_s=20.0)
    assert scenario.allocator_name == "px4"
    # The moment tau* whose PX4 allocation has zero true moment with motor 1 at 70 % (unsaturated, so linear).
    frame, mix = scenario.frame, px4_mix(scenario.frame)
    true_moment = effectiveness_matrix(frame) * frame.max_rotor_speed_rad_s**2 * [0.7, 1, 1, 1, 1, 1]
    c_z = -mix.scale[5] * frame.mass_kg * GRAVITY_M_S2
    tau_star = np.linalg.solve(true_moment @ mix.mix[:, :3] * mix.scale[:3], -(true_moment @ mix.mix[:, 5]) * c_z)
    law = getattr(controller.feedback, "law", controller.feedback)  # the PID itself, if a shaping wraps it
    held = law.integral * mix.torque_units_Nm  # P and D vanish once the rates are held
    np.testing.assert_allclose(held, tau_star, rtol=1e-3)  # measured 6.6e-6 (1.4e-4 in yaw) at 15 s after the fault
    assert np.all(np.abs(law.integral) < 0.3)  # inside MC_*_INT_LIM (measured 0.029, 0.051, 0.024)
    assert error[-1] < 0.01  # deg/s (measured 0.0021)
    peak, settle = peak_and_settle(trajectory, error)
    assert peak < 21.5 and settle < 4.2  # measured 17.8 deg/s, 3.52 s (the 1.2 rad/s yaw loop is the slow one)


@pytest.mark.parametrize(("feedback", "allocator", "peak_max", "settle_max", "final_max"), [
    # measured (peak deg/s, settling s, error at 12 s deg/s) on hex_x at 400 Hz, motor 1 to 70 % at 5 s:
    ("reference_model", None, 4.2, 0.14, 0.2),  # the product: 3.46, 0.11, 0.161
    ("indi", None, 6.7, 0.12, 1e-3),  # INDI + WLS: 5.61, 0.098, 2e-14
    ("indi", "wls_lms", 6.7, 0.12, 1e-3),  # with the LMS: the same to 3 digits (hover gives it little to learn)
])
def test_rate_loop_recovery_after_the_loss(feedback, allocator, peak_max, settle_max, final_max):
    _, _, trajectory, error = fly("hover_motor_fault_hex_x", feedback, allocator)
    peak, settle = peak_and_settle(trajectory, error)
    assert peak < peak_max and settle < settle_max and error[-1] < final_max


def test_ardupilot_stock_yaw_integrator_is_slow():
    _, _, trajectory, error = fly("hover_motor_fault_hex_x", "ardupilot_rate")
    peak, _ = peak_and_settle(trajectory, error)
    # measured 27.9 deg/s; ATC_RAT_YAW_I 0.018 (a tenth of roll's) leaves 10.3 deg/s of yaw rate 7 s later
    assert peak < 33.5 and 5.0 < error[-1] < 12.5


def test_px4_rate_with_the_adaptive_allocation_behind_it_flies_the_paper_hexacopter():
    scenario, controller, trajectory, error = fly("hover_motor_fault", "px4_rate", "adaptive")
    assert controller.allocator.learning_rate > 0.0 and scenario.adaptation.eta0 == "auto"
    peak, settle = peak_and_settle(trajectory, error)
    assert peak < 2.7 and settle < 0.05 and error[-1] < 0.0125  # measured 2.20 deg/s, 0.04 s, 0.0102 deg/s at 12 s


def test_px4_rate_with_the_adaptive_allocation_holds_hex_x():
    # Before the rigid-body scenarios took an autopilot-bandwidth reference model (diag(-20, -20, -10)) this
    # tumbled 0.25 s after the loss (theta_hat ~5e7). Measured now: peak 3.08 deg/s, settled in 0.03 s, but
    # 1.56 deg/s left at 12 s (PX4's integrator and the allocation share the trim; docs/baselines.md).
    _, _, trajectory, error = fly("hover_motor_fault_hex_x", "px4_rate", "adaptive")
    peak, settle = peak_and_settle(trajectory, error)
    assert peak < 3.7 and settle < 0.05 and error[-1] < 1.9


def test_px4_rate_with_the_filtered_adaptive_law_flies_hex_x():
    _, controller, trajectory, error = fly("hover_motor_fault_hex_x", "px4_rate", "adaptive",
                                           adaptation={"law": "filtered"})
    assert controller.allocator.learning_rate > 0.0
    # measured 17.80 deg/s (PX4 alone 17.81), settling to 2 deg/s 4.97 s after the fault (PX4 alone 3.52) and at
    # most 1.79 deg/s over the last second (PX4 alone 0.134 at 12 s; 0.33 at 25 s): the allocation takes the
    # trim over from PX4's integrator slowly, a tail that PX4 alone does not have (docs/baselines.md).
    peak, settle = peak_and_settle(trajectory, error)
    assert peak < 21.5 and settle < 6.0 and error[trajectory.t_s >= trajectory.t_s[-1] - 1.0].max() < 2.2
