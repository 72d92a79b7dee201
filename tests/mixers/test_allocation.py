"""Allocators and the rate controller (mixers.allocation, mixers.controller)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.actuation import MotorCommandMap, SquaredSpeeds
from mixers.allocation import AdaptiveAllocator, Allocator, PseudoInverseAllocator
from mixers.controller import RateController, make_controller
from mixers.design import make_design
from mixers.errors import DesignError
from mixers.geometry import effectiveness_matrix, load_frame, shipped_frames

PAPER_A_C = np.array([[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]])


def design_for(name, rate_hz=10.0):
    frame = load_frame(name)
    return frame, make_design(M=effectiveness_matrix(frame), inertia_kg_m2=frame.inertia_kg_m2,
                              period_s=1.0 / rate_hz, continuous_A=PAPER_A_C, R=np.eye(3), r_star=0.1)


def adaptive_for(design, eta0_fraction=0.5, **kwargs):
    return AdaptiveAllocator(design.M, B=design.B, eta0=eta0_fraction * design.eta0_max, **kwargs)


@pytest.mark.parametrize("name", shipped_frames())
def test_allocators_satisfy_protocol_and_reproduce_v(name):
    _, design = design_for(name)
    rng = np.random.default_rng(0)
    for allocator in (PseudoInverseAllocator(design.M), adaptive_for(design)):
        assert isinstance(allocator, Allocator)
        assert (allocator.axis_count, allocator.motor_count) == design.M.shape
        v = rng.normal(size=3)
        v_copy = v.copy()
        u = allocator.allocate(v, np.empty(design.M.shape[1]))
        # theta_hat = 0: M u = v exactly up to rounding (M M^+ = I for full row rank).
        assert_allclose(design.M @ u, v, rtol=1e-10, atol=1e-14)
        assert np.array_equal(v, v_copy), "inputs are never modified"


def test_adaptive_update_is_eq_10_by_hand():
    """Two steps of (10) and one of (4), worked on paper for M = diag(2, 4, 1), B = I/2,
    A_r = I/2, P = I, eta0 = 1/4 (so eta0 M^T B^-1 = diag(1, 2, 0.5))."""
    allocator = AdaptiveAllocator(np.diag([2.0, 4.0, 1.0]), B=0.5 * np.eye(3), eta0=0.25)
    # Step 1: e(k) = e(k+1) = [1, 0, 0]: prediction error e(k+1) - A_r e(k) = [0.5, 0, 0], gain -> [0.5, 0, 0],
    # normaliser 1 + 1 = 2; v_d = [0, 3, 0]: theta[0, 1] = -0.5 * 3 / 2 = -0.75.
    allocator.adapt(np.array([0.5, 0, 0]), np.array([0, 3.0, 0]), 2.0)
    assert np.array_equal(allocator.theta_hat, [[0, -0.75, 0], [0, 0, 0], [0, 0, 0]])
    # (4): u = (M^+ + theta) v_d = [0, 0.75, 0] + [-2.25, 0, 0].
    assert np.array_equal(allocator.allocate(np.array([0, 3.0, 0]), np.empty(3)), [-2.25, 0.75, 0])
    # Step 2: e(k) = [0, 2, 0], e(k+1) = 0: prediction error [0, -1, 0], gain -> [0, -2, 0],
    # normaliser 1 + 4 = 5; v_d = [1, 0, 0]: theta[1, 0] = +2 / 5 = 0.4; the rest is kept.
    allocator.adapt(np.array([0, -1.0, 0]), np.array([1.0, 0, 0]), 5.0)
    assert_allclose(allocator.theta_hat, [[0, -0.75, 0], [0.4, 0, 0], [0, 0, 0]], rtol=1e-15, atol=0)


def test_reset_save_restore_and_projection():
    _, design = design_for("hex_x")
    allocator = adaptive_for(design)
    allocator.adapt(np.full(3, -0.1 - 0.1 * design.A_r.sum(axis=1)), np.ones(3), 1.0 + 0.01 * design.P.sum())
    saved = allocator.theta_hat
    assert np.abs(saved).max() > 0
    allocator.reset()
    assert np.all(allocator.theta_hat == 0)
    allocator.restore(saved)
    assert np.array_equal(allocator.theta_hat, saved)
    with pytest.raises(DesignError, match=r"theta_hat: expected shape 6 x 3, found 3 x 6"):
        allocator.restore(saved.T)
    with pytest.raises(DesignError, match="theta_hat: contains non-finite"):
        allocator.restore(np.full((6, 3), np.nan))
    bounded = adaptive_for(design, theta_bound=1.0)
    for _ in range(5):
        bounded.adapt(np.full(3, -0.2), np.ones(3), 1.5)
    assert_allclose(np.linalg.norm(bounded.theta_hat), 1.0, rtol=1e-12)


def test_adaptive_allocator_rejects_bad_parameters():
    _, design = design_for("quad_x")
    with pytest.raises(DesignError, match=r"eta0: learning rate must be a finite number > 0, found -1.0"):
        AdaptiveAllocator(design.M, B=design.B, eta0=-1.0)
    with pytest.raises(DesignError, match=r"B: expected shape 3 x 3, found 2 x 2"):
        AdaptiveAllocator(design.M, B=np.eye(2), eta0=1.0)
    with pytest.raises(DesignError, match="B: singular"):
        AdaptiveAllocator(design.M, B=np.zeros((3, 3)), eta0=1.0)
    with pytest.raises(DesignError, match="theta_bound: must be a finite number > 0"):
        AdaptiveAllocator(design.M, B=design.B, eta0=1.0, theta_bound=0.0)


def test_controller_step_follows_eqs_8_9():
    _, design = design_for("paper_hexacopter")
    controller = make_controller(design, allocator="pseudo_inverse")
    x, r = np.array([0.01, 0.02, -0.01]), np.array([0.1, 0.0, 0.05])
    out = controller.step(x, r)
    assert_allclose(out.v_d, -design.K1 @ x + design.K2 @ r, rtol=1e-14)
    assert_allclose(out.e, x, rtol=0)  # x_r(0) = 0
    assert_allclose(controller.x_r, design.B_r @ r, rtol=1e-14)
    assert not out.adapted


def test_controller_clips_to_motor_limits_and_freezes_adaptation():
    frame, design = design_for("hex_x", rate_hz=100.0)
    command_map = MotorCommandMap.for_frame(frame)
    controller = make_controller(design, allocator="adaptive", eta0=0.5 * design.eta0_max,
                                 u_min=command_map.u_min, u_max=command_map.u_max)
    huge = np.array([50.0, -50.0, 30.0])  # rad/s: far beyond what the motors can do
    first = controller.step(np.zeros(3), huge)
    assert first.saturated
    assert np.all(first.u >= command_map.u_min) and np.all(first.u <= command_map.u_max)
    theta_before = controller.theta_hat
    second = controller.step(np.full(3, 0.1), huge)
    assert not second.adapted, "no update from a step whose command was clipped"
    assert np.array_equal(controller.theta_hat, theta_before)
    commands = command_map.to_normalised(second.u, np.empty(6), second.speeds)
    assert np.all((commands >= 0.0) & (commands <= 1.0))


def test_controller_resync_keeps_theta_and_skips_the_gap():
    _, design = design_for("paper_hexacopter")
    controller = make_controller(design, allocator="adaptive", eta0=0.5 * design.eta0_max)
    r = np.full(3, 0.05)
    for k in range(5):
        out = controller.step(np.full(3, 0.01 * k), r)
    assert out.adapted
    theta = controller.theta_hat
    controller.resync(np.array([0.3, 0.2, 0.1]))
    out = controller.step(np.array([0.3, 0.2, 0.1]), r)
    assert not out.adapted
    assert np.array_equal(controller.theta_hat, theta)
    assert_allclose(out.e, 0.0, atol=0)


@pytest.mark.parametrize("allocator", ["adaptive", "pseudo_inverse"])
def test_settling_after_each_step_changes_no_number(allocator):
    """RateController.settle() (what a live loop calls once its command left) only moves work:
    a controller that settles after every step and one that never does (each step settles the
    previous one) give the same bits, through saturation, a resync, a reset and reads of x_r;
    settle() twice is settle() once."""
    frame, design = design_for("hex_x", rate_hz=100.0)
    command_map = MotorCommandMap.for_frame(frame)
    kwargs = {"u_min": command_map.u_min, "u_max": command_map.u_max}
    if allocator == "adaptive":
        kwargs["eta0"] = 0.5 * design.eta0_max
    settling, lazy = (make_controller(design, allocator=allocator, **kwargs) for _ in range(2))
    rng = np.random.default_rng(5)
    for k in range(400):
        x = rng.normal(0.0, 0.3, 3)
        r = rng.normal(0.0, 20.0 if k % 50 == 7 else 0.3, 3)  # now and then far beyond the motors
        a, b = settling.step(x, r), lazy.step(x, r)
        assert a.u.tobytes() == b.u.tobytes() and a.saturated == b.saturated and a.adapted == b.adapted, k
        r[...] = np.nan  # the caller's array may change after the step: settle() uses its own copy
        settling.settle()
        settling.settle()
        if k % 97 == 40:
            assert settling.x_r.tobytes() == lazy.x_r.tobytes()
        if k % 131 == 60:
            settling.resync(x)
            lazy.resync(x)
        if k == 300:
            settling.reset()
            lazy.reset()
    assert settling.theta_hat.tobytes() == lazy.theta_hat.tobytes()
    assert settling.x_r.tobytes() == lazy.x_r.tobytes()
    if allocator == "adaptive":
        assert np.abs(settling.theta_hat).max() > 0.0


def test_controller_rejects_mismatched_allocator():
    _, hex_design = design_for("hex_x")
    _, quad_design = design_for("quad_x")
    with pytest.raises(DesignError, match="allocator: built for 3 x 4, the design is 3 x 6"):
        RateController(hex_design, PseudoInverseAllocator(quad_design.M))
    with pytest.raises(DesignError, match="eta0: required"):
        make_controller(hex_design, allocator="adaptive")


def test_command_map_round_trip():
    frame = load_frame("hex_x")
    command_map = MotorCommandMap.for_frame(frame)
    u = np.linspace(-1e5, 1e5, 6)
    c = command_map.to_normalised(u, np.empty(6), SquaredSpeeds.ABOUT_HOVER)
    assert_allclose(command_map.from_normalised(c), u, rtol=1e-12, atol=1e-9)
    # c = 0 stops a rotor, c = 1 is full speed, NaN is treated as off.
    u = command_map.from_normalised(np.array([0.0, 1.0, np.nan, 2.0, -1.0, 0.5]))
    assert_allclose(u + command_map.hover_speed_squared, np.array([0, 1, 0, 1, 0, 0.5]) * 838.0**2, rtol=1e-15)


def test_command_map_from_normalised_is_nan_to_num_and_clip_bit_for_bit():
    """The fmax/minimum form gives the bits of the reference u = clip(nan_to_num(c), 0, 1) w_max^2 - w_h^2,
    NaN, infinities, signed zeros, subnormals and out-of-range commands included; lists and float32 in."""
    command_map = MotorCommandMap.for_frame(load_frame("hex_x"))

    def reference(c):
        c = np.nan_to_num(np.asarray(c, dtype=float), nan=0.0)
        return np.clip(c, 0.0, 1.0) * command_map.max_speed_squared - command_map.hover_speed_squared

    specials = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, -0.0, 1.0 + 2.0**-52, 1.0 - 2.0**-53,
                         5e-324, -5e-324, 1e308, -1e308])
    rng = np.random.default_rng(7)
    for k in range(5000):
        c = rng.normal(0.5, 0.7, 6)
        if k % 2:
            c[rng.integers(0, 6, 3)] = rng.choice(specials, 3)
        assert command_map.from_normalised(c).tobytes() == reference(c).tobytes(), c
    for c in (specials[:6].tolist(), np.array([0.25, 1.5, -0.5, np.nan, np.inf, 1e-45], dtype=np.float32)):
        assert command_map.from_normalised(c).tobytes() == reference(c).tobytes(), c
    c = np.array([0.3, 0.6, 0.9, 1.0, 0.0, 0.5])
    command_map.from_normalised(c)
    assert c.tolist() == [0.3, 0.6, 0.9, 1.0, 0.0, 0.5]  # the caller's array is not written to
