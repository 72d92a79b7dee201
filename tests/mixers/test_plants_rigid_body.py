"""RigidBodyPlant: conservation laws, motor lag, limits, trim, linear limit, gyro model, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.integrate import solve_ivp

from mixers.design import plant_matrices
from mixers.geometry import GRAVITY_M_S2, effectiveness_matrix, hover_speed_squared, load_frame, thrust_vector
from mixers.plants import make_plant
from mixers.plants.rigid_body import RigidBodyPlant
from mixers.scenario import SimulationSettings, load_scenario


@pytest.fixture(scope="module")
def hex_x():
    frame = load_frame("hex_x")
    assert len(set(np.diag(frame.inertia_kg_m2))) == 3  # asymmetric: the gyroscopic term matters
    return frame


def kinetic_energy(plant: RigidBodyPlant) -> float:
    w = plant.true_rates_rad_s
    return 0.5 * w @ plant.inertia_kg_m2 @ w


def test_torque_free_motion_conserves_world_angular_momentum_and_energy(hex_x):
    plant = RigidBodyPlant(hex_x, control_period_s=0.004, initial_rates_rad_s=[1.0, -0.5, 2.0])
    off = np.zeros(hex_x.motor_count)  # every rotor lost: no moment at all
    L0, E0, w0 = plant.angular_momentum_world(), kinetic_energy(plant), plant.true_rates_rad_s
    for _ in range(2500):  # 10 s
        plant.step(off, off)
    L1 = plant.angular_momentum_world()
    # The body rates precess (asymmetric inertia), so the world-frame check couples w and q.
    assert np.linalg.norm(plant.true_rates_rad_s - w0) > 0.1
    # RK4 at 1 kHz on the coupled (w, q) state: measured 3e-14; 1e-9 is the requirement.
    assert np.linalg.norm(L1 - L0) / np.linalg.norm(L0) < 1e-9
    assert_allclose(kinetic_energy(plant), E0, rtol=1e-9, atol=0.0)  # same requirement for energy
    assert_allclose(np.linalg.norm(plant.attitude_quaternion), 1.0, rtol=1e-14, atol=0.0)  # renormalised


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_constant_rate_about_a_body_axis_integrates_to_the_euler_angle(hex_x, axis):
    rates = np.zeros(3)
    rates[axis] = 0.5
    plant = RigidBodyPlant(hex_x, control_period_s=0.01, initial_rates_rad_s=rates)
    off = np.zeros(hex_x.motor_count)
    for _ in range(100):  # 1 s about a principal axis: w stays constant, the angle grows as w t
        plant.step(off, off)
    # RK4's local error for a 0.5 mrad rotation per substep is ~1e-19: only rounding is left
    # (measured 7e-16 rad); the angle is w t at t = 1 s.
    assert_allclose(plant.euler_rad, rates, rtol=0.0, atol=1e-12)
    assert_allclose(plant.true_rates_rad_s, rates, rtol=0.0, atol=1e-15)


def test_motor_lag_reaches_63_percent_at_the_time_constant(hex_x):
    tau = hex_x.motor_time_constant_s
    plant = RigidBodyPlant(hex_x, control_period_s=tau / 50.0)
    omega_h = np.sqrt(hover_speed_squared(hex_x))
    step = 50.0  # rad/s on every rotor, well inside the speed limit
    u = (omega_h + step) ** 2 - omega_h**2
    times, rise = [0.0], [0.0]
    for k in range(1, 151):
        plant.step(u, np.ones(hex_x.motor_count))
        times.append(k * tau / 50.0)
        rise.append((plant.rotor_speeds_rad_s[0] - omega_h[0]) / step)
    t63 = np.interp(1.0 - math.exp(-1.0), rise, times)  # rise is monotonic
    assert_allclose(t63, tau, rtol=0.02, atol=0.0)  # the specification: within +-2 % of tau
    # The whole response is the first-order step response (the lag is solved in closed form).
    assert_allclose(rise, 1.0 - np.exp(-np.array(times) / tau), rtol=0.0, atol=1e-9)


def test_rotor_speeds_stay_within_limits_under_extreme_commands(hex_x):
    plant = RigidBodyPlant(hex_x, control_period_s=0.004)
    rng = np.random.default_rng(7)
    omega_max = hex_x.max_rotor_speed_rad_s
    extremes = np.array([np.inf, -np.inf, np.nan])
    for k in range(3000):
        u = rng.choice([-1.0, 1.0], hex_x.motor_count) * 10.0 ** rng.uniform(0.0, 9.0, hex_x.motor_count)
        if k % 10 == 0:
            u[rng.integers(hex_x.motor_count)] = extremes[k % 3]
        plant.step(u, rng.uniform(0.0, 1.0, hex_x.motor_count))
        speeds = plant.rotor_speeds_rad_s
        assert np.all(speeds >= 0.0) and np.all(speeds <= omega_max), (k, speeds)
    assert np.all(np.isfinite(plant.true_rates_rad_s))


def test_hover_trim_holds_rates_at_zero_and_thrust_at_weight(hex_x):
    plant = RigidBodyPlant(hex_x, control_period_s=0.004)
    zero, ones = np.zeros(hex_x.motor_count), np.ones(hex_x.motor_count)
    for _ in range(2500):  # 10 s
        plant.step(zero, ones)
    # The residual trim moment M w_h^2 is rounding-level (3e-16 N m): rates drift by ~6e-14 rad/s.
    assert_allclose(plant.true_rates_rad_s, 0.0, rtol=0.0, atol=1e-12)
    assert_allclose(plant.rotor_speeds_rad_s, np.sqrt(hover_speed_squared(hex_x)), rtol=1e-15, atol=0.0)
    assert_allclose(plant.thrust_N, hex_x.mass_kg * GRAVITY_M_S2, rtol=1e-9, atol=0.0)  # the specification


def test_small_signal_response_matches_the_linear_model(hex_x):
    # Motors 10^4 times faster than the period (and 100 times faster than an RK4 substep): the lag
    # costs tau/T = 1e-4 of the impulse, and the substep sampling must not add to that.
    frame = dataclasses.replace(hex_x, motor_time_constant_s=1e-5)
    period = 0.1
    plant = RigidBodyPlant(frame, control_period_s=period)
    u = np.array([300.0, -200.0, 100.0, -250.0, 150.0, 50.0])  # (rad/s)^2, ~0.1 % of trim
    plant.step(u, np.ones(frame.motor_count))
    _, B = plant_matrices(frame.inertia_kg_m2, period)
    expected = B @ effectiveness_matrix(frame) @ u
    assert np.all(np.abs(expected) > 1e-4)  # every axis is excited
    # Budget: motor lag 1e-4 relative, gyroscopic coupling (second order in |w| ~ 2e-3 rad/s) below
    # that; measured 1.4e-4, the specification asks for 1e-3.
    assert_allclose(plant.true_rates_rad_s, expected, rtol=1e-3, atol=0.0)


def reference_derivative(frame, cmd: np.ndarray, lam: np.ndarray):
    """The model's ODE written out directly on the full state (w, q, omega), for solve_ivp."""
    inertia = frame.inertia_kg_m2
    M = effectiveness_matrix(frame)

    def f(_t: float, y: np.ndarray) -> np.ndarray:
        w, q, omega = y[:3], y[3:7], y[7:]
        moment = M @ (lam * omega**2)
        w_dot = np.linalg.solve(inertia, moment - np.cross(w, inertia @ w))
        x, yy, z = w
        # q (x) [0, w] as a matrix product: q' = 0.5 Omega(w) q.
        omega_matrix = np.array([[0.0, -x, -yy, -z], [x, 0.0, z, -yy], [yy, -z, 0.0, x], [z, yy, -x, 0.0]])
        q_dot = 0.5 * omega_matrix @ q
        return np.concatenate([w_dot, q_dot, (cmd - omega) / frame.motor_time_constant_s])

    return f


