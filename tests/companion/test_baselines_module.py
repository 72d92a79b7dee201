"""The baselines' arithmetic and table (companion.baselines) on synthetic trajectories and a loaded scenario;
the baselines in closed loop are tests/companion/test_baselines_simulation.py."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.baselines import BASELINES, DIVERGED_RATE_RAD_S, first_fault_s, fly_baselines, ratio, true_rate_metrics
from companion.trajectory import Trajectory
from mixers.allocation.px4_mixer import px4_mix
from mixers.feedback.px4_rate import bandwidth_matched_parameters
from mixers.scenario import Fault, load_scenario


def trajectory(true_rates: np.ndarray | None, *, x: np.ndarray | None = None, tilt_deg: np.ndarray | None = None):
    """Ten steps at 10 Hz, x_r = (0.1, 0.2, 0.3) rad/s throughout."""
    steps = 10
    x_r = np.tile([0.1, 0.2, 0.3], (steps, 1))
    return Trajectory(
        t_s=np.arange(steps) * 0.1, x=x_r.copy() if x is None else x, x_r=x_r, r=x_r.copy(), u=np.zeros((steps, 6)),
        theta_hat=np.zeros((steps, 6, 4)), effectiveness=np.ones((steps, 6)),
        tilt_rad=None if tilt_deg is None else np.deg2rad(tilt_deg), true_rates_rad_s=true_rates)


def errors(values) -> np.ndarray:
    """True rates whose error from x_r is ``(0.3, 0.4, 0) * value`` per step: norm 0.5 value."""
    return np.tile([0.1, 0.2, 0.3], (len(values), 1)) + np.outer(values, [0.3, 0.4, 0.0])


def test_rms_before_and_after_the_fault_and_the_tilt_by_hand():
    values = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 0.0, 0.0, 2.0])  # norms 0.5 before, 1, 1, 0, 0, 1 after
    tilt = np.array([1.0, 5.0, 2.0, 0.0, 0.0, 3.0, 4.0, 0.5, 0.0, 1.0])
    metrics = true_rate_metrics(trajectory(errors(values), tilt_deg=tilt), fault_s=0.5)
    assert metrics["diverged"] is False
    assert metrics["rms_rad_s"] == pytest.approx(math.sqrt((5 * 0.25 + 3 * 1.0) / 10), rel=1e-12)
    assert metrics["rms_before_fault_rad_s"] == pytest.approx(0.5, rel=1e-12)
    assert metrics["rms_after_fault_rad_s"] == pytest.approx(math.sqrt(3.0 / 5.0), rel=1e-12)
    assert metrics["max_tilt_deg"] == pytest.approx(5.0, rel=1e-12)
    assert metrics["max_tilt_after_fault_deg"] == pytest.approx(4.0, rel=1e-12)


def test_the_fault_step_counts_after_it_and_no_fault_means_the_whole_run():
    values = np.array([0.0] * 5 + [2.0] + [0.0] * 4)
    at_fault = true_rate_metrics(trajectory(errors(values)), fault_s=0.5)  # t = 0.5 is step 5
    assert at_fault["rms_before_fault_rad_s"] == 0.0
    assert at_fault["rms_after_fault_rad_s"] == pytest.approx(math.sqrt(1.0 / 5.0), rel=1e-12)
    whole = true_rate_metrics(trajectory(errors(values)), fault_s=None)
    assert whole["rms_before_fault_rad_s"] is None
    assert whole["rms_after_fault_rad_s"] == whole["rms_rad_s"] == pytest.approx(math.sqrt(1.0 / 10.0), rel=1e-12)
    late = true_rate_metrics(trajectory(errors(values), tilt_deg=np.ones(10)), fault_s=5.0)  # after the run
    assert late["rms_after_fault_rad_s"] is None and late["max_tilt_after_fault_deg"] is None


def test_without_true_rates_the_measured_ones_are_used():
    measured = errors(np.full(10, 2.0))
    for true_rates in (None, np.full((10, 3), np.nan)):
        metrics = true_rate_metrics(trajectory(true_rates, x=measured), fault_s=None)
        assert metrics["rms_rad_s"] == pytest.approx(1.0, rel=1e-12)
    # true rates, when there are any, win over the measured ones
    assert true_rate_metrics(trajectory(errors(np.zeros(10)), x=measured), fault_s=None)["rms_rad_s"] == 0.0


def test_a_tumbling_or_overflowing_run_is_diverged_with_no_rms():
    fast = errors(np.zeros(10))
    fast[7] = [DIVERGED_RATE_RAD_S * 0.8, DIVERGED_RATE_RAD_S * 0.8, 0.0]  # norm 1.13 x the limit, no axis above it
    overflow = errors(np.zeros(10))
    overflow[8:] = np.nan
    for rates in (fast, overflow):
        metrics = true_rate_metrics(trajectory(rates, tilt_deg=np.full(10, 2.0)), fault_s=0.5)
        assert metrics["diverged"] is True
        assert metrics["rms_rad_s"] is metrics["rms_before_fault_rad_s"] is metrics["rms_after_fault_rad_s"] is None
        assert metrics["max_tilt_deg"] == pytest.approx(2.0)
    just_below = errors(np.zeros(10))
    just_below[3] = [DIVERGED_RATE_RAD_S * 0.7, DIVERGED_RATE_RAD_S * 0.7, 0.0]  # norm 0.99 x the limit
    assert true_rate_metrics(trajectory(just_below), fault_s=None)["diverged"] is False


def test_tilt_is_reported_only_when_modelled_everywhere():
    rates = errors(np.zeros(10))
    assert "max_tilt_deg" not in true_rate_metrics(trajectory(rates), fault_s=None)
    partly = np.ones(10)
    partly[4] = np.nan
    assert "max_tilt_deg" not in true_rate_metrics(trajectory(rates, tilt_deg=partly), fault_s=None)


@pytest.mark.parametrize(("product", "baseline", "expected"), [
    ({"rms": 0.5}, {"rms": 0.25}, 2.0),
    ({"rms": 0.0}, {"rms": 0.25}, 0.0),
    ({"rms": 0.5}, {"rms": 0.0}, None),               # baseline 0: no ratio
    ({"rms": None}, {"rms": 0.25}, None),             # the product diverged
    ({"rms": 0.5}, {"rms": None}, None),              # the baseline diverged
    ({}, {"rms": 0.25}, None),                        # missing
    ({"rms": 0.5}, {"rms": math.inf}, None),
    ({"rms": 0.5}, {"rms": math.nan}, None),
    ({"rms": np.float64(0.5)}, {"rms": np.float64(0.25)}, 2.0),
    ({"rms": True}, {"rms": 0.25}, None),             # not a figure
])
def test_ratio_edge_cases(product, baseline, expected):
    result = ratio(product, baseline, "rms")
    assert result == expected if expected is not None else result is None


def test_each_baseline_changes_only_the_controller():
    scenario = load_scenario("hover_motor_fault_hex_x")
    kept = ("frame", "model", "rate_hz", "duration_s", "reference", "faults", "simulation", "effectiveness")
    flown = {name: variant(scenario) for name, variant in BASELINES.items()}
    for name, variant in flown.items():
        for field in kept:
            assert getattr(variant, field) is getattr(scenario, field), (name, field)
        assert variant.allocation.axes == scenario.allocation.axes
    assert (flown["px4_rate"].control.feedback, flown["px4_rate"].allocator_name) == ("px4_rate", "px4")
    assert flown["px4_rate"].control.parameters == {}
    omega = np.linalg.norm(scenario.continuous_A, axis=1)
    matched = bandwidth_matched_parameters(scenario.frame, px4_mix(scenario.frame).torque_units_Nm, omega)
    assert flown["px4_rate_matched"].control.parameters == matched
    assert flown["px4_rate_matched"].allocator_name == "px4"
    assert (flown["indi"].control.feedback, flown["indi"].allocator_name) == ("indi", "wls")
    assert flown["oracle"].control == scenario.control and flown["oracle"].allocator_name == "oracle"
    assert first_fault_s(scenario) == 5.0
    assert first_fault_s(dataclasses.replace(scenario, faults=())) is None
    two = (Fault(time_s=3.0, motor=1, effectiveness=0.5), Fault(time_s=1.5, motor=2, effectiveness=0.9))
    assert first_fault_s(dataclasses.replace(scenario, faults=two)) == 1.5


def test_fly_baselines_reports_each_controller_with_its_metrics():
    scenario = dataclasses.replace(load_scenario("hover_motor_fault_hex_x"), duration_s=0.5,
                                   faults=(Fault(time_s=0.25, motor=1, effectiveness=0.65),))
    results = fly_baselines(scenario, ("px4_rate", "oracle"))
    assert list(results) == ["px4_rate", "oracle"]
    assert results["px4_rate"]["controller"] == "px4_rate + px4"
    assert results["oracle"]["controller"] == f"{scenario.control.feedback} + oracle"
    for metrics in results.values():
        assert metrics["diverged"] is False
        assert isinstance(metrics["rms_before_fault_rad_s"], float)
        assert isinstance(metrics["rms_after_fault_rad_s"], float)
        assert 0.0 <= metrics["max_tilt_deg"] < 5.0
