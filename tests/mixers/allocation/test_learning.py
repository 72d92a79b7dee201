"""The learning rules' own mathematics (mixers.allocation.learning), open loop and noise-free where the module
docstring's claims are exact: the synchronised Butterworth, ``auto_filtered_learning`` and the filtered law (10f).

The plant here is the rate plant (7) in the allocation's coordinates with first-order motors under a zero-order
hold, ``x(k+1) = x(k) + B M Lambda u_a(k)``, ``u_a`` the command averaged over the step: the model (10f) is built
on, so that "exactly" in the docstring can be checked to rounding. The commands are sums of sines (not a feedback
law), so that noise and regressor are independent unless a test makes them otherwise.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.integrate
import scipy.signal
import scipy.stats
from numpy.testing import assert_allclose

from mixers.allocation.learning import (
    AUTO_ADAPTATION_TIME_S,
    AUTO_CUTOFF_HZ,
    POWER_FLOOR,
    ButterworthFilter,
    Filtered,
    FilteredLearning,
    auto_filtered_learning,
    butterworth_delay_s,
)
from mixers.errors import DesignError
from mixers.geometry import hover_speed_squared, load_frame
from mixers.virtual_inputs import thrust_inputs

from ..conftest import rate_design

RATE_HZ = 400.0
DT = 1.0 / RATE_HZ
MOTOR_S = 0.025  # hex_x's motor time constant
LAMBDA = np.array([0.65, 1.0, 1.0, 0.9, 1.0, 1.0])  # two degraded motors (0 < Lambda <= I)
GAIN = np.array([1.0, 0.8, 0.3])  # Gamma <= I, yaw slowed as auto_axis_gain does
SETTLE_STEPS = 110  # 4 Hz at 400 Hz: until sqrt(2) |1 - s(k)| <= g_F (3 filter delays would be 68)


# --- the synchronised Butterworth ----------------------------------------------------------------------------


@pytest.mark.parametrize(("cutoff_hz", "rate_hz"), [(4.0, 400.0), (4.0, 100.0), (40.0, 100.0), (0.5, 1000.0)])
def test_butterworth_has_unit_dc_gain_and_is_3_db_down_at_the_cutoff(cutoff_hz, rate_hz):
    bw = ButterworthFilter(cutoff_hz, rate_hz, (1,))
    _, response = scipy.signal.freqz(bw._b, bw._a, worN=[0.0, cutoff_hz], fs=rate_hz)
    assert abs(response[0]) == pytest.approx(1.0, abs=1e-11)  # rounding of the coefficients: 1.6e-12 at 0.5 / 1000
    assert 20.0 * math.log10(abs(response[1])) == pytest.approx(-10.0 * math.log10(2.0), abs=1e-9)


def test_butterworth_is_scipys_started_at_steady_state():
    """The output of scipy's lfilter for its Butterworth, started from the steady state of the first sample
    (lfilter_zi): a constant input gives that constant from the first output, no start transient."""
    b, a = scipy.signal.butter(2, 4.0 / (0.5 * RATE_HZ))
    rng = np.random.default_rng(1)
    signal = rng.normal(size=(300, 2, 3)) + np.array([[5.0, -1.0, 0.0], [0.5, 2.0, -3.0]])
    bw = ButterworthFilter(4.0, RATE_HZ, (2, 3))
    out = np.array([bw(sample).copy() for sample in signal])
    zi = scipy.signal.lfilter_zi(b, a)[:, None, None] * signal[0]
    expected = scipy.signal.lfilter(b, a, signal, axis=0, zi=zi)[0]
    assert_allclose(out, expected, rtol=0, atol=1e-12 * np.abs(signal).max())  # measured 4e-14 relative

    constant = np.array([[3.0, -2.0, 1e-3]])
    still = ButterworthFilter(4.0, RATE_HZ, (1, 3))
    for _ in range(50):  # measured within 1.2e-14: the coefficients' DC gain is 1 to rounding
        assert_allclose(still(constant), constant, rtol=1e-13, atol=0)


def test_butterworth_restarts_only_the_members_named():
    b, a = scipy.signal.butter(2, 4.0 / (0.5 * RATE_HZ))
    rng = np.random.default_rng(2)
    signal = rng.normal(size=(60, 2, 3))
    bw = ButterworthFilter(4.0, RATE_HZ, (2, 3))
    out = []
    for k, sample in enumerate(signal):
        if k == 30:
            bw.restart(np.array([False, True]))
        out.append(bw(sample).copy())
    out = np.array(out)
    zi = scipy.signal.lfilter_zi(b, a)
    whole = scipy.signal.lfilter(b, a, signal[:, 0], axis=0, zi=zi[:, None] * signal[0, 0])[0]
    assert_allclose(out[:, 0], whole, rtol=0, atol=1e-12)  # member 0 never restarted
    tail = scipy.signal.lfilter(b, a, signal[30:, 1], axis=0, zi=zi[:, None] * signal[30, 1])[0]
    assert_allclose(out[30:, 1], tail, rtol=0, atol=1e-12)  # member 1 starts afresh at its sample 30
    assert_allclose(out[30, 1], signal[30, 1], rtol=1e-14)


@pytest.mark.parametrize(("cutoff_hz", "rate_hz", "within"), [(4.0, 400.0, 1e-3), (4.0, 100.0, 6e-3),
                                                              (0.5, 1000.0, 1e-5)])
def test_butterworth_delay_is_the_filters_low_frequency_group_delay(cutoff_hz, rate_hz, within):
    # measured: 3.3e-4, 5.3e-3, 8e-7 relative
    bw = ButterworthFilter(cutoff_hz, rate_hz, (1,))
    _, delay = scipy.signal.group_delay((bw._b, bw._a), w=[1e-4 * cutoff_hz], fs=rate_hz)
    assert float(delay[0]) / rate_hz == pytest.approx(butterworth_delay_s(cutoff_hz), rel=within)


def test_butterworth_delay_never_underestimates_the_discrete_filters_up_to_the_auto_cap():
    """``auto`` sets the adaptation time from 4 x this delay, the settling from 3 x it: the analogue formula must not
    be shorter than the filter's own delay anywhere up to its cap (rate / 8, where the formula is 5 % long)."""
    for rate_hz in (50.0, 100.0, 400.0, 1000.0):
        for cutoff_hz in np.linspace(0.05, 0.125, 7) * rate_hz:
            bw = ButterworthFilter(float(cutoff_hz), rate_hz, (1,))
            _, delay = scipy.signal.group_delay((bw._b, bw._a), w=[1e-4 * cutoff_hz], fs=rate_hz)
            assert float(delay[0]) / rate_hz <= butterworth_delay_s(float(cutoff_hz))


