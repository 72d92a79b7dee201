"""The law (10)'s functions (mixers.allocation.update_law) for one member and for a batch (C, ...)."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from mixers.allocation import update_law


def test_batch_gain_and_direction_are_each_members():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(3, 6))
    B_inv = rng.normal(size=(4, 3, 3))
    eta0 = np.array([0.1, 0.0, 2.0, 0.5])
    gain = update_law.learning_gain(eta0, M, B_inv)
    eps = rng.normal(size=(4, 3))
    P = np.diag([1.0, 2.0, 3.0])
    e = rng.normal(size=(4, 3))
    nu = update_law.normaliser(P, e)
    row = update_law.direction(gain, eps, nu, np.empty((4, 6)))
    for c in range(4):
        single_gain = update_law.learning_gain(float(eta0[c]), M, B_inv[c])
        assert_allclose(gain[c], eta0[c] * M.T @ B_inv[c], rtol=1e-14, atol=1e-15)
        assert_allclose(single_gain, gain[c], rtol=1e-14, atol=1e-15)
        single_nu = update_law.normaliser(P, e[c])
        assert isinstance(single_nu, float) and single_nu == 1.0 + e[c] @ P @ e[c]
        assert_allclose(row[c], single_gain @ eps[c] / single_nu, rtol=1e-13, atol=1e-15)


def test_rank_one_step_changes_only_the_members_named_and_keeps_their_bits():
    rng = np.random.default_rng(1)
    theta = rng.normal(size=(3, 6, 4))
    theta[2, 0, 0] = np.nan  # a member that blew up: left as it is
    row, v = rng.normal(size=(3, 6)), rng.normal(size=(3, 4))
    where = np.array([True, False, False])
    before = theta.copy()
    update_law.rank_one_step(theta, row, v, np.empty_like(theta), where)
    assert_allclose(theta[0], before[0] - np.outer(row[0], v[0]), rtol=1e-15, atol=1e-16)
    assert np.array_equal(theta[1:], before[1:], equal_nan=True)
    single = before[0].copy()
    update_law.rank_one_step(single, row[0], v[0], np.empty((6, 4)))
    assert np.array_equal(single, theta[0])
    zero = np.zeros((6, 4))
    update_law.rank_one_step(zero, np.zeros(6), -np.ones(4), np.empty((6, 4)))  # 0 * (-1) = -0.0, subtracted
    assert not np.any(np.signbit(zero))


def test_projection_scales_back_to_the_radius_only_those_beyond_it():
    rng = np.random.default_rng(2)
    theta = rng.normal(size=(3, 6, 4))
    norms = np.linalg.norm(theta, axis=(1, 2))
    radius = np.array([norms[0] / 2.0, norms[1] * 2.0, norms[2] / 3.0])
    before = theta.copy()
    update_law.project(theta, radius)
    assert_allclose(np.linalg.norm(theta, axis=(1, 2)), [radius[0], norms[1], radius[2]], rtol=1e-14)
    assert np.array_equal(theta[1], before[1])
    assert_allclose(theta[0], before[0] / 2.0, rtol=1e-14)  # scaled, not clipped: the direction is kept
    single = before[0].copy()
    update_law.project(single, float(radius[0]))
    assert_allclose(single, theta[0], rtol=1e-15)
    update_law.project(single, None)
    assert_allclose(single, theta[0], rtol=1e-15)
