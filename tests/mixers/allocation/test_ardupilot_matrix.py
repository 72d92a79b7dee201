"""ArduPilot's matrix mixer behind the controller's virtual input (mixers.allocation.ardupilot_matrix).

Tolerances of 1e-12 to 1e-15 allow rounding only (measured at most 1.9e-15 relative).
"""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.allocation.ardupilot_matrix import ArduPilotMatrixAllocator, ardupilot_torque_units, mix
from mixers.ardupilot import nominal_factor_table, wrench_per_output
from mixers.geometry import hover_speed_squared
from mixers.virtual_inputs import moment_inputs, thrust_inputs

from ..conftest import rate_design


def test_mixer_reports_its_scale_and_the_yaw_it_used(hex_x):
    table = nominal_factor_table(hex_x)
    _, limits = mix(table, np.array([0.1, 0.0, 0.05]), 0.4)
    assert limits.rpy_scale == 1.0 and limits.yaw_used == 0.05
    _, limits = mix(table, np.array([1.5, 1.0, 0.0]), 0.4)
    # roll 1.5, pitch 1.0 on hex_x: o spans [-0.875, 0.875]; s = min(1 / (hi - lo), -thr / lo) = min(0.571, 0.457)
    rp = 1.5 * table[:, 0] + table[:, 1]
    assert (rp.min(), rp.max()) == pytest.approx((-0.875, 0.875), abs=1e-15)
    assert limits.rpy_scale == pytest.approx(0.4 / 0.875, rel=1e-15)
    _, limits = mix(table, np.array([0.0, 0.0, 2.0]), 0.5)
    assert limits.rpy[2] and limits.yaw_used == pytest.approx(1.0, rel=1e-15)  # room 0.5 / |Y| = 0.5 / 0.5


@pytest.mark.parametrize("axes", ["moments", "moments_and_thrust"])
def test_unsaturated_demand_is_given_and_nothing_reported(hex_x, axes):
    design = rate_design(hex_x)
    inputs = moment_inputs(design) if axes == "moments" else thrust_inputs(design, hex_x)
    allocator = ArduPilotMatrixAllocator(inputs, hex_x)
    tau = np.array([0.2, -0.1, 0.01])
    v = inputs.moment_scale * tau
    if axes == "moments_and_thrust":
        v = np.append(v, inputs.thrust_scale_per_N * inputs.thrust_N)
    u = allocator.allocate(v, np.empty(6))
    assert np.all(allocator.unallocated == 0.0)
    absolute = u if axes == "moments_and_thrust" else u + hover_speed_squared(hex_x)
    wrench = wrench_per_output(hex_x) @ (absolute / hex_x.max_rotor_speed_rad_s**2)
    assert_allclose(wrench[:3], tau, atol=1e-13)  # measured 8e-17 and 1.9e-16 N m
    assert wrench[3] == pytest.approx(1.5 * 9.80665, rel=1e-12)  # hover thrust both ways


def test_saturated_demand_reports_what_the_scale_took(hex_x):
    design = rate_design(hex_x)
    inputs = thrust_inputs(design, hex_x)
    allocator = ArduPilotMatrixAllocator(inputs, hex_x)
    units = ardupilot_torque_units(hex_x)
    rpy = np.array([1.2, 0.0, 0.3])
    v = np.append(inputs.moment_scale * units * rpy, inputs.thrust_scale_per_N * inputs.thrust_N)
    u = allocator.allocate(v, np.empty(6))
    assert np.all(u >= 0.0) and np.all(u <= hex_x.max_rotor_speed_rad_s**2)
    s, yaw = allocator.limits.rpy_scale, allocator.limits.yaw_used
    assert s < 1.0 and allocator.limits.rpy.all()
    expected = units * np.array([(1 - s) * rpy[0], 0.0, rpy[2] - s * yaw])
    assert_allclose(allocator.unallocated / inputs.moment_scale, expected, rtol=1e-12)