@pytest.mark.parametrize(("cutoff_hz", "rate_hz"), [(4.0, 400.0), (4.0, 100.0), (40.0, 100.0)])
def test_noise_gain_of_differences_is_the_h2_norm_of_the_differenced_filter(cutoff_hz, rate_hz):
    """``||Delta f||_2`` by Parseval: the RMS of ``(1 - z^-1) F(z)`` over the unit circle."""
    bw = ButterworthFilter(cutoff_hz, rate_hz, (1,))
    w, response = scipy.signal.freqz(bw._b, bw._a, worN=1 << 16, whole=True)
    expected = math.sqrt(float(np.mean(np.abs(response * (1.0 - np.exp(-1j * w))) ** 2)))
    assert bw.noise_gain_of_differences() == pytest.approx(expected, rel=1e-9)  # measured 2e-16


# --- auto_filtered_learning ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("rate_hz", "step", "leak"), [(400.0, 0.0025, 0.00125), (100.0, 0.01, 0.005)])
def test_auto_options_at_the_usual_rates(rate_hz, step, leak):
    """4 Hz, T_a = 1 s (mu = dt), kappa 3, noise over 1 s, leak over 2 s, the frame's motor lag and gain as given."""
    gain = np.array([1.0, 0.9, 0.2])
    auto = auto_filtered_learning(1.0 / rate_hz, 0.03, axis_gain=gain)
    assert auto.cutoff_hz == AUTO_CUTOFF_HZ == 4.0
    assert auto.step == pytest.approx(step, rel=1e-15) and auto.adaptation_time_s == pytest.approx(1.0, rel=1e-15)
    assert auto.leak_per_step == pytest.approx(leak, rel=1e-15)
    assert (auto.dead_zone_sigmas, auto.noise_time_s, auto.motor_time_constant_s) == (3.0, 1.0, 0.03)
    assert auto.axis_gain is gain


