"""Priority desaturation (mixers.allocation.desaturation) of a learnt allocation ``u = G v`` on hex_x, both forms.

The reference problem is written here in ``u`` from the module docstring, not in the module's normalised
commands: the WLS cost on the virtual inputs the allocation implies (``G^+ u`` against ``v``, in physical
accelerations, Paparazzi's weights), ``||u / w_max^2||`` as the regulariser (towards motors off for absolute
squared speeds, towards hover for squared speeds about hover), within ``u_min <= u <= u_max``; for ``axes:
moments`` the thrust row holds the thrust ``G v`` asks for. scipy's bounded least squares solve it.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
from numpy.testing import assert_allclose

from mixers.actuation import MotorCommandMap, SquaredSpeeds
from mixers.allocation.desaturation import PriorityDesaturation
from mixers.allocation.wls import WLS_GAMMA, WLS_PRIORITIES
from mixers.geometry import GRAVITY_M_S2, hover_speed_squared, thrust_vector
from mixers.virtual_inputs import moment_inputs, thrust_inputs

from ..conftest import rate_design

FORMS = ("moments_and_thrust", "moments")


def setup(frame, form: str):
    design = rate_design(frame)
    inputs = thrust_inputs(design, frame) if form == "moments_and_thrust" else moment_inputs(design)
    u_min, u_max = MotorCommandMap.for_frame(frame).limits(inputs.speeds)
    return inputs, u_min, u_max, PriorityDesaturation(inputs, frame, u_min, u_max)


def learnt_allocation(inputs, rng) -> np.ndarray:
    """``M_v^+ + theta_hat`` with a theta_hat as the learning rules make it: its columns in the range of M^T
    (every update is ``M^T (.) (.)^T``), 10 % of the pseudo-inverse's size."""
    pinv = np.linalg.pinv(inputs.M_v)
    theta = inputs.M.T @ rng.normal(size=(3, inputs.axis_count))
    theta *= 0.1 * np.abs(pinv).max() / np.abs(theta).max()
    return pinv + theta


def demand(frame, inputs, rng, moment_scale: float) -> np.ndarray:
    """v for random moments (N m, up to ``moment_scale``) at 0.6-1.5 times hover thrust."""
    tau = rng.normal(scale=moment_scale, size=3) * np.array([1.0, 1.0, 0.3])
    if inputs.axis_count == 3:
        return tau
    return np.append(inputs.moment_scale * tau,
                     inputs.thrust_scale_per_N * frame.mass_kg * GRAVITY_M_S2 * rng.uniform(0.6, 1.5))


def reference(frame, inputs, G: np.ndarray, v: np.ndarray):
    """(A, b, scale): the reference problem ``min ||A c - b||`` for ``c = u / scale`` within the limits."""
    E = np.linalg.pinv(G)
    w2 = frame.max_rotor_speed_rad_s**2
    accelerations = np.linalg.inv(frame.inertia_kg_m2) / inputs.moment_scale[None, :]
    rows = [accelerations @ E[:3]]  # rad/s^2 per u
    targets = [accelerations @ v[:3]]
    if inputs.axis_count == 4:
        rows.append(E[3] / (inputs.thrust_scale_per_N * frame.mass_kg))
        targets.append(np.array([v[3] / (inputs.thrust_scale_per_N * frame.mass_kg)]))
    else:  # the thrust G v asks for, as an objective
        k = thrust_vector(frame) / frame.mass_kg
        rows.append(k)
        targets.append(np.array([k @ (G @ v)]))
    weights = WLS_GAMMA * np.array(WLS_PRIORITIES)
    R, r = np.vstack(rows), np.concatenate(targets)
    A = np.vstack([weights[:, None] * R * w2, np.eye(R.shape[1])])
    b = np.concatenate([weights * r, np.zeros(R.shape[1])])
    return A, b, w2


@pytest.mark.parametrize("form", FORMS)
def test_within_the_limits_the_command_is_the_allocations_own(hex_x, form):
    """The minimum-norm solution of ``G^+ u = v`` is ``G v``: where nothing saturates the desaturation gives it back
    (to the regulariser's 1e-8 of the demand; measured 2e-11 of the largest command) and reports nothing missing.
    For ``moments`` it once minimised the absolute speeds instead, dropping the thrust to 1.5 % of hover."""
    inputs, _, _, desaturation = setup(hex_x, form)
    rng = np.random.default_rng(1)
    for _ in range(20):
        G = learnt_allocation(inputs, rng)
        v = demand(hex_x, inputs, rng, 0.05)
        expected = G @ v
        assert desaturation.within(expected)
        out, unallocated = np.empty(6), np.empty(3)
        desaturation.desaturate(G, v, out, unallocated)
        scale = np.abs(expected).max() if inputs.speeds is SquaredSpeeds.ABSOLUTE else hover_speed_squared(hex_x).max()
        assert_allclose(out, expected, rtol=0, atol=1e-8 * scale)
        assert_allclose(unallocated, 0.0, atol=1e-7 * np.abs(v[:3]).max())