def with_products_of_inertia(frame):
    """``frame`` with its inertia tensor turned 0.3 rad about (1, 2, 3): no zero entry left."""
    axis = np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)
    cross = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    turn = np.eye(3) + math.sin(0.3) * cross + (1.0 - math.cos(0.3)) * cross @ cross  # Rodrigues
    inertia = turn @ frame.inertia_kg_m2 @ turn.T
    return dataclasses.replace(frame, inertia_kg_m2=0.5 * (inertia + inertia.T))


@pytest.mark.parametrize("products_of_inertia", [False, True], ids=["diagonal", "full-tensor"])
def test_matches_a_tight_tolerance_integration_of_the_full_model(hex_x, products_of_inertia):
    frame = with_products_of_inertia(hex_x) if products_of_inertia else hex_x
    period = 0.02
    plant = RigidBodyPlant(frame, control_period_s=period, initial_rates_rad_s=[0.5, -0.3, 0.8])
    # Each tensor takes its own integrator (see RigidBodyPlant._integrate_diagonal).
    assert plant._diagonal_inertia is not products_of_inertia
    y = np.concatenate([plant.true_rates_rad_s, plant.attitude_quaternion, plant.rotor_speeds_rad_s])
    rng = np.random.default_rng(2)
    hover = hover_speed_squared(frame)
    for _ in range(50):  # 1 s of random commands, with faults, through the motor lag
        u = rng.uniform(-0.5, 0.5, frame.motor_count) * hover
        lam = rng.choice([0.0, 0.5, 1.0], frame.motor_count)
        plant.step(u, lam)
        cmd = np.sqrt(hover + u)
        y = solve_ivp(reference_derivative(frame, cmd, lam), (0.0, period), y,
                      method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    # Fourth order at 1 kHz against a 1e-12 reference: measured ~7e-12 (rad/s) and ~3e-12 over 1 s
    # of rates near 1 rad/s (halving h divides it by ~15); 1e-9 leaves margin for other platforms.
    assert_allclose(plant.true_rates_rad_s, y[:3], rtol=0.0, atol=1e-9)
    assert_allclose(plant.attitude_quaternion, y[3:7] / np.linalg.norm(y[3:7]), rtol=0.0, atol=1e-9)
    assert_allclose(plant.rotor_speeds_rad_s, y[7:], rtol=1e-10, atol=0.0)  # closed-form lag: exact
    assert_allclose(plant.thrust_N, np.sum(lam * thrust_vector(frame) * y[7:] ** 2), rtol=1e-10, atol=0.0)


def test_gyro_noise_and_bias_have_the_configured_statistics(hex_x):
    noise, bias = 0.01, np.array([0.02, -0.01, 0.005])
    plant = RigidBodyPlant(hex_x, control_period_s=0.004, gyro_noise_rad_s=noise, gyro_bias_rad_s=bias, seed=3)
    zero, ones = np.zeros(hex_x.motor_count), np.ones(hex_x.motor_count)
    n = 2000
    errors = np.empty((n, 3))
    for k in range(n):
        plant.step(zero, ones)
        errors[k] = plant.rates_rad_s - plant.true_rates_rad_s
        assert_array_equal(plant.rates_rad_s, plant.rates_rad_s)  # one sample per step, not per read
    # Mean: standard error noise / sqrt(n) = 2.2e-4; allow 5 of them.
    assert_allclose(errors.mean(axis=0), bias, rtol=0.0, atol=5.0 * noise / math.sqrt(n))
    # Sample std: relative standard error 1 / sqrt(2 (n - 1)) = 1.6 %; allow 5 of them.
    assert_allclose(errors.std(axis=0, ddof=1), noise, rtol=5.0 / math.sqrt(2.0 * (n - 1)), atol=0.0)


def test_same_seed_gives_identical_sequences(hex_x):
    def run(seed: int) -> np.ndarray:
        plant = RigidBodyPlant(hex_x, control_period_s=0.004, gyro_noise_rad_s=0.01, seed=seed,
                               initial_rates_rad_s=[0.1, 0.2, -0.3])
        commands = np.random.default_rng(11)
        out = []
        for _ in range(200):
            plant.step(commands.normal(0.0, 5e3, hex_x.motor_count), np.ones(hex_x.motor_count))
            out.append(np.concatenate([plant.rates_rad_s, plant.attitude_quaternion, plant.rotor_speeds_rad_s]))
        return np.array(out)

    assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_make_plant_builds_it_from_a_scenario():
    base = load_scenario("paper")
    settings = SimulationSettings(physics_rate_hz=500.0, gyro_noise_rad_s=0.0,
                                  gyro_bias_rad_s=np.array([0.1, 0.2, 0.3]), seed=1)
    scenario = dataclasses.replace(base, model="rigid_body", simulation=settings)
    plant = make_plant(scenario)
    assert isinstance(plant, RigidBodyPlant)
    assert plant.substeps == round(scenario.period_s * 500.0)
    assert_allclose(plant.rates_rad_s, [0.1, 0.2, 0.3], rtol=0.0, atol=0.0)  # at rest: the bias alone


def test_bad_inputs_are_rejected(hex_x):
    with pytest.raises(ValueError, match="control_period_s"):
        RigidBodyPlant(hex_x, control_period_s=0.0)
    with pytest.raises(ValueError, match="initial_rates_rad_s"):
        RigidBodyPlant(hex_x, control_period_s=0.01, initial_rates_rad_s=[1.0, 2.0])
    plant = RigidBodyPlant(hex_x, control_period_s=0.01)
    with pytest.raises(ValueError, match=r"expected shape \(6,\)"):
        plant.step(np.zeros(4), np.ones(6))


def test_float_motor_path_equals_the_ufunc_formulation_bit_for_bit(hex_x):
    """The per-motor clamp and the closed-form rotor lag run on Python floats (for speed); they
    must give the bits of the NumPy ufunc formulation of the module docstring (fmax/fmin: NaN
    -> 0, +Inf -> omega_max^2), rotor by rotor, for every kind of command."""
    plant = RigidBodyPlant(hex_x, control_period_s=0.004)
    max_sq = plant.max_speed_squared
    decay = math.exp(-0.004 / hex_x.motor_time_constant_s)
    rng = np.random.default_rng(11)
    for k in range(300):
        u = rng.normal(0.0, 0.3 * max_sq, hex_x.motor_count)
        u[k % hex_x.motor_count] = [np.nan, np.inf, -np.inf, 2.0 * max_sq, -2.0 * max_sq, 0.0][k % 6]
        lam = rng.uniform(0.0, 1.0, hex_x.motor_count)
        omega0 = plant.rotor_speeds_rad_s
        cmd = np.sqrt(np.fmin(np.fmax(plant.hover_speed_squared + u, 0.0), max_sq))
        expected = np.minimum(np.maximum(cmd + (omega0 - cmd) * decay, 0.0), hex_x.max_rotor_speed_rad_s)
        plant.step(u, lam)
        assert plant.rotor_speeds_rad_s.tobytes() == expected.tobytes()
        # A BLAS dot product, whose summation order may depend on the operands' alignment: 1e-14.
        assert plant.thrust_N == pytest.approx(float(thrust_vector(hex_x) @ (lam * expected**2)), rel=1e-14)


def test_diagonal_inertia_integrator_gives_the_numbers_of_the_general_one(hex_x):
    """The integrator without the zero products of a diagonal tensor must give the general
    integrator's numbers (== on every state entry, which takes -0.0 for 0.0), step after step,
    through saturation, faults, lost rotors and a start from rest."""
    fast = RigidBodyPlant(hex_x, control_period_s=0.004, gyro_noise_rad_s=0.01, seed=4)
    general = RigidBodyPlant(hex_x, control_period_s=0.004, gyro_noise_rad_s=0.01, seed=4)
    general._diagonal_inertia = False
    assert fast._diagonal_inertia
    rng = np.random.default_rng(12)
    hover = hover_speed_squared(hex_x)
    for k in range(2000):
        u = np.zeros(hex_x.motor_count) if k < 20 else rng.uniform(-1.5, 1.5, hex_x.motor_count) * hover
        lam = np.ones(hex_x.motor_count) if k < 500 else rng.choice([0.0, 0.3, 1.0], hex_x.motor_count)
        fast.step(u, lam)
        general.step(u, lam)
        assert fast._w == general._w and fast._q == general._q, k
        assert fast.measured_rates == general.measured_rates and fast.euler_angles == general.euler_angles, k
    assert np.abs(fast.true_rates_rad_s).max() > 1.0  # the run left the linear range