def test_auto_caps_the_cutoff_for_slow_loops_and_keeps_the_adaptation_slower_than_the_filter():
    slow = auto_filtered_learning(1.0 / 20.0, 0.03)
    assert slow.cutoff_hz == pytest.approx(2.5, rel=1e-15)  # rate / 8: a quarter of Nyquist
    assert slow.adaptation_time_s == pytest.approx(AUTO_ADAPTATION_TIME_S, rel=1e-15)  # 4 x 90 ms < 1 s
    slowest = auto_filtered_learning(0.5, 0.03)
    assert slowest.cutoff_hz == pytest.approx(0.25, rel=1e-15)
    assert slowest.adaptation_time_s == pytest.approx(4.0 * butterworth_delay_s(0.25), rel=1e-12)  # 3.6 s
    for rate_hz in np.geomspace(1.0, 2000.0, 40):
        auto = auto_filtered_learning(1.0 / rate_hz, 0.02)
        assert auto.cutoff_hz <= min(AUTO_CUTOFF_HZ, rate_hz / 8.0) * (1.0 + 1e-12)
        assert auto.adaptation_time_s >= 4.0 * butterworth_delay_s(auto.cutoff_hz) * (1.0 - 1e-12)
        assert auto.adaptation_time_s >= AUTO_ADAPTATION_TIME_S * (1.0 - 1e-12)
        assert 0.0 < auto.leak_per_step <= 0.5


@pytest.mark.parametrize(("change", "shown"), [
    ({"cutoff_hz": 200.0}, "cutoff_hz"), ({"cutoff_hz": 0.0}, "cutoff_hz"), ({"step": 2.0}, "step"),
    ({"period_s": 0.0}, "period_s"), ({"dead_zone_sigmas": -1.0}, "dead_zone_sigmas"),
    ({"leak_per_step": 1.0}, "leak_per_step"), ({"noise_time_s": math.nan}, "noise_time_s"),
    ({"axis_gain": np.array([1.0, 0.0, 1.0])}, "axis_gain"), ({"axis_gain": np.array([1.0, 1.5, 1.0])}, "axis_gain"),
])
def test_out_of_range_options_are_refused(change, shown):
    with pytest.raises(DesignError, match=shown):
        dataclasses.replace(auto_filtered_learning(DT, MOTOR_S), **change)


# --- the filtered law (10f) ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def vehicle():
    """hex_x at 400 Hz, moments and thrust: (M_v, M, B, M_v^+, M_v w_h^2 the hover's v)."""
    frame = load_frame("hex_x")
    inputs = thrust_inputs(rate_design(frame, RATE_HZ), frame)
    hover = inputs.M_v @ hover_speed_squared(frame)
    return inputs.M_v, inputs.M, inputs.B, np.linalg.pinv(inputs.M_v), hover


