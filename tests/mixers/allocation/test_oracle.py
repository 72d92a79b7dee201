"""The oracle allocator (mixers.allocation.oracle): the pseudo-inverse of the true effectiveness, nothing learnt."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from mixers.allocation.oracle import OracleAllocator
from mixers.allocation.registry import AllocatorRequest, build_allocator
from mixers.virtual_inputs import moment_inputs, thrust_inputs

from ..conftest import rate_design


def test_true_effectiveness_gives_the_pseudo_inverse_of_the_true_matrix(hex_x):
    """For both forms: ``u = (M_v Lambda)^+ v`` (the Moore-Penrose inverse: ``M_v Lambda u = v`` and u the least-norm
    such command), theta_hat the difference from the nominal pseudo-inverse, and learning is a no-op."""
    design = rate_design(hex_x)
    rng = np.random.default_rng(0)
    for inputs in (thrust_inputs(design, hex_x), moment_inputs(design)):
        oracle = build_allocator("oracle", AllocatorRequest(design=design, inputs=inputs))
        assert isinstance(oracle, OracleAllocator)
        M_v = inputs.M_v
        nominal = np.linalg.pinv(M_v)
        v = rng.normal(size=inputs.axis_count) * np.abs(M_v).max(axis=1)
        assert_allclose(oracle.allocate(v, np.empty(6)), nominal @ v, rtol=1e-12)  # Lambda = I until told
        for effectiveness in (np.array([0.65, 1, 1, 1, 1, 1]), np.array([0.3, 0.9, 1, 0.5, 1, 0.8])):
            oracle.set_effectiveness(effectiveness)
            true = M_v * effectiveness[None, :]
            u = oracle.allocate(v, np.empty(6))
            assert_allclose(u, np.linalg.pinv(true) @ v, rtol=1e-12, atol=1e-12 * np.abs(u).max())
            assert_allclose(true @ u, v, rtol=1e-10, atol=1e-12 * np.abs(v).max())
            # least norm: no part of u in the null space of the true matrix
            null = np.linalg.svd(true)[2][inputs.axis_count:]
            assert np.abs(null @ u).max() < 1e-10 * np.linalg.norm(u)
            assert_allclose(oracle.theta_hat, np.linalg.pinv(true) - nominal, rtol=0,
                            atol=1e-12 * np.abs(nominal).max())
            before = oracle.theta_hat
            oracle.adapt(rng.normal(size=3), v, 1.0)
            oracle.interrupt()
            oracle.reset()
            oracle.restore(np.zeros_like(before))
            assert np.array_equal(oracle.theta_hat, before)
        assert (oracle.learning_rate, oracle.desaturates, oracle.unallocated.size) == (0.0, False, 0)


def test_a_motor_at_zero_gets_no_command_and_the_others_give_v(hex_x):
    inputs = thrust_inputs(rate_design(hex_x), hex_x)
    oracle = OracleAllocator(inputs.M_v)
    effectiveness = np.array([0.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    oracle.set_effectiveness(effectiveness)
    v = inputs.M_v @ (3e5 * np.array([1.1, 0.9, 1.0, 1.05, 0.95, 1.0]))  # some moment and hover-size thrust
    u = oracle.allocate(v, np.empty(6))
    assert abs(u[0]) < 1e-12 * np.abs(u).max()
    assert_allclose((inputs.M_v * effectiveness) @ u, v, rtol=0, atol=1e-10 * np.abs(v).max())


def test_the_effectiveness_is_copied_when_set(hex_x):
    inputs = thrust_inputs(rate_design(hex_x), hex_x)
    oracle = OracleAllocator(inputs.M_v)
    effectiveness = np.array([0.5, 1.0, 1.0, 1.0, 1.0, 1.0])
    oracle.set_effectiveness(effectiveness)
    v = inputs.M_v @ np.full(6, 3e5)
    u = oracle.allocate(v, np.empty(6)).copy()
    effectiveness[0] = 1.0  # the caller's array changes afterwards (the simulation's schedule row)
    assert np.array_equal(oracle.allocate(v, np.empty(6)), u)
    oracle.set_effectiveness(effectiveness)
    assert_allclose(oracle.allocate(v, np.empty(6)), np.linalg.pinv(inputs.M_v) @ v, rtol=1e-12)
