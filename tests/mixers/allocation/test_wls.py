"""Paparazzi's WLS allocation (mixers.allocation.wls): the bounded least-squares optimum, priorities, LMS."""

import numpy as np
import pytest
import scipy.optimize
from numpy.testing import assert_allclose

from mixers.actuation import MotorCommandMap
from mixers.allocation.wls import WLS_GAMMA, WLS_PRIORITIES, LmsSettings, WlsAllocator, paparazzi_lms_rates, wls_alloc
from mixers.geometry import GRAVITY_M_S2, effectiveness_matrix
from mixers.virtual_inputs import thrust_inputs

from ..conftest import rate_design


def reference_solution(G, v, lo, hi, priorities, gamma, u_p):
    A = np.vstack([gamma * priorities[:, None] * G, np.eye(G.shape[1])])
    b = np.concatenate([gamma * priorities * v, u_p])
    return scipy.optimize.lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-15).x


def test_active_set_finds_the_bounded_least_squares_optimum_on_random_problems():
    rng = np.random.default_rng(11)
    saturated = 0
    for _ in range(200):
        G = rng.normal(size=(4, 6))
        v = rng.normal(scale=3.0, size=4)
        lo = rng.uniform(-1.0, 0.0, 6)
        hi = lo + rng.uniform(0.2, 2.0, 6)
        priorities, gamma, u_p = rng.uniform(1.0, 100.0, 4), rng.uniform(1.0, 10.0), rng.uniform(lo, hi)
        solution = wls_alloc(G, v, lo, hi, priorities=priorities, gamma=gamma, u_preferred=u_p, max_iterations=100)
        assert solution.converged
        expected = reference_solution(G, v, lo, hi, priorities, gamma, u_p)
        assert_allclose(solution.u, expected, rtol=0, atol=1e-9)  # measured 2.3e-15 at most
        saturated += bool(solution.active.any())
    assert saturated > 150  # bounds are active in these problems (measured: all 200)


def vehicle_allocator(frame, **kwargs):
    design = rate_design(frame)
    inputs = thrust_inputs(design, frame)
    limits = MotorCommandMap.for_frame(frame).limits(inputs.speeds)
    return WlsAllocator(inputs, frame, u_min=limits[0], u_max=limits[1], dt_s=design.period_s, **kwargs), inputs


def demand(inputs, tau, thrust_N):
    return np.append(inputs.moment_scale * tau, inputs.thrust_scale_per_N * thrust_N)


def test_paparazzis_weights_on_hex_x_give_the_optimum(hex_x):
    """With gamma W_v up to 1e7 the problem is badly scaled: check the optimality conditions, and that scipy's
    solvers find no lower cost (its bvls stops at a cost 0.5 higher out of 7e8, its trf 1.3e-6 higher)."""
    allocator, _ = vehicle_allocator(hex_x)
    G = allocator.effectiveness
    v = np.array([30.0, -10.0, 4.0, GRAVITY_M_S2])  # rad/s^2, m/s^2: roll beyond authority at hover thrust
    solution = wls_alloc(G, v, np.zeros(6), np.ones(6), max_iterations=100)
    assert solution.converged and solution.active.tolist() == [0, -1, 0, 0, 1, 0]
    weights = WLS_GAMMA * np.array(WLS_PRIORITIES)
    A = np.vstack([weights[:, None] * G, np.eye(6)])
    b = np.concatenate([weights * v, np.zeros(6)])
    gradient = A.T @ (A @ solution.u - b)
    scale = np.abs(A).max() * np.abs(b).max()
    free = solution.active == 0
    assert np.all(np.abs(gradient[free]) < 1e-12 * scale)  # measured 2e-16
    assert np.all(solution.active[~free] * gradient[~free] <= 1e-12 * scale)  # pushing against its bound (-7e-9)
    cost = float(np.sum((A @ solution.u - b) ** 2))
    for method in ("bvls", "trf"):
        other = scipy.optimize.lsq_linear(A, b, bounds=(np.zeros(6), np.ones(6)), method=method, tol=1e-15).x
        assert cost <= float(np.sum((A @ other - b) ** 2)) * (1 + 1e-15)


def test_unsaturated_demand_is_met_and_nothing_reported(hex_x):
    allocator, inputs = vehicle_allocator(hex_x)
    tau = np.array([0.1, -0.05, 0.01])
    u = allocator.allocate(demand(inputs, tau, 1.5 * GRAVITY_M_S2), np.empty(6))
    assert np.all(allocator.unallocated == 0.0) and not allocator.solution.active.any()
    given = effectiveness_matrix(hex_x) @ u
    # the regulariser ||c|| leaves (1 + (gamma W_v g)^2)^-1 of a demand: 1.7e-9 in yaw on hex_x (measured 1.7e-9)
    assert_allclose(given, tau, rtol=1e-8, atol=1e-12)