def commands(hover: np.ndarray, steps: int, scale: float = 1.0, seed: int = 0,
             moments: tuple[float, float, float] = (0.3, 0.3, 0.3)) -> np.ndarray:
    """v(k) (steps, 4): three sines per axis (0.3-3 Hz) about hover, moments of ``moments``, thrust +-15 %."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps)[:, None, None] * DT
    frequency = rng.uniform(0.3, 3.0, size=(1, 4, 3))
    phase = rng.uniform(0.0, 2.0 * math.pi, size=(1, 4, 3))
    wave = np.sin(2.0 * math.pi * frequency * t + phase).sum(axis=2) / 3.0
    return scale * (hover + wave * np.r_[moments, 0.15 * hover[3]])


def lag_average(time_constant_s: float) -> tuple[float, float]:
    """(e^{-dt/T}, c) of a first-order lag under a zero-order hold: over a step of command u from u_m,
    ``u_m(t) = u + (u_m - u) e^{-t/T}``, whose mean over the step is ``u - c (u - u_m)``,
    ``c = (T/dt) (1 - e^{-dt/T})``."""
    decay = math.exp(-DT / time_constant_s)
    return decay, time_constant_s / DT * (1.0 - decay)


def test_lag_average_is_the_mean_of_the_continuous_response():
    decay, c = lag_average(MOTOR_S)
    u, u_m = 2.0, -1.0
    mean, _ = scipy.integrate.quad(lambda t: u + (u_m - u) * math.exp(-t / MOTOR_S), 0.0, DT, epsabs=1e-14)
    assert u - c * (u - u_m) == pytest.approx(mean / DT, rel=1e-12)
    assert decay == pytest.approx(math.exp(-DT / MOTOR_S), rel=1e-15)


class LaggedPlant:
    """``eps(k) = x(k+1) - x(k) - B v(k)`` of the rate plant for allocation ``(M_v^+ + theta) v``, motors lagged."""

    def __init__(self, vehicle, effectiveness: np.ndarray, time_constant_s: float = MOTOR_S) -> None:
        _, self.M, self.B, self.pinv, _ = vehicle
        self.effectiveness = effectiveness
        self.decay, self.c = lag_average(time_constant_s) if time_constant_s > 0 else (0.0, 0.0)
        self.motors: np.ndarray | None = None

    def eps(self, theta: np.ndarray, v: np.ndarray) -> np.ndarray:
        """For one member (theta (l, 4), v (4,)) or a batch (leading axes on both)."""
        u = ((self.pinv + theta) @ v[..., None])[..., 0]
        if self.motors is None:
            self.motors = u.copy()  # settled on the first command
        average = u - self.c * (u - self.motors)
        self.motors = u + (self.motors - u) * self.decay
        return ((self.effectiveness * average) @ self.M.T - v[..., :3]) @ self.B.T


def regressor(v: np.ndarray, options: FilteredLearning) -> tuple[np.ndarray, np.ndarray]:
    """phi(k) = F v_a(k) and the N(k) of (10f) (running mean square, floored), written out from the docstring."""
    decay, c = lag_average(options.motor_time_constant_s)
    lagged = v[0].copy()
    averaged = np.empty_like(v)
    for k, command in enumerate(v):
        averaged[k] = command - c * (command - lagged)
        lagged = command + (lagged - command) * decay
    b, a = scipy.signal.butter(2, options.cutoff_hz / (0.5 * RATE_HZ))
    phi = scipy.signal.lfilter(b, a, averaged, axis=0, zi=scipy.signal.lfilter_zi(b, a)[:, None] * averaged[0])[0]
    alpha = 1.0 - math.exp(-DT / options.noise_time_s)
    power = np.empty_like(phi)
    running = phi[0] ** 2
    for k, sample in enumerate(phi):
        running = running + alpha * (sample**2 - running)
        power[k] = running
    return phi, np.maximum(power, POWER_FLOOR * power.max(axis=1, keepdims=True))


def moment_error(vehicle, theta: np.ndarray) -> np.ndarray:
    """``M Lambda (M_v^+ + theta) - [I 0]`` (3, 4): what the moment rows get wrong, 0 at any theta*."""
    _, M, _, pinv, _ = vehicle
    return (M * LAMBDA) @ (pinv + theta) - np.eye(3, 4)


def options(**change) -> FilteredLearning:
    base = FilteredLearning(period_s=DT, motor_time_constant_s=MOTOR_S, cutoff_hz=4.0, step=0.01, axis_gain=GAIN)
    return dataclasses.replace(base, **change)


def start(vehicle) -> np.ndarray:
    """A theta_hat 5 % off the nominal pseudo-inverse, column by column, seeded."""
    pinv = vehicle[3]
    return np.random.default_rng(0).normal(size=pinv.shape) * 0.05 * np.abs(pinv).max(axis=0)


def test_noise_free_step_is_the_law_10f_exactly(vehicle):
    """Constant theta_hat (each update is taken on a copy), no noise, no dead zone: the filtered error is
    ``B M Lambda theta_tilde F v_a`` exactly (items 1-2), so each update is
    ``-(mu / lambda_max(M M^T)) M^T Gamma a (N^-1 phi)^T / (1 + phi^T N^-1 phi)`` with ``a = M Lambda theta_tilde phi``
    from an independent regressor; none in the first SETTLE_STEPS (item 6)."""
    _, M, _, _, hover = vehicle
    rule = options(dead_zone_sigmas=0.0)
    law = Filtered(rule, M, vehicle[2], None, (), 4)
    plant = LaggedPlant(vehicle, LAMBDA)
    theta = start(vehicle)
    steps = 300
    v = commands(hover, steps)
    phi, N = regressor(v, rule)
    lambda_max = float(np.linalg.eigvalsh(M @ M.T).max())
    for k in range(steps):
        trial = theta.copy()
        law.update(trial, plant.eps(theta, v[k]), v[k], 1.0, None)
        if k < SETTLE_STEPS:
            assert np.array_equal(trial, theta), k
            continue
        a = moment_error(vehicle, theta) @ phi[k]
        q = float(phi[k] @ (phi[k] / N[k]))
        expected = -(rule.step / (lambda_max * (1.0 + q))) * np.outer(M.T @ (GAIN * a), phi[k] / N[k])
        change = trial - theta
        assert_allclose(change, expected, rtol=0, atol=1e-9 * np.abs(expected).max())  # measured 1e-12
    assert law.updates == steps - SETTLE_STEPS


@pytest.mark.parametrize(("mu", "scale", "moments"), [
    (0.01, 1.0, (0.3, 0.3, 0.3)), (1.9, 1.0, (0.3, 0.3, 0.3)), (1.9, 1e3, (0.3, 0.3, 0.3)),
    (1.0, 1e-3, (0.3, 0.3, 0.3)), (1.0, 1.0, (1.0, 0.01, 0.1)),
])
def test_preconditioned_lyapunov_function_never_increases_noise_free(vehicle, mu, scale, moments):
    """The docstring's guarantee, under its assumptions (noise-free, theta_hat constant over the filter's memory,
    0 < Lambda <= I, Gamma <= I, instrument = regressor), with the dead zone on: in the preconditioned metric of the
    step, ``W_N = tr(theta_tilde^T Lambda theta_tilde N)``, every step gives
    ``W_N+ - W_N <= -m y'^T Gamma y' (2 - mu q / (1 + q))``, for any ``0 < mu < 2`` and any size of regressor.

    The plain ``tr(theta_tilde^T Lambda theta_tilde)`` is not such a function once N weighs the columns unequally:
    with roll, pitch and yaw commands of 1, 0.01 and 0.1 it grows on most of the steps (measured 199 of 290), which is
    asserted so that the docstring keeps saying which W it means."""
    _, M, B, pinv, hover = vehicle
    rule = options(step=mu)
    law = Filtered(rule, M, B, None, (), 4)
    plant = LaggedPlant(vehicle, LAMBDA)
    theta = start(vehicle)
    steps = 400
    v = commands(hover, steps, scale=scale, seed=1, moments=moments)
    phi, N = regressor(v, rule)
    lambda_max = float(np.linalg.eigvalsh(M @ M.T).max())
    M_lambda = M * LAMBDA
    theta_star = np.linalg.pinv(M_lambda) @ (np.eye(3, 4) - M_lambda @ pinv)  # one theta*: any gives the same steps

    def W(th: np.ndarray, weights: np.ndarray) -> float:
        tilde = th - theta_star
        return float(np.sum(weights * np.sum(tilde * (LAMBDA[:, None] * tilde), axis=0)))

    plain_increases = 0
    for k in range(steps):
        trial = theta.copy()
        law.update(trial, plant.eps(theta, v[k]), v[k], 1.0, None)
        change = trial - theta
        if k < SETTLE_STEPS:
            continue
        q = float(phi[k] @ (phi[k] / N[k]))
        m = mu / (lambda_max * (1.0 + q))
        s = phi[k] / N[k]
        # y' from the rank-one step itself: change = -m M^T Gamma y' s^T
        y_dead = -np.linalg.lstsq(M.T * GAIN, change @ s / (m * (s @ s)), rcond=None)[0]
        bound = -m * float(y_dead @ (GAIN * y_dead)) * (2.0 - mu * q / (1.0 + q))
        before = W(theta, N[k])
        increase = W(trial, N[k]) - before
        assert increase <= bound + 1e-12 * before, k
        assert bound < 0.0, k  # the excitation keeps the error outside the dead zone at every step here
        plain_increases += W(trial, np.ones(4)) > W(theta, np.ones(4))
    if moments == (1.0, 0.01, 0.1):
        assert plain_increases > 0


def test_noise_free_estimate_converges_in_the_excited_directions(vehicle):
    """theta_hat updated at every step (mu = 0.01: T_a = 0.25 s, 4.4 filter delays; Gamma = I), no leak: the moment
    rows' error ``M Lambda (M_v^+ + theta_hat) - [I 0]`` goes from 3.0 (Frobenius) to below 2e-3 of that in 10 s
    (measured 4.4e-4 and 6.6e-4 for two seeds of commands; what is left is the dead zone that the smooth motion's
    share of the noise estimate opens, 3e-5 rad/s)."""
    _, M, B, _, hover = vehicle
    law = Filtered(options(axis_gain=None), M, B, None, (), 4)
    plant = LaggedPlant(vehicle, LAMBDA)
    theta = np.zeros((6, 4))
    initial = np.linalg.norm(moment_error(vehicle, theta))
    steps = 4000
    v = commands(hover, steps, seed=2)
    for k in range(steps):
        law.update(theta, plant.eps(theta, v[k]), v[k], 1.0, None)
    assert initial > 2.0
    assert np.linalg.norm(moment_error(vehicle, theta)) < 2e-3 * initial


def noisy_run(vehicle, rule: FilteredLearning, sigma_rad_s: np.ndarray, steps: int, members: int,
              effectiveness: np.ndarray | None = None):
    """A batch of ``members`` flights with their own commands and white gyro noise: per step and member, the noise
    estimate (steps, C, 3) and whether theta_hat moved (steps, C). (A batch member is the single law: tested below.)"""
    _, M, B, _, hover = vehicle
    law = Filtered(rule, M, B, None, (members,), 4)
    plant = LaggedPlant(vehicle, np.ones(6) if effectiveness is None else effectiveness)
    rng = np.random.default_rng(members)
    noise = rng.normal(size=(steps + 1, members, 3)) * sigma_rad_s
    v = np.stack([commands(hover, steps, seed=c) for c in range(members)], axis=1)
    theta = np.zeros((members, 6, 4))
    estimate, moved = np.empty((steps, members, 3)), np.zeros((steps, members), dtype=bool)
    for k in range(steps):
        before = theta.copy()
        law.update(theta, plant.eps(theta, v[k]) + noise[k + 1] - noise[k], v[k], 1.0, None)
        estimate[k] = law.noise_rad_s
        moved[k] = np.any(theta != before, axis=(1, 2))
    return estimate, moved


def test_noise_estimate_converges_to_the_injected_sigma(vehicle):
    """sigma 1, 2 and 0.5 deg/s on the three axes, with a model error (two degraded motors) driving smooth
    prediction errors, four flights: from 2 s on the estimate averages within 3 % of each sigma and stays within 20 %
    (measured 0.8 % and 12 %; an EWMA over 1 s of second differences has about 4 % of spread); after 0.5 s (the
    mean of the first 200 samples) it is within 20 % (measured 14 %; an EWMA started at 0 was 37 % low there)."""
    sigma = np.deg2rad([1.0, 2.0, 0.5])
    estimate, _ = noisy_run(vehicle, options(), sigma, 2400, 4, effectiveness=LAMBDA)
    ratio = estimate / sigma
    late = ratio[int(2 * RATE_HZ):]
    assert_allclose(late.mean(axis=(0, 1)), 1.0, atol=0.03)
    assert np.all(np.abs(late - 1.0) < 0.2)
    assert np.all(np.abs(ratio[int(0.5 * RATE_HZ)] - 1.0) < 0.2)


def test_dead_zone_lets_noise_move_theta_hat_on_the_predicted_share_of_steps(vehicle):
    """No model error (Lambda = I, theta_hat = 0 is right), 1 deg/s of white gyro noise: each axis's filtered error
    exceeds kappa sigma on 2 Phi(-kappa) of the steps, so theta_hat moves on about 1 - (1 - 2 Phi(-3))^3 = 0.81 %
    of them. Eight flights of 6 s (exceedances come in runs of 3-8 steps: some 40 independent ones). Once the noise
    estimate has settled (2 s): between a third of the prediction (a dead zone 20 % wider than kappa sigma gives a
    tenth) and twice it (20 % narrower: six times); measured 0.86. From the first step on: below 2.5x, measured
    0.95 (before the estimate's warm-up and the settling against the first sample's noise: 6.4x over the run, 17x
    over its first 2 s, every flight learning from noise for the 40 steps after its start)."""
    predicted = 1.0 - (1.0 - 2.0 * scipy.stats.norm.cdf(-3.0)) ** 3
    _, moved = noisy_run(vehicle, options(step=0.0025), np.full(3, np.deg2rad(1.0)), 2400, 8)
    settled = moved[int(2 * RATE_HZ):]
    assert predicted / 3.0 < settled.mean() < 2.0 * predicted
    assert moved.mean() < 2.5 * predicted


def test_leak_pulls_the_moment_columns_to_zero_and_keeps_the_thrust_column(vehicle):
    """Zero prediction error (no lag modelled, none in the plant): only the leak acts, ``(1 - l)`` per step on the
    moment columns once settled; auto's leak (dt / 2) takes them to 1/e in 2 s."""
    _, M, B, _, hover = vehicle
    leak = auto_filtered_learning(DT, 0.0).leak_per_step
    law = Filtered(options(motor_time_constant_s=0.0, leak_per_step=leak), M, B, None, (), 4)
    theta0 = start(vehicle)
    theta = theta0.copy()
    steps = 800 + SETTLE_STEPS
    v = commands(hover, steps)
    expected = theta0.copy()
    for k in range(steps):
        law.update(theta, np.zeros(3), v[k], 1.0, None)
        if k >= SETTLE_STEPS:
            expected[:, :3] *= 1.0 - leak
        assert_allclose(theta, expected, rtol=1e-13, atol=0)
    assert np.array_equal(theta[:, 3], theta0[:, 3])
    assert_allclose(theta[:, :3], theta0[:, :3] * math.exp(-1.0), rtol=1e-3)


