"""Batch members against the single-scenario simulator (the reference), both plant models."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from companion.campaign.spec import load_campaign
from companion.simulation import simulate
from mixers.batch import run_batch
from mixers.errors import DesignError
from mixers.estimation import effectiveness_from_theta
from mixers.feedback import FEEDBACK_LAWS
from mixers.fields import load_yaml_mapping
from mixers.geometry import effectiveness_matrix, load_frame
from mixers.references import stack_references
from mixers.scenario import Fault, load_scenario, resolve_scenario_path, scenario_from_mapping, stack_fault_schedules

SPECS = Path(__file__).parents[1] / "data" / "campaigns"
# The requirement: a batch member's trajectory equals the single run to 1e-12. Measured
# differences are 1e-15 (rates, rad/s) and 4e-15 (commands, relative): rounding in small products.
ATOL_RATE = 1e-12


@pytest.mark.parametrize("model", ["linear", "rigid_body"])
@pytest.mark.parametrize("spec_name", ["mixed", "thrust"])
def test_members_equal_single_runs(spec_name, model):
    """mixed: random references, ramps, learning rates; thrust: both allocation forms, eta0 auto."""
    spec = load_campaign(SPECS / f"{spec_name}.yaml")
    rng = np.random.default_rng(5)
    forms = sorted(set(spec.columns["allocation_axes"].tolist()))
    for form in forms:  # one batch per allocation form (a batch shares it)
        chosen = (spec.columns["model"] == model) & (spec.columns["allocation_axes"] == form)
        sample = np.concatenate([
            rng.choice(np.flatnonzero(chosen & (spec.columns["allocator"] == allocator)), size=2 // len(forms),
                       replace=False)
            for allocator in ("adaptive", "pseudo_inverse")
        ])
        # The scenario files --scenario-out writes (eta0 = fraction of each case's own bound).
        check_against_single_runs([scenario_from_mapping(spec.mapping(int(c)), base_dir=SPECS) for c in sample])


def check_against_single_runs(scenarios):
    start = np.array([s.faults[-1].time_s for s in scenarios])
    threshold = np.deg2rad(3.0)
    batch = run_batch(scenarios, record=True, recovery_start_s=start, recovery_threshold_rad_s=threshold,
                      recovery_hold_s=0.5)
    for i, scenario in enumerate(scenarios):
        single = simulate(scenario)
        assert batch.theta_hat[i].shape == single.theta_hat[-1].shape
        assert_allclose(batch.x[:, i], single.x, rtol=0, atol=ATOL_RATE)
        assert_allclose(batch.x_r[:, i], single.x_r, rtol=0, atol=ATOL_RATE)
        scale = np.abs(single.u).max()
        assert_allclose(batch.u[:, i], single.u, rtol=0, atol=1e-12 * scale)
        assert_allclose(batch.theta_hat[i], single.theta_hat[-1], rtol=0,
                        atol=1e-12 * max(1.0, np.abs(single.theta_hat[-1]).max()))
        error = single.error_norm_rad_s
        assert batch.rms_error_rad_s[i] == pytest.approx(np.sqrt(np.mean(error**2)), rel=1e-12)
        assert batch.final_error_rad_s[i] == pytest.approx(error[-1], rel=1e-12, abs=1e-15)
        assert batch.max_error_rad_s[i] == pytest.approx(error.max(), rel=1e-12)
        # Recovery: after the swept fault (the last one), the error is above 3 deg/s for the last time at k*.
        t_s = single.t_s
        above = np.flatnonzero((t_s >= start[i]) & (error > threshold))
        if len(above) == 0:
            assert batch.recovery_time_s[i] == 0.0
        elif above[-1] >= len(t_s) - round(0.5 * scenario.rate_hz):  # within the last 0.5 s: not recovered
            assert np.isnan(batch.recovery_time_s[i])
        else:
            assert batch.recovery_time_s[i] == pytest.approx(t_s[above[-1] + 1] - start[i], abs=1e-9)
        design = scenario.design()
        assert batch.eta0_max[i] == pytest.approx(scenario.virtual_inputs(design).eta0_max, rel=1e-12)


@pytest.mark.parametrize("name", ["hover_motor_fault", "hover_motor_fault_hex_x"])
def test_members_equal_single_runs_with_the_environment_on(name):
    """outdoor_hover plus a CG offset, a seed and a fault per member, both allocators: every random stream and the
    sensor chain per member as in the single run. Measured: pseudo-inverse members 1e-15 rad/s apart, the adaptive
    one 2e-14 and 2e-13 (the noisy adaptive loop amplifies rounding: 3e-10 after 3 s), within ATOL_RATE."""
    mapping = load_yaml_mapping(resolve_scenario_path(name), "scenario")
    mapping["duration_s"] = 1.0
    mapping["simulation"] = {**mapping["simulation"], "environment": "outdoor_hover",
                             "cg_offset_m": [0.003, -0.002, 0.01]}
    scenarios = [scenario_from_mapping({
        **mapping, "simulation": {**mapping["simulation"], "seed": seed},
        "faults": [{"time_s": time_s, "motor": 2, "effectiveness": 0.7}],
        "allocation": {"allocator": allocator, "axes": "moments_and_thrust"}}, name=name)
        for seed, time_s, allocator in [(1, 1.0, "pseudo_inverse"), (2, 0.5, "adaptive"), (7, 0.5, "pseudo_inverse")]]
    assert not scenarios[0].simulation.environment.calm
    batch = run_batch(scenarios, record=True)
    for i, scenario in enumerate(scenarios):
        single = simulate(scenario)
        assert_allclose(batch.x[:, i], single.x, rtol=0, atol=ATOL_RATE)
        assert_allclose(batch.u[:, i], single.u, rtol=0, atol=1e-12 * np.abs(single.u).max())
    assert not np.allclose(batch.x[:, 0], batch.x[:, 2], rtol=0, atol=1e-3)  # the seeds differ


@pytest.mark.parametrize("model", ["linear", "rigid_body"])
@pytest.mark.parametrize("feedback", list(FEEDBACK_LAWS))
def test_every_feedback_law_has_a_batch_form(feedback, model):
    """Each registered law (shaped by the reference model where it is not the reference model) behind both batch
    allocators, a fault per member, gyro noise on the rigid body: members equal their single runs."""
    mapping = load_yaml_mapping(SPECS / "feedback.yaml", "campaign")["base"]
    scenarios = [scenario_from_mapping({
        **mapping, "model": model, "duration_s": 1.0, "controller": {"feedback": feedback},
        "faults": [{"time_s": time_s, "motor": motor, "effectiveness": 0.6}],
        "allocation": {"allocator": allocator, "axes": "moments_and_thrust" if model == "rigid_body" else "moments"},
        "adaptation": {**mapping["adaptation"], "enabled": allocator == "adaptive"}}, name=f"{feedback}_{allocator}")
        for allocator, motor, time_s in [("adaptive", 2, 0.3), ("pseudo_inverse", 2, 0.3), ("adaptive", 5, 0.5)]]
    assert {s.control.feedback for s in scenarios} == {feedback}
    check_against_single_runs(scenarios)


def test_autopilot_allocators_have_no_batch_form():
    mapping = load_yaml_mapping(SPECS / "feedback.yaml", "campaign")["base"]
    scenario = scenario_from_mapping({**mapping, "controller": {"feedback": "px4_rate"},
                                      "allocation": {"allocator": "px4"}})
    with pytest.raises(DesignError, match="member 0: allocator 'px4' has no batch form"):
        run_batch([scenario])


def test_batch_fault_schedule_matches_scalar():
    scenario = load_scenario("square_fault")
    faults = (Fault(time_s=2.0, motor=3, effectiveness=0.2, ramp_s=1.5), Fault(time_s=1.0, motor=3, effectiveness=0.6),
              Fault(time_s=2.5, motor=1, effectiveness=0.0, ramp_s=0.5))
    members = [scenario, dataclasses.replace(scenario, faults=faults)]
    batch = stack_fault_schedules([member.fault_schedule() for member in members])
    for t in np.arange(0.0, 4.0, 0.05):
        values = batch.effectiveness_at(float(t))
        for i, member in enumerate(members):
            np.testing.assert_array_equal(values[i], member.fault_schedule().effectiveness_at(float(t)))


def test_square_reference_matches_scalar():
    scenario = load_scenario("square_fault")
    batch = stack_references([scenario.reference])
    out, stacked = np.empty(3), np.empty((1, 3))
    for t in np.arange(0.0, 200.0, 0.1):
        np.testing.assert_array_equal(batch.value_at(float(t), stacked)[0], scenario.reference.value_at(float(t), out))


def test_effectiveness_estimates_match_lstsq():
    # A stack of estimates (the batch's) against numpy's lstsq on each member's n^2 x l system written out
    # here, incl. the paper hexacopter whose basis is rank-deficient (both minimum norm).
    for name in ("paper_hexacopter", "hex_x"):
        M = effectiveness_matrix(load_frame(name))
        theta = np.random.default_rng(2).normal(size=(4, M.shape[1], 3)) * 0.3 * np.abs(np.linalg.pinv(M)).max()
        expected = []
        for t in theta:
            G = np.linalg.pinv(M) + t
            basis = np.column_stack([np.outer(M[:, i], G[i]).ravel() for i in range(M.shape[1])])
            expected.append(np.linalg.lstsq(basis, np.eye(3).ravel(), rcond=None)[0])
        stacked = effectiveness_from_theta(M, theta)
        assert_allclose(stacked, np.array(expected), rtol=0, atol=1e-12)
        assert_allclose(stacked, [effectiveness_from_theta(M, t) for t in theta], rtol=0, atol=1e-15)
