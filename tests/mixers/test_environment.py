"""The environment of the rigid-body plants (mixers.plants.environment, docs/environment.md), each piece against
an analytic value: the Butterworth's -3 dB point and lag, the OU torque's variance and correlation and its effect
on the body, the CG offset's moment, aliasing of the rotor frequency, the sample jitter, the raw noise floor; the
calm profile bit for bit; the scenario keys."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose, assert_array_equal

from companion.simulation import simulate
from mixers.errors import ConfigError
from mixers.fields import load_yaml_mapping
from mixers.filters import prewarped_butterworth2
from mixers.geometry import GRAVITY_M_S2, Rotor, effectiveness_matrix, hover_speed_squared, load_frame, thrust_vector
from mixers.plants.environment import (
    NOISE_BLOCK_STEPS,
    EnvironmentSettings,
    GyroLowPass,
    RotorVibration,
    Turbulence,
    cg_moment_matrix,
    environment_profile,
    interpolate_at,
)
from mixers.plants.rigid_body import RigidBodyPlant
from mixers.scenario import load_scenario, resolve_scenario_path, scenario_from_mapping


@pytest.fixture(scope="module")
def hex_x():
    return load_frame("hex_x")


def settings(**values) -> EnvironmentSettings:
    """EnvironmentSettings with vectors given as lists."""
    return EnvironmentSettings(**{k: np.asarray(v, dtype=float) if isinstance(v, list) else v
                                  for k, v in values.items()})


def response(b: np.ndarray, a: np.ndarray, frequency_hz: float, sample_rate_hz: float) -> complex:
    """H(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2) at z = exp(j 2 pi f / fs)."""
    z = np.exp(-2j * np.pi * frequency_hz / sample_rate_hz) ** np.arange(3)
    return complex(b @ z / (a @ z))


def test_butterworth_is_minus_3_db_and_a_quarter_period_late_at_the_cutoff():
    """PX4's pre-warped bilinear Butterworth: |H(fc)| = 1/sqrt(2) and -90 deg exactly (measured to 1e-15),
    unit gain at DC, and a sine at fc through the filter blocks the plant runs comes out 1/sqrt(2) as large and
    1/(4 fc) = 6.25 ms late at 40 Hz (fit over 7 s: measured 1e-15 and 3e-18 s off)."""
    fs, fc = 1000.0, 40.0
    b, a = prewarped_butterworth2(fc, fs)
    h = response(b, a, fc, fs)
    assert abs(h) == pytest.approx(1.0 / math.sqrt(2.0), abs=1e-12)
    assert np.angle(h) == pytest.approx(-math.pi / 2.0, abs=1e-12)
    assert response(b, a, 0.0, fs) == pytest.approx(1.0, abs=1e-12)
    block = 4
    t = np.arange(2000 * block) / fs
    x = np.sin(2.0 * np.pi * fc * t)
    low_pass = GyroLowPass(fc, fs, block, np.zeros((1, 3)))
    y = np.concatenate([low_pass.filter(np.repeat(x[i:i + block, None], 3, axis=1)[None])[0]
                        for i in range(0, len(x), block)])[:, 0]
    settled = t >= 1.0
    basis = np.column_stack([np.sin(2 * np.pi * fc * t[settled]), np.cos(2 * np.pi * fc * t[settled])])
    (s, c), *_ = np.linalg.lstsq(basis, y[settled], rcond=None)
    assert math.hypot(s, c) == pytest.approx(1.0 / math.sqrt(2.0), abs=1e-9)
    lag_s = -math.atan2(c, s) / (2.0 * math.pi * fc)
    assert lag_s == pytest.approx(1.0 / (4.0 * fc), abs=1e-9)
    with pytest.raises(ValueError,
                       match=r"^gyro_cutoff_hz: expected a number in \(0, 500\) Hz \(below Nyquist\), found 500.0$"):
        GyroLowPass(500.0, fs, block, np.zeros((1, 3)))


def test_ou_torque_has_its_variance_and_correlation():
    """sigma = [0.5, 1, 2] N m, T = 20 ms, 1 kHz substeps, 40 members x 5000 periods of 10 substeps: the pooled
    variance within 5 standard errors of sigma^2 (AR(1): rel. s.e. sqrt(2 (1 + rho^2) / (N (1 - rho^2))) = 0.45 %,
    measured 0.09-0.21 % off) and the autocorrelation exp(-lag / T) at 1, 20 and 60 ms within 0.02 (measured at most
    0.0065 off; twice T would be 0.24 off at 20 ms). The stage values between boundaries are their means (the
    torque is linear over a substep)."""
    sigma, T, h, n, members, periods = np.array([0.5, 1.0, 2.0]), 0.02, 1e-3, 10, 40, 5000
    turbulence = Turbulence(sigma, T, substeps=n, substep_s=h,
                            generators=[np.random.default_rng([9, c]) for c in range(members)])
    start = turbulence.state.copy()
    stages = np.array([turbulence.stage_torques() for _ in range(periods)])  # (periods, C, 2 n + 1, 3)
    assert_array_equal(stages[0, :, 0], start)
    assert_array_equal(stages[1:, :, 0], stages[:-1, :, -1])  # each period starts where the last ended
    assert_allclose(stages[..., 1::2, :], 0.5 * (stages[..., :-1:2, :] + stages[..., 2::2, :]), rtol=1e-12, atol=1e-15)
    ends = stages[:, :, 2::2].transpose(1, 0, 2, 3).reshape(members, -1, 3)
    series = np.concatenate([start[:, None], ends], axis=1)  # the boundaries, (C, periods n + 1, 3)
    N = series.shape[0] * series.shape[1]
    rho = math.exp(-h / T)
    relative_se = math.sqrt(2.0 * (1.0 + rho**2) / (N * (1.0 - rho**2)))
    assert_allclose(np.mean(series**2, axis=(0, 1)), sigma**2, rtol=5.0 * relative_se)
    for lag in (1, 20, 60):
        correlation = np.mean(series[:, lag:] * series[:, :-lag], axis=(0, 1)) / sigma**2
        assert_allclose(correlation, math.exp(-lag * h / T), rtol=0, atol=0.02)


def test_turbulence_moves_the_body(hex_x):
    """Rotors without effect (Lambda = 0), roll torque only: the roll rate is the trapezoid integral of the
    torque over the substeps divided by J_xx (RK4 is exact for a piecewise-linear torque), measured 4e-16 rad/s
    off a replica of the torque stream (default_rng([seed, 2])) on 0.2 rad/s; pitch and yaw stay exactly zero."""
    environment = settings(turbulence_torque_Nm=[0.05, 0.0, 0.0], turbulence_time_s=0.02)
    plant = RigidBodyPlant(hex_x, control_period_s=0.01, seed=4, environment=environment)
    replica = Turbulence(environment.turbulence_torque_Nm, 0.02, substeps=10, substep_s=1e-3,
                         generators=[np.random.default_rng([4, 2])])
    off = np.zeros(hex_x.motor_count)
    momentum = 0.0
    for _ in range(300):
        torque = replica.stage_torques()[0, ::2, 0]
        momentum += float(np.sum(0.5 * (torque[1:] + torque[:-1])) * 1e-3)
        plant.step(off, off)
        p, q, r = plant.true_rates_rad_s
        assert q == 0.0 and r == 0.0
        assert p == pytest.approx(momentum / hex_x.inertia_kg_m2[0, 0], rel=0, abs=1e-13)
    assert abs(p) > 0.01  # it moved


def test_cg_offset_gives_the_moment_of_the_thrust_about_the_true_cg(hex_x):
    """(-c) x (0, 0, -T) = (c_y T, -c_x T, 0): the matrix is the effectiveness of the rotors moved by -c, and at
    hover trim the body accelerates at that moment over J (one axis, no gyroscopic term: measured 1e-15 rad/s off
    0.3-0.4 rad/s, the hover trim's rounding; the matrix 2e-22 off)."""
    c = np.array([0.01, -0.02, 0.3])
    moved = dataclasses.replace(hex_x, rotors=tuple(
        dataclasses.replace(rotor, position_m=tuple(np.subtract(rotor.position_m, c).tolist()))
        for rotor in hex_x.rotors))
    assert all(isinstance(rotor, Rotor) for rotor in moved.rotors)
    assert_allclose(effectiveness_matrix(hex_x) + cg_moment_matrix(c, thrust_vector(hex_x)),
                    effectiveness_matrix(moved), rtol=0, atol=1e-18)
    weight = hex_x.mass_kg * GRAVITY_M_S2
    assert_allclose(cg_moment_matrix(c, thrust_vector(hex_x)) @ hover_speed_squared(hex_x),
                    [c[1] * weight, -c[0] * weight, 0.0], rtol=1e-12)
    zero, ones = np.zeros(hex_x.motor_count), np.ones(hex_x.motor_count)
    for axis, offset in ((1, [0.01, 0.0, 0.3]), (0, [0.0, 0.01, -0.2])):
        plant = RigidBodyPlant(hex_x, control_period_s=0.01, environment=settings(cg_offset_m=offset))
        assert plant._environment is None  # a moment only: nothing between the body and the gyro
        for _ in range(10):
            plant.step(zero, ones)
        moment = (offset[1] if axis == 0 else -offset[0]) * weight
        expected = np.zeros(3)
        expected[axis] = moment * 0.1 / hex_x.inertia_kg_m2[axis, axis]
        assert_allclose(plant.true_rates_rad_s, expected, rtol=1e-9, atol=1e-14)
        assert_array_equal(plant.rates_rad_s, plant.true_rates_rad_s)


def vibration_phases(seed: int, motors: int) -> tuple[np.ndarray, np.ndarray]:
    """The documented draws of RotorVibration: initial angles (l,), then phases (2 l, 3), rotor harmonic first."""
    draws = np.random.default_rng([seed, 3]).random(motors + 2 * motors * 3) * 2.0 * math.pi
    return draws[:motors], draws[motors:].reshape(2 * motors, 3)


@pytest.mark.parametrize("cutoff_hz", [0.0, 40.0])
def test_rotor_vibration_aliases_at_the_control_rate(cutoff_hz):
    """paper_hexacopter hovers at 782.9 rad/s = 124.60 Hz; sampled at 100 Hz its imbalance shows at 24.60 Hz.
    Without a filter every sample is sum_i A cos(phi_i + omega_h t + theta_i) (measured 2e-12 A off: the angle's
    rounding over 1000 periods); with the 40 Hz low-pass at the 1 kHz physics rate the alias is |H(124.6 Hz)| =
    0.0933 as large and phase-shifted by H (measured 3e-13 A off once settled)."""
    frame = load_frame("paper_hexacopter")
    amplitude = math.radians(1.0)
    environment = settings(vibration_rotor_rad_s=[amplitude, 0.0, 0.0], gyro_cutoff_hz=cutoff_hz)
    plant = RigidBodyPlant(frame, control_period_s=0.01, seed=2, environment=environment)
    omega_h = float(np.sqrt(hover_speed_squared(frame))[0])
    rotor_hz = omega_h / (2.0 * math.pi)
    alias_hz = abs(rotor_hz - round(rotor_hz / 100.0) * 100.0)
    assert alias_hz == pytest.approx(24.60, abs=0.01)
    zero, ones = np.zeros(frame.motor_count), np.ones(frame.motor_count)
    steps = 1000
    t = np.arange(1, steps + 1) * 0.01
    roll = np.empty(steps)
    for k in range(steps):
        plant.step(zero, ones)
        roll[k] = plant.rates_rad_s[0]
    angles, phases = vibration_phases(2, frame.motor_count)
    phasor = np.sum(np.exp(1j * (angles + phases[:frame.motor_count, 0])))
    spectrum = np.abs(np.fft.rfft(roll))
    assert np.fft.rfftfreq(steps, 0.01)[np.argmax(spectrum)] == pytest.approx(alias_hz, abs=0.1)
    if cutoff_hz == 0.0:
        expected = amplitude * np.real(phasor * np.exp(1j * omega_h * t))
        assert_allclose(roll, expected, rtol=0, atol=1e-9 * amplitude)
        return
    b, a = prewarped_butterworth2(cutoff_hz, 1000.0)
    gain = response(b, a, rotor_hz, 1000.0)
    assert abs(gain) == pytest.approx(0.0933, abs=1e-4)
    expected = amplitude * np.real(gain * phasor * np.exp(1j * omega_h * t))
    settled = t >= 0.5
    assert_allclose(roll[settled], expected[settled], rtol=0, atol=1e-9 * amplitude)


def test_vibration_grows_with_the_square_of_the_speed_and_follows_the_rotor_angle(hex_x):
    """(omega / omega_h)^2 scaling exact; the rotation angle through a motor transient equals the integral of
    the closed-form speed (quadrature to 1e-9 rad)."""
    times = np.arange(1, 5) * 1e-3
    vibration = RotorVibration(settings(vibration_rotor_rad_s=[0.01, 0.02, 0.0],
                                        vibration_blade_pass_rad_s=[0.0, 0.01, 0.005]),
                               frame=hex_x, times_s=times, generators=[np.random.default_rng([1, 3])])
    hover = np.sqrt(hover_speed_squared(hex_x))
    angles = np.random.default_rng(0).uniform(0.0, 2.0 * math.pi, (1, 4, hex_x.motor_count))
    assert_allclose(vibration.at(angles, np.broadcast_to(1.1 * hover, angles.shape)),
                    1.21 * vibration.at(angles, np.broadcast_to(hover, angles.shape)), rtol=1e-12, atol=1e-18)
    start = vibration.angle_rad.copy()
    speed, command = hover[None] * 0.8, hover[None] * 1.2
    vibration.period(speed, command)
    tm = hex_x.motor_time_constant_s
    fine = np.linspace(0.0, times[-1], 40001)
    omega = command + (speed - command) * np.exp(-fine / tm)[:, None]
    turned = np.trapezoid(omega, fine, axis=0)
    assert_allclose(np.exp(1j * vibration.angle_rad), np.exp(1j * (start + turned)), rtol=0, atol=1e-9)


def test_jitter_samples_between_substeps(hex_x):
    """interpolate_at is linear and exact at the samples; on a plant whose roll rate ramps linearly (a constant
    CG moment) each sample is the rate delta before the step end, delta = 0.8 ms x U[0, 1) of
    default_rng([seed, 4]), across 5 substeps of 0.5 ms (measured 4e-14 rad/s off the ramp's 0.01-4 rad/s)."""
    series = np.arange(12.0).reshape(1, 4, 3) * np.array([1.0, 2.0, -1.0])
    for position in (0.0, 1.0, 2.25, 3.0):
        expected = np.interp(position, np.arange(4), series[0, :, 1])
        assert interpolate_at(series, np.array([position]))[0, 1] == pytest.approx(expected, abs=1e-15)
    jitter = 8e-4
    plant = RigidBodyPlant(hex_x, control_period_s=0.0025, physics_rate_hz=2000.0, seed=6,
                           environment=settings(cg_offset_m=[0.0, 0.01, 0.0], sample_jitter_s=jitter))
    slope = 0.01 * hex_x.mass_kg * GRAVITY_M_S2 / hex_x.inertia_kg_m2[0, 0]
    draws = np.random.default_rng([6, 4]).random((NOISE_BLOCK_STEPS, 1))[:, 0]
    zero, ones = np.zeros(hex_x.motor_count), np.ones(hex_x.motor_count)
    delays = []
    for k in range(NOISE_BLOCK_STEPS):
        plant.step(zero, ones)
        t_s = (k + 1) * 0.0025
        assert plant.rates_rad_s[0] == pytest.approx(slope * (t_s - jitter * draws[k]), rel=1e-9, abs=1e-15)
        delays.append((plant.true_rates_rad_s[0] - plant.rates_rad_s[0]) / slope)
    assert 0.0 <= min(delays) and max(delays) < jitter
    with pytest.raises(ValueError, match="sample_jitter_s"):
        RigidBodyPlant(hex_x, control_period_s=0.0025, environment=settings(sample_jitter_s=0.003))


def test_raw_gyro_noise_through_the_low_pass_has_the_filter_s_noise_bandwidth(hex_x):
    """Density rho on the raw gyro at 1 kHz, 40 Hz low-pass, sampled at 100 Hz, at rest: sample std
    rho sqrt(f / 2) sqrt(sum h_k^2) (h the impulse response: sqrt(sum h^2) = 0.2969, near the continuous filter's
    sqrt(1.111 fc / (f / 2)) = 0.2981), within 5 standard
    errors (5 % for 5000 samples; measured at most 2.0 % off). Without the filter it is rho sqrt(f / 2) (1.1 %)."""
    rho = math.radians(0.02)
    impulse = scipy.signal.lfilter(*prewarped_butterworth2(40.0, 1000.0), np.eye(1, 2000)[0])
    for cutoff_hz, bandwidth in ((40.0, math.sqrt(np.sum(impulse**2))), (0.0, 1.0)):
        plant = RigidBodyPlant(hex_x, control_period_s=0.01, seed=3,
                               environment=settings(gyro_noise_density_rad_s_rthz=rho, gyro_cutoff_hz=cutoff_hz))
        off = np.zeros(hex_x.motor_count)
        samples = []
        for _ in range(5000):
            plant.step(off, off)
            samples.append(plant.rates_rad_s)
        expected = rho * math.sqrt(500.0) * bandwidth
        assert_allclose(np.std(samples, axis=0), expected, rtol=5.0 / math.sqrt(2.0 * 5000))
    assert math.sqrt(np.sum(impulse**2)) == pytest.approx(0.2969, abs=1e-4)


# Printed by tests/companion/test_gyro_noise.py's setting (0.2 deg/s, seed 1, 3 s) with main's code at babc3c4,
# before the environment existed (simulate runs the live chain there); equal to 1e-13, the limit across CPUs
# (see test_paper_unchanged_from_its_printed_values).
BEFORE = {
    "hover_motor_fault": ([-0.007227262845024002, 0.0009400579166270646, -0.0035963934373188554],
                          [0.004559089064113433, 0.004713207003568807, 0.00393585568973373]),
    "hover_motor_fault_hex_x": ([0.0012526980980307166, 0.0037567549353413375, -0.000260391885282393],
                                [0.0051820544618676485, 0.004719585717691571, 0.00408757068431491]),
}
CALM_KEYS = {"environment": "calm", "gyro_noise_density_deg_s_rthz": 0, "vibration_rotor_deg_s": [0, 0, 0],
             "vibration_blade_pass_deg_s": [0, 0, 0], "turbulence_torque_Nm": [0, 0, 0], "cg_offset_m": [0, 0, 0],
             "gyro_cutoff_hz": 0, "sample_jitter_s": 0}


@pytest.mark.parametrize("name", sorted(BEFORE))
def test_calm_leaves_seeded_runs_unchanged(name):
    """The calm profile, named or spelt out key by key, flies the numbers it flew before the environment: equal
    to the last bit to the shipped scenario, and to the values printed on main before (to 1e-13, the CPU limit)."""
    mapping = load_yaml_mapping(resolve_scenario_path(name), "scenario")
    mapping["duration_s"] = 3.0
    # The controller the values were printed with (the rigid body's defaults have changed since: INDI, the
    # filtered law, priority desaturation): this test is about the plant.
    mapping["controller"] = {"feedback": "reference_model"}
    mapping["reference_model"] = {"continuous_A": [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]}
    mapping["adaptation"] = {**mapping["adaptation"], "law": "windowed"}
    mapping["allocation"] = {**mapping["allocation"], "desaturation": "clip"}
    runs = []
    for extra in ({}, CALM_KEYS):
        mapping["simulation"] = {**mapping["simulation"], "gyro_noise_deg_s": 0.2, "seed": 1, **extra}
        scenario = scenario_from_mapping(mapping, name=name)
        assert scenario.simulation.environment.calm
        runs.append(simulate(scenario))
    assert_array_equal(runs[0].x, runs[1].x)
    assert_array_equal(runs[0].u, runs[1].u)
    final, rms = BEFORE[name]
    assert_allclose(runs[0].x[-1], final, rtol=1e-13, atol=0)
    assert_allclose(np.sqrt(np.mean(runs[0].x ** 2, axis=0)), rms, rtol=1e-13, atol=0)


def test_outdoor_hover_sets_every_key_and_each_can_be_overridden():
    frame = load_frame("hex_x")
    profile = environment_profile("outdoor_hover", frame)
    base = load_yaml_mapping(resolve_scenario_path("hover_motor_fault_hex_x"), "scenario")
    scenario = scenario_from_mapping({**base, "simulation": {"environment": "outdoor_hover"}})
    env = scenario.simulation.environment
    assert env.gyro_cutoff_hz == 40.0 and env.sample_jitter_s == profile.environment.sample_jitter_s
    assert_array_equal(env.turbulence_torque_Nm, profile.environment.turbulence_torque_Nm)
    # The torque scales with the inertia: the same angular acceleration on every frame.
    paper = environment_profile("outdoor_hover", load_frame("paper_hexacopter")).environment
    assert_allclose(paper.turbulence_torque_Nm / np.diag(load_frame("paper_hexacopter").inertia_kg_m2),
                    env.turbulence_torque_Nm / np.diag(frame.inertia_kg_m2), rtol=1e-15)
    overridden = scenario_from_mapping({**base, "simulation": {
        "environment": "outdoor_hover", "gyro_cutoff_hz": 20, "turbulence_torque_Nm": [0.1, 0.2, 0.0],
        "vibration_rotor_deg_s": [1, 2, 3], "gyro_noise_deg_s": 0.1, "cg_offset_m": [0.01, 0, 0]}})
    o = overridden.simulation.environment
    assert o.gyro_cutoff_hz == 20.0 and o.turbulence_torque_Nm.tolist() == [0.1, 0.2, 0.0]
    assert_allclose(o.vibration_rotor_rad_s, np.deg2rad([1, 2, 3]))
    assert o.cg_offset_m.tolist() == [0.01, 0.0, 0.0]
    assert_array_equal(o.vibration_blade_pass_rad_s, profile.environment.vibration_blade_pass_rad_s)
    assert overridden.simulation.gyro_noise_rad_s == pytest.approx(math.radians(0.1))
    assert load_scenario("hover_motor_fault").simulation.environment.calm


@pytest.mark.parametrize(("key", "value", "message"), [
    ("environment", "windy", "scenario.simulation.environment: 'windy' is not one of calm, outdoor_hover"),
    ("vibration_rotor_deg_s", [1, -1, 0],
     r"scenario.simulation.vibration_rotor_deg_s\[1\]: must be >= 0.0, found -1.0"),
    ("vibration_blade_pass_deg_s", [1, 1], "scenario.simulation.vibration_blade_pass_deg_s: expected 3 entries"),
    ("blade_count", 2.5, "scenario.simulation.blade_count: expected a whole number, found 2.5"),
    ("turbulence_torque_Nm", [0, "x", 0], r"scenario.simulation.turbulence_torque_Nm\[1\]: expected a number"),
    ("turbulence_time_s", 0, "scenario.simulation.turbulence_time_s: must be > 0, found 0.0"),
    ("cg_offset_m", [0.01, ".nan", 0], r"scenario.simulation.cg_offset_m\[1\]: expected a number"),
    ("gyro_cutoff_hz", 500, r"scenario.simulation.gyro_cutoff_hz: must be below half of physics_rate_hz \(500 Hz\)"),
    ("gyro_cutoff_hz", -1, "scenario.simulation.gyro_cutoff_hz: must be >= 0.0, found -1.0"),
    ("sample_jitter_s", 0.002, "scenario.simulation.sample_jitter_s: must be <= 0.001, found 0.002"),
    ("gyro_noise_density_deg_s_rthz", -0.1, "scenario.simulation.gyro_noise_density_deg_s_rthz: must be >= 0.0"),
    ("vibration_deg_s", [1, 1, 1], "scenario.simulation: unknown key 'vibration_deg_s'"),
])
def test_bad_environment_keys_are_refused_in_one_line(key, value, message):
    base = load_yaml_mapping(resolve_scenario_path("hover_motor_fault"), "scenario")
    with pytest.raises(ConfigError, match=message) as error:
        scenario_from_mapping({**base, "simulation": {"environment": "outdoor_hover", key: value}})
    assert "\n" not in str(error.value)
