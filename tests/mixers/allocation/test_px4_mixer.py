"""PX4's allocation (mixers.allocation.px4_mixer): effectiveness, normalisation, sequential desaturation.

Tolerances of 1e-12 to 1e-15 allow rounding only (measured at most 1.7e-15 relative; B M_n = diag(1/s) to
8e-14 of its largest entry, 36 N).
"""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.actuation import MotorCommandMap
from mixers.allocation.px4_mixer import Px4Allocator, px4_effectiveness, px4_mix, sequential_desaturation
from mixers.errors import DesignError
from mixers.geometry import frame_from_mapping, hover_speed_squared
from mixers.virtual_inputs import moment_inputs, thrust_inputs

from ..conftest import EXAMPLE_HEXA, rate_design


def test_torque_units_of_the_example_hexa_are_438_and_195_mNm(example_hexa):
    # docs/reference.md section 8 (the baselines survey, 1.4): sqrt(6) L T_max = 4.38 N m (roll, pitch),
    # 6 KM T_max = 1.95 N m (yaw), to their 3 digits
    units = px4_mix(example_hexa).torque_units_Nm
    assert_allclose(units, [4.38, 4.38, 1.95], rtol=0, atol=0.005)
    # and exactly the closed forms (rounding only: measured 4e-16 relative)
    assert_allclose(units, [math.sqrt(6) * 0.275 * 6.5] * 2 + [6 * 0.05 * 6.5], rtol=1e-14)
    # stock gains in N m: Kp = 0.15 * 4.38 = 0.657 N m s/rad, I-limit 0.3 * 4.38 = 1.31 N m (the same section)
    assert 0.15 * units[0] == pytest.approx(0.657, abs=5e-4) and 0.3 * units[0] == pytest.approx(1.31, abs=5e-3)


def test_effectiveness_columns_entry_by_entry(example_hexa):
    B = px4_effectiveness(example_hexa)
    # rotor 1 at azimuth 90 deg (x = 0, y = L), cw: roll -y CT, pitch x CT, yaw -KM CT, thrust z -CT
    assert_allclose(B[:, 0], [-0.275 * 6.5, 0.0, -0.05 * 6.5, 0.0, 0.0, -6.5], rtol=1e-14, atol=1e-15)
    # rotor 5 at 30 deg, ccw: y = L/2, x = L sqrt(3)/2
    assert_allclose(B[:, 4], [-0.1375 * 6.5, 0.275 * math.sqrt(3) / 2 * 6.5, 0.05 * 6.5, 0.0, 0.0, -6.5],
                    rtol=1e-14)


def test_weak_rows_are_zeroed():
    # yaw entries CT KM = 0.04 <= 0.05 N m: PX4 drops the yaw row, and the normalisation has no yaw scale
    weak = dict(EXAMPLE_HEXA, drag_coefficient=0.04 / 6.5 * 6.5e-6)
    frame = frame_from_mapping(weak)
    assert np.all(px4_effectiveness(frame)[2] == 0.0)
    with pytest.raises(DesignError, match=r"PX4's allocator drops the yaw row\(s\): every entry is within 0.05"):
        px4_mix(frame)


def test_normalised_mix_columns(example_hexa):
    mix = px4_mix(example_hexa)
    # thrust column: -1 per motor (scale = mean |M[:, 5]| = 1 / (6 CT)); thrust x, y unused
    assert_allclose(mix.mix[:, 5], -1.0, rtol=1e-14)
    assert np.all(mix.mix[:, 3:5] == 0.0)
    assert mix.thrust_unit_N == pytest.approx(6 * 6.5, rel=1e-14)
    # B M_n = diag(1 / s) on the controlled rows: one normalised unit is 1 / s N m (N)
    assert_allclose((mix.effectiveness @ mix.mix)[[0, 1, 2, 5]][:, [0, 1, 2, 5]],
                    np.diag(1.0 / mix.scale[[0, 1, 2, 5]]), atol=1e-12)


# A 4-motor mix (columns roll, pitch, yaw, -, -, thrust z) to desaturate by hand.
HAND_MIX = np.zeros((4, 6))
HAND_MIX[:, 0] = [-0.5, 0.5, 0.5, -0.5]
HAND_MIX[:, 1] = [0.5, -0.5, 0.5, -0.5]
HAND_MIX[:, 2] = [0.5, 0.5, -0.5, -0.5]
HAND_MIX[:, 5] = -1.0
LOW, HIGH = np.zeros(4), np.ones(4)


def desaturated(roll=0.0, pitch=0.0, yaw=0.0, thrust=0.0):
    c = np.array([roll, pitch, yaw, 0.0, 0.0, -thrust])
    return sequential_desaturation(HAND_MIX, c, LOW, HIGH, np.empty(4))


