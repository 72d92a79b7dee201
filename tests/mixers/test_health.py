"""The health estimate of EFF_i (mixers.health): the motor lag against its integral, the estimate on a plant
whose effectiveness is known, with and without the accelerometer, a batch against its members."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.geometry import GRAVITY_M_S2, effectiveness_matrix, load_frame, thrust_vector
from mixers.health import HealthEstimator, MotorLag
from mixers.virtual_inputs import thrust_inputs

from .conftest import rate_design

RATE_HZ = 100.0


def test_motor_lag_mean_is_the_integral_of_the_lagged_square() -> None:
    tm, dt = 0.03, 0.01
    lag = MotorLag(tm)
    lag.step(np.array([400.0**2]), dt)  # starts at the first command's speed
    mean = lag.step(np.array([600.0**2]), dt)
    t = np.linspace(0.0, dt, 20001)
    speed = 600.0 + (400.0 - 600.0) * np.exp(-t / tm)
    assert_allclose(mean, np.trapezoid(speed**2, t) / dt, rtol=1e-8)
    lag.hold(dt)  # the command stays: the speed settles on towards 600
    settled = lag.step(np.array([600.0**2]), 10.0)
    assert_allclose(settled, 600.0**2, rtol=1e-3)


def flight(effectiveness: np.ndarray, *, seconds: float = 30.0, seed: int = 0, ground_s: float = 0.0,
           cg_offset_m: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rates (N + 1, 3), commanded squared speeds (N, l) and f_z (N,) of a rate loop on the one-step plant
    ``x(k+1) = x(k) + dt J^-1 (M Lambda w^2(k) + d x T(k))`` (the lagged speeds of ``MotorLag``, the thrust
    ``T = k^T Lambda w^2 = -m f_z`` along -z at the rotors' centre, which is ``-d`` from the centre of gravity):
    moments ``-J x / 0.05 s`` plus white excitation of 0.05 N m, hover thrust, allocated by the nominal
    ``M_T^+``. ``ground_s``: first that long on the ground, armed at idle (a fifth of the hover
    command, as ``MOT_SPIN_ARM`` leaves the motors turning), the accelerometer at ``-g``."""
    frame = load_frame("hex_x")
    M, k = effectiveness_matrix(frame), thrust_vector(frame)
    allocation = np.linalg.pinv(np.vstack([M, k]))
    rng = np.random.default_rng(seed)
    lag = MotorLag(frame.motor_time_constant_s)
    B = np.linalg.solve(frame.inertia_kg_m2, M) / RATE_HZ
    weight_N = frame.mass_kg * GRAVITY_M_S2
    ground = round(ground_s * RATE_HZ)
    steps = ground + round(seconds * RATE_HZ)
    x = np.zeros((steps + 1, 3))
    commands = np.tile(0.2 * allocation @ np.array([0.0, 0.0, 0.0, weight_N]), (steps, 1))
    forces = np.full(steps, -GRAVITY_M_S2)
    for step in range(ground):
        lag.step(commands[step], 1.0 / RATE_HZ)
    for step in range(ground, steps):
        moments = -frame.inertia_kg_m2 @ x[step] / 0.05 + 0.05 * rng.standard_normal(3)
        commands[step] = allocation @ np.append(moments, weight_N)
        w2 = lag.step(commands[step], 1.0 / RATE_HZ)
        thrust_N = k @ (effectiveness * w2)
        about_cg = np.cross(-np.array([*cg_offset_m, 0.0]), [0.0, 0.0, -thrust_N])
        x[step + 1] = x[step] + B @ (effectiveness * w2) + np.linalg.solve(frame.inertia_kg_m2, about_cg) / RATE_HZ
        forces[step] = -thrust_N / frame.mass_kg
    return x, commands, forces


def health_inputs():
    frame = load_frame("hex_x")
    weight_N = frame.mass_kg * GRAVITY_M_S2
    return thrust_inputs(rate_design(frame, RATE_HZ), frame, thrust_N=weight_N, thrust_star_N=2.0 * weight_N)


def estimate(effectiveness: np.ndarray, *, accelerometer: bool = True, **kwargs) -> np.ndarray:
    x, commands, forces = flight(effectiveness, **kwargs)
    health = HealthEstimator(health_inputs(), load_frame("hex_x"), RATE_HZ)
    for step in range(len(commands)):
        health.step(x[step], x[step + 1], commands[step], forces[step] if accelerometer else None)
    return health.estimate()


