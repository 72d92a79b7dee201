"""The offline closed loop (companion.simulation) against the paper's claims."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from companion.baselines import noise_case
from companion.simulation import offline_loop, simulate
from companion.trajectory import read_trajectory_csv, run_summary
from mixers.feedback.indi_on_demand import QUIET_DEFAULTS
from mixers.scenario import load_scenario


def with_adaptation(scenario, **changes):
    return dataclasses.replace(scenario, adaptation=dataclasses.replace(scenario.adaptation, **changes))


@pytest.fixture(scope="module")
def paper_run():
    scenario = load_scenario("paper")
    design = scenario.design()
    return scenario, design, simulate(scenario, design=design)


def test_paper_error_converges(paper_run):
    _, _, trajectory = paper_run
    # Section IV / Figs. 1-3: ||e|| -> 0. Measured 2.357e-4 rad/s at 60 s (README: 2.4e-4);
    # 1 % covers other numpy/BLAS builds, a change to the law moves it further.
    assert_allclose(trajectory.error_norm_rad_s[-1], 2.357e-4, rtol=1e-2)
    assert trajectory.t_s[-1] == pytest.approx(59.9)


def test_paper_theta_rows_mirror(paper_run):
    _, _, trajectory = paper_run
    theta = trajectory.theta_hat[-1]
    assert np.abs(theta).max() > 1.0, "theta_hat must have learnt something"
    # Figs. 4-5: rows 4-6 = -(rows 1-3) exactly, at every step (README): columns 4-6 of M are
    # exactly minus columns 1-3, so every update M^T w v^T is mirrored bit for bit.
    assert np.array_equal(theta[3:], -theta[:3])
    for theta_k in trajectory.theta_hat:
        assert np.array_equal(theta_k[3:], -theta_k[:3])


def test_paper_states_track_reference_model(paper_run):
    _, _, trajectory = paper_run
    # x_r converges to r = 5 deg/s on each axis (unit DC gain, B_r = I - A_r); yaw is the slow
    # axis. Measured at 60 s: roll and pitch within 1.3e-13 relative, |x - x_r| at most 2.35e-4.
    assert_allclose(trajectory.x_r[-1, :2], np.deg2rad([5.0, 5.0]), rtol=1e-12)
    assert_allclose(trajectory.x[-1], trajectory.x_r[-1], rtol=0, atol=2.4e-4)


def rms(values):
    return float(np.sqrt(np.mean(np.square(values))))


def test_adaptation_halves_error_on_square_wave_with_fault():
    scenario = load_scenario("square_fault")
    assert scenario.faults and scenario.faults[0].time_s == 100.0
    adaptive = simulate(scenario)
    baseline = simulate(with_adaptation(scenario, enabled=False))
    assert np.all(baseline.theta_hat == 0)
    # Measured 0.317 of the baseline's RMS over the run (README: 0.32), 0.302 after the fault (t >= 100 s):
    # about 1.5 times that, so adaptation must still recover from the fault.
    ratio = rms(adaptive.error_norm_rad_s) / rms(baseline.error_norm_rad_s)
    assert ratio <= 0.45, f"adaptive RMS error is {ratio:.3f} of the baseline's"
    after = adaptive.t_s >= 100.0
    assert rms(adaptive.error_norm_rad_s[after]) <= 0.45 * rms(baseline.error_norm_rad_s[after])


def test_fault_changes_lambda_at_the_scheduled_step():
    scenario = load_scenario("square_fault")
    trajectory = simulate(scenario)
    k = int(np.argmax(trajectory.t_s >= 100.0))
    assert trajectory.effectiveness[k - 1, 2] == pytest.approx(0.7)
    assert trajectory.effectiveness[k, 2] == pytest.approx(0.4)


@pytest.mark.parametrize("name", ["paper", "square_fault", "sine"])
@pytest.mark.parametrize("gamma", [0.1, 1.0, 5.0])
def test_lyapunov_function_never_increases(name, gamma, lyapunov):
    """V(k) of eq. (15) with the true theta = (M Lambda)^+ - M^+ known in simulation."""
    scenario = load_scenario(name)
    scenario = dataclasses.replace(scenario, faults=())  # (15) assumes a constant Lambda
    scenario = with_adaptation(scenario, eta0=None, eta0_override=False)  # just under the bound (19)
    design = scenario.design()
    eta0 = scenario.learning_rate(design)
    trajectory = simulate(scenario, design=design)
    M, lam = design.M, np.diag(scenario.effectiveness)
    V = lyapunov(trajectory.x - trajectory.x_r, trajectory.theta_hat, np.linalg.pinv(M @ lam) - np.linalg.pinv(M),
                 P=design.P, B=design.B, lam=lam, eta0=eta0, gamma=gamma,
                 lambda_max_mmt=np.linalg.eigvalsh(M @ M.T).max(), m_star=design.m_star)
    increase = np.diff(V)
    # Floating-point noise on V ~ 1e2: allow 1e-12 relative, nothing more.
    assert increase.max() <= 1e-12 * np.abs(V).max(), f"V rose by {increase.max():.3g}"
    assert V[-1] < V[0]


def test_csv_has_the_documented_columns(tmp_path, paper_run):
    _, _, trajectory = paper_run
    path = tmp_path / "out.csv"
    trajectory.write_csv(path)
    columns = read_trajectory_csv(path)
    assert list(columns) == ["t", "x_1", "x_2", "x_3", "xr_1", "xr_2", "xr_3", *(f"u_{i}" for i in range(1, 7))]
    assert len(columns["t"]) == 600
    assert_allclose(columns["t"], np.arange(600) / 10.0, rtol=0, atol=0)
    assert_allclose(columns["x_2"], trajectory.x[:, 1], rtol=0, atol=0)  # repr() round-trips exactly
    assert_allclose(columns["u_6"], trajectory.u[:, 5], rtol=0, atol=0)
    assert not list(tmp_path.glob(".*.tmp")), "no temporary file left behind"


def test_the_default_says_when_indi_takes_over():
    """indi_on_demand flies PX4's loop through 1 deg/s of noise and hands over to INDI after the 5 s fault; the
    live chain says so once (STATUSTEXT, here the summary's events)."""
    trajectory = simulate(noise_case("hover_motor_fault", seed=1, noise=1.0, duration_s=6.0))
    assert trajectory.chain is not None
    handovers = [text for text in trajectory.chain["events"] if "flies from" in text]
    assert len(handovers) == 1, trajectory.chain["events"]
    words = handovers[0].split()
    assert words[1:3] == ["indi", "flies"] and "after px4_rate" in handovers[0]
    assert 5.0 < float(words[4]) < 5.3  # seconds since the first sample; measured 5.0x


def test_the_summary_and_the_telemetry_say_how_far_the_quiet_phase_eased_indi():
    """After the 5 s fault at 1 deg/s, INDI flies and its quiet phase eases it (``phi`` to 1): simulate --json's
    ``handover`` says when, and the live chain's health telemetry (INDI_ON, INDI_EASE) says where it is now."""
    scenario = noise_case("hover_motor_fault", seed=1, noise=1.0)
    loop = offline_loop(scenario)
    trajectory = simulate(scenario, loop=loop)
    handover = run_summary(trajectory, scenario, loop[1])["handover"]
    [event] = [text for text in trajectory.chain["events"] if "flies from" in text]
    assert handover["switch_at_s"] == pytest.approx(float(event.split()[4]), abs=0.005)  # the event's 2 decimals
    phi = trajectory.quiet_weight
    switch = round(handover["switch_at_s"] * scenario.rate_hz)
    assert np.all(np.isnan(phi[:switch])) and not np.any(trajectory.handed_over[:switch])
    assert np.all(trajectory.handed_over[switch:]) and np.all((phi[switch:] >= 0.0) & (phi[switch:] <= 1.0))
    assert phi[switch] == 0.0  # the law as it took over
    # phi rises no faster than dt / QUIET_RAMP once quiet for QUIET_HOLD: fully eased no sooner than both.
    earliest_s = handover["switch_at_s"] + QUIET_DEFAULTS["QUIET_HOLD"] + QUIET_DEFAULTS["QUIET_RAMP"]
    assert handover["fully_eased_at_s"] >= earliest_s - 1.0 / scenario.rate_hz
    assert handover["fully_eased_at_s"] < scenario.duration_s  # measured: eased within the run
    assert handover["quiet_weight_mean_after_switch"] == pytest.approx(float(np.mean(phi[switch:])), rel=1e-12)
    assert handover["fully_eased_share_after_switch"] == pytest.approx(float(np.mean(phi[switch:] == 1.0)))
    telemetry = {m.name: m.value for m in loop[0].health_messages(0) if m.get_type() == "NAMED_VALUE_FLOAT"}
    assert telemetry["INDI_ON"] == 1.0
    assert telemetry["INDI_EASE"] == pytest.approx(phi[-1], abs=1e-7)  # float32 on the wire
    assert handover["quiet_weight_final"] == phi[-1]


def test_a_law_that_never_hands_over_has_no_handover_report(paper_run):
    scenario, design, trajectory = paper_run
    assert trajectory.handed_over is None and trajectory.quiet_weight is None
    assert "handover" not in run_summary(trajectory, scenario, scenario.controller(design))