def test_a_zero_moment_instrument_leaves_the_moment_columns(vehicle):
    """Item 5: the instrument replaces the regressor in the outer product, so with a moment instrument of 0 (hover)
    the moment columns do not learn, whatever the moment commands and errors; the thrust column still learns."""
    _, M, B, _, hover = vehicle
    law = Filtered(options(), M, B, None, (), 4)
    plant = LaggedPlant(vehicle, LAMBDA)
    theta0 = start(vehicle)
    theta = theta0.copy()
    v = commands(hover, 400, seed=5)
    instrument = v * np.array([0.0, 0.0, 0.0, 1.0])
    for k in range(len(v)):
        law.update(theta, plant.eps(theta, v[k]), v[k], 1.0, None, instrument=instrument[k])
    assert np.array_equal(theta[:, :3], theta0[:, :3])
    assert np.abs(theta[:, 3] - theta0[:, 3]).max() > 1e-3 * np.abs(theta0[:, 3]).max()


@pytest.mark.parametrize(("rate_hz", "settle_steps"), [(100.0, 17), (400.0, SETTLE_STEPS), (1000.0, 375)])
def test_settling_lasts_three_delays_or_until_the_first_samples_noise_has_faded(vehicle, rate_hz, settle_steps):
    """Item 6 at 4 Hz: three filter delays (17 steps at 100 Hz) where they are the longer, else until
    ``sqrt(2) |1 - s(k)| <= g_F`` (110 steps at 400 Hz, 375 at 1 kHz): the first update is at that step."""
    _, M, B, _, hover = vehicle
    law = Filtered(options(period_s=1.0 / rate_hz), M, B, None, (), 4)
    theta = np.zeros((6, 4))
    for k in range(settle_steps + 1):
        law.update(theta, np.full(3, 1e-3), hover * (1.0 + 0.01 * math.sin(k)), 1.0, None)
        assert np.any(theta) == (k == settle_steps), k


