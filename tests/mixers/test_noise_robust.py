"""The noise-robust allocator's arithmetic (mixers.allocation.noise_robust): a plain configuration is the law (10),
theta_hat is held over a window, the leak touches only the moment columns, and bad options are refused."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.allocation import AdaptiveAllocator, NoiseRobustness
from mixers.allocation.noise_robust import auto_axis_gain, leak_per_update, window_steps
from mixers.design import make_design
from mixers.errors import DesignError
from mixers.geometry import effectiveness_matrix, load_frame
from mixers.virtual_inputs import auto_learning_rate, thrust_inputs

PAPER_A_C = np.array([[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]])


def allocators(robustness):
    frame = load_frame("hex_x")
    design = make_design(M=effectiveness_matrix(frame), inertia_kg_m2=frame.inertia_kg_m2, period_s=1 / 400,
                         continuous_A=PAPER_A_C, R=np.eye(3), r_star=0.1)
    inputs = thrust_inputs(design, frame)
    common = dict(M=inputs.M, B=inputs.B, eta0=auto_learning_rate(inputs))
    return (AdaptiveAllocator(inputs.M_v, **common),
            AdaptiveAllocator(inputs.M_v, learning=robustness, **common))


def steps(count, seed=3):
    """(eps, v, normaliser) of ``count`` random steps."""
    rng = np.random.default_rng(seed)
    return [(rng.normal(size=3) * 1e-2, np.r_[rng.normal(size=3) * 1e-4, 1e-3], 1.0 + rng.uniform() * 1e-3)
            for _ in range(count)]


def test_one_step_unit_gains_no_leak_is_the_law_10():
    plain = NoiseRobustness(window_steps=1, axis_gain=np.ones(3), leak_per_update=0.0)
    assert plain.is_plain
    one_step, robust = allocators(plain)
    assert robust.learning is None  # a plain configuration builds the one-step law itself
    for eps, v, nu in steps(50):
        one_step.adapt(eps, v, nu)
        robust.adapt(eps, v, nu)
    assert_allclose(robust.theta_hat, one_step.theta_hat, rtol=1e-12, atol=1e-12 * np.abs(one_step.theta_hat).max())


def test_theta_hat_is_held_over_the_window_and_the_update_is_the_summed_one():
    window = NoiseRobustness(window_steps=4, axis_gain=np.ones(3), leak_per_update=0.0)
    one_step, robust = allocators(window)
    data = steps(4)
    for eps, v, nu in data[:3]:
        robust.adapt(eps, v, nu)
        assert not robust.theta_hat.any()
    robust.adapt(*data[3])
    # (10w): eta0 / N^2 M^T B^-1 (sum eps) (sum v)^T / max nu, written out here from the one-step gain.
    eps = sum(eps for eps, _, _ in data)
    v_sum = sum(v for _, v, _ in data)
    nu = max(nu for _, _, nu in data)
    expected = -np.outer(one_step._rule._gain @ eps, v_sum) / (16.0 * nu)
    assert_allclose(robust.theta_hat, expected, rtol=1e-12)


def test_leak_scales_only_the_moment_columns():
    leak = NoiseRobustness(window_steps=1, axis_gain=np.ones(3), leak_per_update=0.25)
    no_leak = NoiseRobustness(window_steps=1, axis_gain=np.ones(3), leak_per_update=0.0)
    _, leaky = allocators(leak)
    _, plain = allocators(no_leak)
    start = np.arange(24, dtype=float).reshape(6, 4) + 1.0
    leaky.restore(start)
    plain.restore(start)
    leaky.adapt(*steps(1)[0])
    plain.adapt(*steps(1)[0])
    assert_allclose(leaky.theta_hat[:, :3], 0.75 * plain.theta_hat[:, :3], rtol=1e-15)
    assert_allclose(leaky.theta_hat[:, 3], plain.theta_hat[:, 3], rtol=0, atol=0)


def test_auto_axis_gain_follows_the_authority():
    # sqrt(alpha_i / alpha_max): roll and pitch near 1, yaw (10-25 times less authority) far below.
    assert_allclose(auto_axis_gain(load_frame("hex_x")), [1.0, 0.81, 0.20], atol=0.01)
    assert_allclose(auto_axis_gain(load_frame("paper_hexacopter")), [0.93, 1.0, 0.28], atol=0.01)


def test_bad_options_are_refused():
    assert window_steps(0.0, 400) == 1 and window_steps(0.005, 400) == 2 and window_steps(0.005, 100) == 1
    assert leak_per_update(None, 2, 400) == 0.0 and leak_per_update(0.3, 1, 10) == pytest.approx(1 / 3)
    assert leak_per_update(0.01, 1, 10) == 0.5
    for kwargs, shown in [({"window_steps": 0}, "window_steps"), ({"axis_gain": np.array([1, 0, 1])}, "axis_gain"),
                          ({"leak_per_update": 1.0}, "leak_per_update")]:
        options = {"window_steps": 1, "axis_gain": np.ones(3), "leak_per_update": 0.0, **kwargs}
        with pytest.raises(DesignError, match=shown):
            NoiseRobustness(**options)
    with pytest.raises(DesignError, match=r"window_s.*-1"):
        window_steps(-1.0, 100)
    with pytest.raises(DesignError, match=r"leak_time_s.*0"):
        leak_per_update(0.0, 1, 100)
    with pytest.raises(DesignError, match="axis_gain: expected 3"):
        allocators(NoiseRobustness(window_steps=2, axis_gain=np.ones(4), leak_per_update=0.0))