@pytest.mark.parametrize("motor", [1, 4])
def test_reads_the_weak_motor_of_a_known_plant(motor: int) -> None:
    truth = np.ones(6)
    truth[motor - 1] = 0.7
    found = estimate(truth)
    assert int(np.argmin(found)) == motor - 1
    # Exact data, the thrust balance exact: the fit is exact to rounding (the theta_hat learner read this
    # plant 0.028 high on the weak motor and 0.035 low on a neighbour).
    assert_allclose(found, truth, rtol=0, atol=1e-9)


@pytest.mark.parametrize("motor", [None, 2])
def test_a_centre_of_gravity_off_the_rotors_centre_is_not_read_as_motors(motor: int | None) -> None:
    """1 cm forward and 4 mm right: the trim moment of the thrust about it is the fit's c, not lambda (without c
    the healthy vehicle read 0.822-1.127 here, and with motor 2 at 0.7: 0.641, motor 1 at 0.894)."""
    truth = np.ones(6)
    if motor is not None:
        truth[motor - 1] = 0.7
    assert_allclose(estimate(truth, cg_offset_m=(0.01, 0.004)), truth, rtol=0, atol=1e-9)


def test_on_the_ground_nothing_is_fitted() -> None:
    """Armed at idle, the accelerometer at -g: no lambda explains that balance; 5 s of it before the flight
    (inside the fit's window) must not move the estimate."""
    truth = np.ones(6)
    truth[1] = 0.7
    x, commands, forces = flight(truth, seconds=8.0, ground_s=5.0)
    health = HealthEstimator(health_inputs(), load_frame("hex_x"), RATE_HZ)
    ground = round(5.0 * RATE_HZ)
    for step in range(ground):
        health.step(x[step], x[step + 1], commands[step], forces[step])
    assert_allclose(health.estimate(), np.ones(6), rtol=0, atol=1e-12)  # nothing fitted yet: nominal
    for step in range(ground, len(commands)):
        health.step(x[step], x[step + 1], commands[step], forces[step])
    # Measured 1e-15; without the guard the ground's rows read 1.39, 1.00, 1.00, 0.09, 1.50, 1.00 (motor 2 missed).
    assert_allclose(health.estimate(), truth, rtol=0, atol=1e-9)


def test_without_an_accelerometer_the_moment_equations_name_it() -> None:
    """No thrust measured (ATTITUDE telemetry, px4-dds): the learnt thrust column's moment equations alone."""
    truth = np.ones(6)
    truth[3] = 0.7
    found = estimate(truth, accelerometer=False)
    assert int(np.argmin(found)) == 3
    # Measured 0.028 high on the weak motor, 0.035 low on its neighbours: the learner's v = G^+ w^2 drops the
    # part of the nominal allocator's w^2 outside the range of its own G (mixers/health.py).
    assert np.max(np.abs(found - truth)) < 0.05


def test_healthy_reads_healthy_and_starts_at_one() -> None:
    frame = load_frame("hex_x")
    assert_allclose(HealthEstimator(health_inputs(), frame, RATE_HZ).estimate(), np.ones(6), atol=1e-9)
    assert_allclose(estimate(np.ones(6)), np.ones(6), rtol=0, atol=1e-9)


def test_a_batch_is_its_members() -> None:
    frame = load_frame("hex_x")
    truths = np.ones((2, 6))
    truths[0, 1], truths[1, 4] = 0.7, 0.8
    flights = [flight(truth, seconds=8.0, seed=1) for truth in truths]
    singles = [estimate(truth, seconds=8.0, seed=1) for truth in truths]
    batch = HealthEstimator([health_inputs(), health_inputs()], frame, RATE_HZ)
    for step in range(len(flights[0][1])):
        batch.step(np.array([f[0][step] for f in flights]), np.array([f[0][step + 1] for f in flights]),
                   np.array([f[1][step] for f in flights]), np.array([f[2][step] for f in flights]))
    assert_allclose(batch.estimate(), singles, rtol=0, atol=1e-9)
    assert [int(np.argmin(row)) for row in batch.estimate()] == [1, 4]