@pytest.mark.parametrize("form", FORMS)
def test_saturated_command_is_the_bounded_weighted_optimum(hex_x, form):
    """Random demands up to far beyond the authority: the command is within the limits exactly, its cost that of
    scipy's bounded least squares (bvls, trf) on the reference problem and the virtual inputs it gives theirs
    to 1e-9 (measured 3e-14). (The commands themselves may differ along what only the regulariser decides, some
    1e-8 of the weighted rows: neither solver resolves it.) With Paparazzi's 10 iterations 13 of 200 such demands
    on moments_and_thrust stopped far from the optimum, one at 3e4 times its cost."""
    inputs, u_min, u_max, desaturation = setup(hex_x, form)
    rng = np.random.default_rng(2)
    saturated = 0
    for _ in range(60):
        G = learnt_allocation(inputs, rng)
        v = demand(hex_x, inputs, rng, rng.uniform(0.1, 2.0))
        saturated += not desaturation.within(G @ v)
        out, unallocated = np.empty(6), np.empty(3)
        desaturation.desaturate(G, v, out, unallocated)
        assert np.all(out >= u_min) and np.all(out <= u_max)
        A, b, w2 = reference(hex_x, inputs, G, v)
        solutions = [scipy.optimize.lsq_linear(A, b, bounds=(u_min / w2, u_max / w2), method=method, tol=1e-15).x
                     for method in ("bvls", "trf")]
        costs = [float(np.sum((A @ c - b) ** 2)) for c in solutions]
        ours = float(np.sum((A @ (out / w2) - b) ** 2))
        # 1e-9 for rounding (measured 2e-10); the regulariser's share ||c||^2 is at most l = 6, and the active set
        # stops on multipliers below the rounding of the weighted rows, so it settles that share only roughly
        # (measured 0.24 above trf's once, as bvls did)
        assert ours <= min(costs) * (1.0 + 1e-9) + 6.0
        rows = len(A) - 6  # the weighted virtual-input rows
        best = solutions[int(np.argmin(costs))]
        assert_allclose(A[:rows] @ (out / w2), A[:rows] @ best, rtol=0, atol=1e-9 * np.abs(b[:rows]).max())
        assert_allclose(unallocated, v[:3] - np.linalg.pinv(G)[:3] @ out, rtol=1e-9, atol=1e-12)
    assert saturated > 40


@pytest.mark.parametrize("form", FORMS)
def test_roll_and_pitch_are_kept_over_thrust_over_yaw(hex_x, form):
    """All three moments at once beyond what hex_x gives (at 1.5 g; at the hover thrust G v gives for ``moments``):
    roll and pitch are given (to 1e-6), the thrust within 1 % and yaw is what is missing, as ``unallocated`` says."""
    inputs, _, _, desaturation = setup(hex_x, form)
    rng = np.random.default_rng(3)
    G = learnt_allocation(inputs, rng)
    tau = np.array([1.2, 0.8, 0.4])
    thrust_N = 1.5 * hex_x.mass_kg * GRAVITY_M_S2
    if inputs.axis_count == 4:
        v = np.append(inputs.moment_scale * tau, inputs.thrust_scale_per_N * thrust_N)
    else:  # about hover: the thrust is the one G v gives
        v = tau
        thrust_N = float(thrust_vector(hex_x) @ (G @ v + hover_speed_squared(hex_x)))
    assert not desaturation.within(G @ v)
    out, unallocated = np.empty(6), np.empty(3)
    desaturation.desaturate(G, v, out, unallocated)
    absolute = out if inputs.speeds is SquaredSpeeds.ABSOLUTE else out + hover_speed_squared(hex_x)
    given = np.linalg.pinv(G) @ out
    missing = np.abs(v[:3] - given[:3]) / np.abs(v[:3])
    assert missing[0] < 1e-6 and missing[1] < 1e-6
    assert abs(thrust_vector(hex_x) @ absolute - thrust_N) < 1e-2 * thrust_N
    assert missing[2] > 0.1
    assert_allclose(unallocated, v[:3] - given[:3], rtol=1e-12, atol=1e-15)
