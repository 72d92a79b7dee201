"""Every registered allocator keeps the Allocator protocol; the autopilots' stay within the motor limits."""

import numpy as np
import pytest

from mixers.actuation import MotorCommandMap, SquaredSpeeds
from mixers.allocation import ALLOCATORS, Allocator, AllocatorRequest, build_allocator
from mixers.errors import DesignError
from mixers.virtual_inputs import auto_learning_rate, virtual_inputs

from ..conftest import rate_design

AUTOPILOTS = ("px4", "ardupilot", "wls", "wls_lms")


def request_for(frame, name, axes, with_frame=True):
    design = rate_design(frame)
    inputs = virtual_inputs(design, frame, axes)
    u_min, u_max = MotorCommandMap.for_frame(frame).limits(inputs.speeds)
    eta0 = auto_learning_rate(inputs) if name == "adaptive" else None
    return inputs, u_min, u_max, AllocatorRequest(design=design, inputs=inputs, frame=frame if with_frame else None,
                                                  u_min=u_min, u_max=u_max, eta0=eta0)


@pytest.mark.parametrize("axes", ["moments", "moments_and_thrust"])
@pytest.mark.parametrize("name", list(ALLOCATORS))
def test_allocator_keeps_the_protocol(hex_x, name, axes):
    inputs, u_min, u_max, request = request_for(hex_x, name, axes)
    allocator = build_allocator(name, request)
    assert isinstance(allocator, Allocator)
    n_v, l = inputs.axis_count, hex_x.motor_count
    assert (allocator.axis_count, allocator.motor_count) == (n_v, l)
    assert allocator.theta_hat.shape == (l, n_v) and isinstance(allocator.learning_rate, float)
    rng = np.random.default_rng(1)
    for scale in (0.05, 3.0):  # within and far beyond the authority (N m)
        v = np.append(inputs.moment_scale * rng.normal(scale=scale, size=3),
                      [inputs.thrust_scale_per_N * inputs.thrust_N] if n_v == 4 else [])
        v_copy = v.copy()
        u = allocator.allocate(v, np.empty(l))
        assert u.shape == (l,) and np.all(np.isfinite(u)) and np.array_equal(v, v_copy)
        if allocator.desaturates:
            assert allocator.unallocated.shape == (3,)
            assert np.all(u >= u_min - 1e-9 * hex_x.max_rotor_speed_rad_s**2)
            assert np.all(u <= u_max + 1e-9 * hex_x.max_rotor_speed_rad_s**2)
            assert np.any(allocator.unallocated != 0.0) == (scale > 1.0)  # measured: saturated only at 3 N m
        allocator.adapt(np.zeros(3), v, 1.0)
    allocator.interrupt()
    allocator.reset()
    allocator.restore(allocator.theta_hat)


@pytest.mark.parametrize("name", AUTOPILOTS)
def test_autopilot_allocators_are_desaturating_and_need_the_frame(hex_x, name):
    *_, request = request_for(hex_x, name, "moments_and_thrust", with_frame=False)
    with pytest.raises(DesignError, match=f"'{name}' builds its own effectiveness and needs the frame"):
        build_allocator(name, request)
    *_, request = request_for(hex_x, name, "moments_and_thrust")
    allocator = build_allocator(name, request)
    assert allocator.desaturates and allocator.learning_rate == 0.0
    assert request.inputs.speeds is SquaredSpeeds.ABSOLUTE