def test_restart_settles_again_and_keeps_the_noise_estimate(vehicle):
    _, M, B, _, hover = vehicle
    law = Filtered(options(), M, B, None, (), 4)
    plant = LaggedPlant(vehicle, LAMBDA)
    rng = np.random.default_rng(6)
    theta = np.zeros((6, 4))
    v = commands(hover, 600, seed=6)
    for k in range(300):
        law.update(theta, plant.eps(theta, v[k]) + rng.normal(scale=0.01, size=3), v[k], 1.0, None)
    law.restart()
    noise = law.noise_rad_s.copy()
    assert np.all(noise > 0.0)
    for k in range(300, 300 + SETTLE_STEPS):
        before = theta.copy()
        law.update(theta, plant.eps(theta, v[k]), v[k], 1.0, None)
        assert np.array_equal(theta, before)
        if k == 300:  # the first sample after the gap gives no difference to the noise estimate
            assert np.array_equal(law.noise_rad_s, noise)
    before = theta.copy()
    law.update(theta, plant.eps(theta, v[300 + SETTLE_STEPS]), v[300 + SETTLE_STEPS], 1.0, None)
    assert not np.array_equal(theta, before)


def test_batch_members_equal_single_runs(vehicle):
    """Three members with their own commands, instruments and errors, members left out of steps (``where``), some
    restarted, leak and an active projection radius: each member equals a single law given only its own steps."""
    _, M, B, _, hover = vehicle
    rule = options(step=0.05, leak_per_step=0.001)
    radius = 2e4
    batch = Filtered(rule, M, B, radius, (3,), 4)
    singles = [Filtered(rule, M, B, radius, (), 4) for _ in range(3)]
    theta_batch = np.zeros((3, 6, 4))
    theta_single = [np.zeros((6, 4)) for _ in range(3)]
    rng = np.random.default_rng(7)
    v = np.stack([commands(hover, 500, seed=10 + c) for c in range(3)], axis=1)
    for k in range(500):
        eps = rng.normal(scale=0.01, size=(3, 3)) + 0.002 * math.sin(k / 20.0)
        z = v[k] * (1.0 + 0.01 * rng.normal(size=(3, 4)))
        where = None if k % 7 == 0 else rng.uniform(size=3) > 0.2
        batch.update(theta_batch, eps, v[k], 1.0, where, instrument=z)
        for c in range(3):
            if where is None or where[c]:
                singles[c].update(theta_single[c], eps[c], v[k, c], 1.0, None, instrument=z[c])
        if k == 200:
            batch.restart(np.array([True, False, True]))
            singles[0].restart()
            singles[2].restart()
    for c in range(3):
        assert np.linalg.norm(theta_single[c]) == pytest.approx(radius, rel=1e-12)  # the projection bit
        assert_allclose(theta_batch[c], theta_single[c], rtol=0, atol=1e-12 * np.abs(theta_single[c]).max())
        assert_allclose(batch.noise_rad_s[c], singles[c].noise_rad_s, rtol=1e-12)  # measured 1e-16
