"""PX4's attitude controller (mixers.attitude) and the translational plant (mixers.plants.translation)
against hand-derived cases."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.attitude import (
    AttitudeController,
    px4_attitude_gains,
    quaternion_multiply,
    rotation_between,
    thrust_axis,
)
from mixers.errors import DesignError
from mixers.geometry import GRAVITY_M_S2
from mixers.plants.translation import Translation


def about(axis, angle_rad):
    axis = np.asarray(axis, dtype=float)
    return np.r_[math.cos(angle_rad / 2), math.sin(angle_rad / 2) * axis / np.linalg.norm(axis)]


def test_small_roll_error_gives_p_times_the_angle():
    # A 0.1 rad roll error, level target: eq = 2 sin(0.05) on x, times MC_ROLL_P = 4 (PX4 default).
    controller = AttitudeController(px4_attitude_gains())
    rates = controller.rate_setpoint(about([1, 0, 0], 0.1), np.array([1.0, 0, 0, 0]))
    assert_allclose(rates, [-4.0 * 2 * math.sin(0.05), 0.0, 0.0], atol=1e-12)


def test_yaw_is_weighted_and_its_gain_compensated():
    # Pure yaw error 0.2 rad: q_red = identity, the delta yaw is scaled by w = 0.4 and the gain by 1/w
    # (setProportionalGain): 2 sin(0.4 * 0.1) * 2.8 / 0.4.
    controller = AttitudeController(px4_attitude_gains())
    rates = controller.rate_setpoint(np.array([1.0, 0, 0, 0]), about([0, 0, 1], 0.2))
    assert_allclose(rates, [0.0, 0.0, 2 * math.sin(0.4 * 0.1) * 2.8 / 0.4], atol=1e-12)


def test_rates_are_limited_and_feed_forward_adds_yaw_rate():
    controller = AttitudeController(px4_attitude_gains({"MC_ROLLRATE_MAX": 10.0}))
    rates = controller.rate_setpoint(about([1, 0, 0], 1.0), np.array([1.0, 0, 0, 0]), yaw_rate_rad_s=0.5)
    assert rates[0] == pytest.approx(-math.radians(10.0))
    # Feed-forward: R(q)^T e_D for a roll of 1 rad is (0, sin 1, cos 1).
    assert rates[1:] == pytest.approx([0.5 * math.sin(1.0), 0.5 * math.cos(1.0)])


def test_shortest_rotation_and_thrust_axis_by_hand():
    q = rotation_between(np.array([0.0, 0, 1]), np.array([1.0, 0, 0]))
    assert_allclose(q, about([0, 1, 0], math.pi / 2), atol=1e-15)  # z -> x: +90 deg about y
    assert_allclose(thrust_axis(about([1, 0, 0], 0.3)), [0.0, -math.sin(0.3), math.cos(0.3)], atol=1e-15)
    flipped = rotation_between(np.array([0.0, 0, 1]), np.array([0.0, 0, -1]))
    assert abs(flipped[0]) < 1e-12 and np.linalg.norm(flipped) == pytest.approx(1.0)
    composed = quaternion_multiply(about([0, 0, 1], 0.3), about([0, 0, 1], 0.2))
    assert_allclose(composed, about([0, 0, 1], 0.5), atol=1e-15)


def test_bad_parameters_are_refused():
    with pytest.raises(DesignError, match="MC_ROLLP: unknown"):
        px4_attitude_gains({"MC_ROLLP": 1.0})
    with pytest.raises(DesignError, match=r"MC_YAW_WEIGHT: 1\.5 is out of range"):
        px4_attitude_gains({"MC_YAW_WEIGHT": 1.5})


def test_hover_thrust_holds_and_free_fall_is_exact():
    hover = Translation(1.5, position_m=np.array([0.0, 0.0, -10.0]), ground_z_m=None)
    for _ in range(400):
        hover.step(0.0025, 1.5 * GRAVITY_M_S2, np.array([0.0, 0.0, 1.0]))
    assert_allclose(hover.position_m, [0.0, 0.0, -10.0], atol=1e-12)
    falling = Translation(1.5, position_m=np.array([0.0, 0.0, -10.0]), ground_z_m=None)
    for _ in range(100):
        falling.step(0.01, 0.0, np.array([0.0, 0.0, 1.0]))
    # 1 s of free fall: z = -10 + g / 2, v = g (the step is exact for constant force).
    assert_allclose(falling.position_m[2], -10.0 + 0.5 * GRAVITY_M_S2, rtol=1e-12)
    assert_allclose(falling.velocity_m_s[2], GRAVITY_M_S2, rtol=1e-12)


def test_drag_gives_the_terminal_velocity_and_the_ground_stops_the_fall():
    body = Translation(2.0, drag_N_per_m_s=4.0, position_m=np.array([0.0, 0.0, -1000.0]), ground_z_m=0.0)
    for _ in range(2000):
        body.step(0.01, 0.0, np.array([0.0, 0.0, 1.0]))
    assert body.velocity_m_s[2] == pytest.approx(2.0 * GRAVITY_M_S2 / 4.0, rel=1e-6)  # m g / c
    resting = Translation(1.0, position_m=np.array([0.0, 0.0, -0.01]))
    for _ in range(100):
        resting.step(0.01, 0.0, np.array([0.0, 0.0, 1.0]))
    assert resting.on_ground and resting.position_m[2] == 0.0 and resting.velocity_m_s[2] == 0.0
    tilted = Translation(1.0, ground_z_m=None)
    tilted.step(1.0, GRAVITY_M_S2 / math.cos(0.1), thrust_axis(about([1, 0, 0], 0.1)))
    # A roll of 0.1 rad at the thrust that holds height: sideways acceleration g tan(0.1) towards +y.
    assert tilted.velocity_m_s[1] == pytest.approx(GRAVITY_M_S2 * math.tan(0.1), rel=1e-12)
    assert tilted.velocity_m_s[2] == pytest.approx(0.0, abs=1e-12)