def test_roll_beyond_the_range_is_scaled_back_and_thrust_kept():
    # u = 0.5 + 1.2 [-.5 .5 .5 -.5] = [-0.1 1.1 1.1 -0.1]. Thrust pass (increase only): k = -0.1 (low motors),
    # +0.1 (high): gain 0. Roll pass: every motor k = -0.2, gain -0.2: u = [0 1 1 0]; the second gain is 0.
    assert_allclose(desaturated(roll=1.2, thrust=0.5), [0.0, 1.0, 1.0, 0.0], atol=1e-15)


def test_yaw_uses_the_15_percent_margin_then_thrust_is_reduced():
    # u = 0.6 + 1.0 [.5 .5 -.5 -.5] = [1.1 1.1 0.1 0.1]: within max' = 1.15, the yaw pass keeps it; the last
    # thrust pass (k = (1 - 1.1) / -1 = 0.1) lowers thrust by 0.1: [1 1 0 0], all the yaw and thrust 0.5.
    assert_allclose(desaturated(yaw=1.0, thrust=0.6), [1.0, 1.0, 0.0, 0.0], atol=1e-15)


def test_yaw_beyond_the_margin_is_cut_then_clipped():
    # u = 0.6 + 1.4 [.5 .5 -.5 -.5] = [1.3 1.3 -0.1 -0.1]. Yaw pass against [0, 1.15]: k = -0.3 (high), -0.2 (low),
    # gain -0.3: [1.15 1.15 0.05 0.05]. Thrust pass: gain 0.15: [1 1 -0.1 -0.1]; its half-gain (-0.1 / 2) raises
    # thrust by 0.05: [1.05 1.05 -0.05 -0.05]; the final clip gives [1 1 0 0].
    u = np.array([0.6] * 4) + 1.4 * HAND_MIX[:, 2]
    assert_allclose(u, [1.3, 1.3, -0.1, -0.1], atol=1e-15)
    assert_allclose(desaturated(yaw=1.4, thrust=0.6), [1.0, 1.0, 0.0, 0.0], atol=1e-15)


def test_unsaturated_mix_is_the_plain_product():
    c = np.array([0.1, -0.05, 0.2, 0.0, 0.0, -0.5])
    assert_allclose(sequential_desaturation(HAND_MIX, c, LOW, HIGH, np.empty(4)), HAND_MIX @ c, atol=1e-15)


@pytest.mark.parametrize("axes", ["moments", "moments_and_thrust"])
def test_allocator_gives_the_moment_and_reports_nothing_unallocated(hex_x, axes):
    design = rate_design(hex_x)
    inputs = moment_inputs(design) if axes == "moments" else thrust_inputs(design, hex_x)
    limits = MotorCommandMap.for_frame(hex_x).limits(inputs.speeds)
    allocator = Px4Allocator(inputs, hex_x, u_min=limits[0], u_max=limits[1])
    tau = np.array([0.1, -0.2, 0.02])
    v = inputs.moment_scale * tau
    if axes == "moments_and_thrust":
        v = np.append(v, inputs.thrust_scale_per_N * inputs.thrust_N)
    u = allocator.allocate(v, np.empty(6))
    assert np.all(allocator.unallocated == 0.0)
    absolute = u if axes == "moments_and_thrust" else u + hover_speed_squared(hex_x)
    moment = px4_effectiveness(hex_x)[:3] @ (absolute / hex_x.max_rotor_speed_rad_s**2)
    # the 1e-3 zeroing of M_n moves nothing here: the moment is tau to rounding (measured 1.2e-15 N m)
    assert_allclose(moment, tau, atol=1e-12)
    assert (px4_effectiveness(hex_x)[5] @ (absolute / hex_x.max_rotor_speed_rad_s**2)) == pytest.approx(
        -1.5 * 9.80665, rel=1e-12)


def test_saturated_demand_keeps_limits_and_reports_the_shortfall_with_its_sign(hex_x):
    design = rate_design(hex_x)
    inputs = thrust_inputs(design, hex_x)
    limits = MotorCommandMap.for_frame(hex_x).limits(inputs.speeds)
    allocator = Px4Allocator(inputs, hex_x, u_min=limits[0], u_max=limits[1])
    tau = np.array([3.0, 0.0, -0.3])  # roll near its full 3.16 N m unit at hover thrust: cannot be given
    v = np.append(inputs.moment_scale * tau, inputs.thrust_scale_per_N * inputs.thrust_N)
    u = allocator.allocate(v, np.empty(6))
    assert np.all(u >= limits[0]) and np.all(u <= limits[1])
    c = u / hex_x.max_rotor_speed_rad_s**2
    given = px4_effectiveness(hex_x)[:3] @ c
    shortfall = allocator.unallocated / inputs.moment_scale
    assert_allclose(shortfall, tau - given, rtol=1e-12, atol=1e-15)  # c - (B u) o s, back in N m
    assert shortfall[0] > 0.5 and shortfall[2] < 0.0  # positive roll and negative yaw saturation