def test_roll_and_pitch_are_kept_over_thrust_over_yaw_under_saturation(hex_x):
    allocator, inputs = vehicle_allocator(hex_x)
    tau = np.array([1.2, 0.8, 0.4])  # all three at once exceed what hex_x can give at hover thrust
    u = allocator.allocate(demand(inputs, tau, 1.5 * GRAVITY_M_S2), np.empty(6))
    assert allocator.solution.active.any()
    assert np.all(u >= 0.0) and np.all(u <= hex_x.max_rotor_speed_rad_s**2)
    missing = np.abs(allocator.unallocated / inputs.moment_scale) / np.abs(tau)
    thrust_missing = abs(hex_x.rotors[0].thrust_coefficient * u.sum() - 1.5 * GRAVITY_M_S2) / (1.5 * GRAVITY_M_S2)
    # measured: roll 4.6e-9, pitch 4e-16 of the demand missing, thrust 9e-15, yaw 0.73
    assert missing[0] < 1e-6 and missing[1] < 1e-6
    assert thrust_missing < 1e-2 < missing[2]


def fly_lms(allocator, inputs, true_G, steps, seed):
    """Random demands; the increments a vehicle with effectiveness ``true_G`` would produce are fed back
    (the allocator's actuator model is the truth here: x(k+1) - x(k) = dt G_true a(k+1))."""
    dt, rng = 1.0 / 400.0, np.random.default_rng(seed)
    u, actuator, v_prev = np.empty(6), None, None
    increments = []
    for _ in range(steps):
        v = demand(inputs, rng.normal(scale=[0.3, 0.3, 0.03]), 1.5 * GRAVITY_M_S2 * rng.uniform(0.8, 1.2))
        if actuator is not None:
            allocator.adapt(dt * true_G @ actuator - inputs.B @ v_prev[:3], v_prev, 1.0)
        allocator.allocate(v, u)
        increments.append(allocator._actuator_rate.copy())
        actuator, v_prev = allocator._actuator.copy(), v
    return np.array(increments)


def test_lms_learns_the_response_of_a_weak_motor(hex_x):
    """Motor 1 at 70 %. The commands of an allocation without active bounds span 4 of the 6 actuator
    directions, so the LMS can learn G only along them (Paparazzi's too): the prediction error of the
    angular-acceleration increments is what must vanish."""
    allocator, inputs = vehicle_allocator(hex_x, lms=LmsSettings(mu=20.0 * paparazzi_lms_rates()))
    nominal = allocator.effectiveness[:3]
    true_G = nominal * np.array([0.7, 1, 1, 1, 1, 1])
    increments = fly_lms(allocator, inputs, true_G, 6000, seed=4)[-2000:]
    before = np.linalg.norm((nominal - true_G) @ increments.T)
    after = np.linalg.norm((allocator.effectiveness[:3] - true_G) @ increments.T)
    assert after < 0.02 * before  # measured 0.011
    assert np.all(np.abs(allocator.effectiveness[:3, 1:] - nominal[:, 1:]) <= np.abs(nominal[:, 1:]))


def test_lms_estimate_stays_within_the_allowed_factor(hex_x):
    allocator, inputs = vehicle_allocator(hex_x, lms=LmsSettings(mu=20.0 * paparazzi_lms_rates()))
    nominal = allocator.effectiveness[:3]
    fly_lms(allocator, inputs, nominal * np.array([0.2, 1, 1, 1, 1, 1]), 4000, seed=6)  # 80 % lost
    ratio = allocator.effectiveness[:3][nominal != 0] / nominal[nominal != 0]
    assert np.all((ratio >= 0.5) & (ratio <= 2.0))  # INDI_ALLOWED_G_FACTOR 2 (measured 0.501 to 1.14)
    stiff, stiff_inputs = vehicle_allocator(hex_x, lms=LmsSettings(allowed_g_factor=1.0))
    fly_lms(stiff, stiff_inputs, nominal * np.array([0.2, 1, 1, 1, 1, 1]), 200, seed=6)
    assert np.array_equal(stiff.effectiveness[:3], nominal)  # a factor of 1 holds G at its nominal value
    allocator.reset()
    assert np.array_equal(allocator.effectiveness[:3], nominal)


def test_lms_rates_are_paparazzis_in_normalised_commands():
    # mu1 {1e-5, 1e-5, 3e-6} x 0.001 (input scale) x 9600^2 / 1000 (pprz units, G scaling)
    assert_allclose(paparazzi_lms_rates(), [9.216e-4, 9.216e-4, 2.7648e-4], rtol=1e-12)
    with pytest.raises(ValueError, match="allowed_g_factor"):
        LmsSettings(allowed_g_factor=0.5)
