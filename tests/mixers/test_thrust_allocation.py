"""Moments and thrust allocated together (mixers.virtual_inputs) and allocators by name (registry)."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.actuation import MotorCommandMap, SquaredSpeeds
from mixers.allocation import ALLOCATORS, Allocator, AllocatorRequest, build_allocator
from mixers.allocation.px4_mixer import px4_effectiveness
from mixers.controller import make_controller
from mixers.design import ETA0_MAX_FRACTION, learning_rate_bound, m_star, make_design
from mixers.errors import ConfigError, DesignError
from mixers.geometry import (
    GRAVITY_M_S2,
    effectiveness_matrix,
    hover_speed_squared,
    load_frame,
    shipped_frames,
    thrust_vector,
)
from mixers.scenario import load_scenario, scenario_from_mapping
from mixers.virtual_inputs import auto_learning_rate, moment_inputs, thrust_inputs, virtual_inputs

PAPER_A_C = np.array([[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]])


def design_for(name, rate_hz=100.0):
    frame = load_frame(name)
    return frame, make_design(M=effectiveness_matrix(frame), inertia_kg_m2=frame.inertia_kg_m2,
                              period_s=1.0 / rate_hz, continuous_A=PAPER_A_C, R=np.eye(3), r_star=0.1)


@pytest.mark.parametrize("name", shipped_frames())
def test_thrust_inputs_are_the_derived_design(name):
    frame, design = design_for(name)
    inputs = thrust_inputs(design, frame)
    l = frame.motor_count
    assert inputs.M_v.shape == (4, l) and inputs.speeds is SquaredSpeeds.ABSOLUTE
    # Rows scaled up to the largest row norm (that row unchanged), thrust row s k^T.
    norms = np.linalg.norm(design.M, axis=1)
    assert_allclose(np.linalg.norm(inputs.M, axis=1), norms.max(), rtol=1e-14)
    assert_allclose(inputs.M_v[:3], inputs.moment_scale[:, None] * design.M, rtol=0, atol=0)
    assert_allclose(inputs.M_v[3], inputs.thrust_scale_per_N * thrust_vector(frame), rtol=0, atol=0)
    # T = T* = m g by default; s T* = sqrt(m*_D), m*_D from (29) with D K1, D K2; m*_T = 2 m*_D.
    D = inputs.moment_scale[:, None]
    expected_m_d = m_star(D * design.K1, D * design.K2, design.P, design.r_star, design.x_r_star)
    assert inputs.thrust_N == pytest.approx(frame.mass_kg * GRAVITY_M_S2, rel=1e-15)
    assert inputs.m_star_moments == pytest.approx(expected_m_d, rel=1e-14)
    assert (inputs.thrust_scale_per_N * inputs.thrust_star_N) ** 2 == pytest.approx(expected_m_d, rel=1e-12)
    assert inputs.m_star == pytest.approx(2.0 * expected_m_d, rel=1e-12)
    assert inputs.eta0_max == pytest.approx(learning_rate_bound(inputs.M, inputs.m_star), rel=1e-14)
    # The plant input matrix in the same coordinates: B D^-1 M_scaled = B M.
    assert_allclose(inputs.B @ inputs.M, design.B @ design.M, rtol=1e-12, atol=1e-20)


def test_moment_inputs_are_the_papers_own_objects():
    frame, design = design_for("paper_hexacopter", rate_hz=10.0)
    inputs = virtual_inputs(design, frame, "moments")
    assert inputs.axes == moment_inputs(design).axes == "moments"
    assert inputs.M_v is design.M and inputs.B is design.B
    assert inputs.eta0_max == design.eta0_max and inputs.m_star == design.m_star
    assert np.all(inputs.moment_scale == 1.0)
    with pytest.raises(DesignError, match=r"allocation\.axes: expected one of moments, moments_and_thrust, found 'x'"):
        virtual_inputs(design, frame, "x")


def test_auto_learning_rate_is_the_dead_beat_rule():
    frame, design = design_for("hex_x", rate_hz=400.0)
    thrust = thrust_inputs(design, frame)
    # s^2 T*^2 = m*_D: the dead-beat limit coincides with (19'), auto is just under it.
    assert auto_learning_rate(thrust) == pytest.approx(ETA0_MAX_FRACTION * thrust.eta0_max, rel=1e-12)
    # The paper's single block: dead-beat is half of (19).
    assert auto_learning_rate(moment_inputs(design)) == pytest.approx(0.5 * design.eta0_max, rel=1e-12)


@pytest.mark.parametrize("name", shipped_frames())
@pytest.mark.parametrize("allocator", sorted(ALLOCATORS))
def test_every_registered_allocator_reproduces_v_with_thrust(name, allocator):
    frame, design = design_for(name)
    inputs = thrust_inputs(design, frame)
    request = AllocatorRequest(design=design, inputs=inputs, frame=frame, eta0=0.5 * inputs.eta0_max)
    if allocator == "px4" and not np.all(np.any(px4_effectiveness(frame)[:3] != 0.0, axis=1)):
        # PX4 zeroes every row whose entries are all within 0.05 (crazyflie21: CT 0.159 N, all three moments)
        with pytest.raises(DesignError, match="PX4's allocator drops the"):
            build_allocator(allocator, request)
        return
    built = build_allocator(allocator, request)
    assert isinstance(built, Allocator)
    assert (built.axis_count, built.motor_count) == (4, frame.motor_count)
    assert built.theta_hat.shape == (frame.motor_count, 4)
    # Moments well within the frame's authority (a fifteenth of a tenth of the weakest axis' moment at hover),
    # so that the allocators that desaturate give them whole (hex_x: [0.016, -0.031, 0.008] N m).
    authority_Nm = 0.1 * np.abs(effectiveness_matrix(frame)).sum(axis=1).min() * hover_speed_squared(frame).mean()
    v = np.append(inputs.moment_scale * np.array([1.0, -2.0, 0.5]) * authority_Nm / 1.5,
                  inputs.thrust_scale_per_N * inputs.thrust_N)
    u = built.allocate(v, np.empty(frame.motor_count))
    # Measured largest relative error over the frames: WLS's regulariser ||c|| leaves a few 1e-9 of the demand
    # (4.4e-9 on paper_hexacopter), PX4's normalised mix 2.5e-13, the others 2.2e-14 (rounding).
    rtol = 8e-9 if allocator.startswith("wls") else 5e-13 if allocator == "px4" else 5e-14
    assert_allclose(inputs.M_v @ u, v, rtol=rtol)
    # Absolute squared speeds: moments D^-1 v[:3], thrust v[3] / s.
    assert_allclose(thrust_vector(frame) @ u, inputs.thrust_N, rtol=rtol)
    expected_rate = 0.5 * inputs.eta0_max if allocator == "adaptive" else 0.0
    assert built.learning_rate == expected_rate


def test_registry_refuses_unknown_names_and_missing_eta0():
    _, design = design_for("quad_x")
    request = AllocatorRequest(design=design, inputs=moment_inputs(design))
    expected = r"allocation\.allocator: expected one of pseudo_inverse, adaptive, px4, ardupilot, wls, wls_lms" \
               r".*found 'lqr'"
    with pytest.raises(DesignError, match=expected):
        build_allocator("lqr", request)
    with pytest.raises(DesignError, match="eta0: required for the adaptive allocator"):
        build_allocator("adaptive", request)


def test_eta0_above_the_generalised_bound_is_refused():
    frame, design = design_for("paper_hexacopter")
    inputs = thrust_inputs(design, frame)
    assert inputs.eta0_max < design.eta0_max  # (19') is the tighter one
    make_controller(design, inputs, eta0=0.999 * inputs.eta0_max)
    with pytest.raises(DesignError, match=r"at or above the learning-rate bound \(19\) eta0_max = "):
        make_controller(design, inputs, eta0=1.001 * inputs.eta0_max)
    # Admitted by the paper's bound, not by the generalised one.
    with pytest.raises(DesignError, match="at or above"):
        make_controller(design, inputs, eta0=0.5 * (inputs.eta0_max + design.eta0_max))


def test_controller_output_says_what_u_is_and_the_commands_agree():
    frame, design = design_for("hex_x")
    command_map = MotorCommandMap.for_frame(frame)
    paper = make_controller(design, allocator="pseudo_inverse")
    thrust = make_controller(design, thrust_inputs(design, frame), allocator="pseudo_inverse")
    x, r = np.array([0.02, -0.01, 0.03]), np.array([0.1, 0.0, -0.05])
    about, absolute = paper.step(x, r), thrust.step(x, r)
    assert about.speeds is SquaredSpeeds.ABOUT_HOVER and absolute.speeds is SquaredSpeeds.ABSOLUTE
    assert about.v_d.shape == (3,) and absolute.v_d.shape == (4,)
    # Same moments and the hover thrust: the same squared speeds, so the same normalised commands.
    c_about = command_map.to_normalised(about.u, np.empty(6), about.speeds)
    c_absolute = command_map.to_normalised(absolute.u, np.empty(6), absolute.speeds)
    assert_allclose(c_absolute, c_about, rtol=1e-12)
    assert_allclose(command_map.about_hover(absolute.u, absolute.speeds), about.u, rtol=1e-9, atol=1e-6)
    low, high = command_map.limits(SquaredSpeeds.ABSOLUTE)
    assert np.all(low == 0.0) and np.all(high == 838.0**2)


def scenario_text_mapping(**changes):
    mapping = {
        "vehicle": "paper_hexacopter", "model": "linear", "rate_hz": 10, "duration_s": 5,
        "reference_model": {"continuous_A": PAPER_A_C.tolist()},
        "reference": {"type": "constant", "value_deg_s": [5, 5, 5]},
        "adaptation": {"eta0": "max"},
    }
    mapping.update(changes)
    return mapping


def test_scenario_selects_allocators_by_name():
    default = scenario_from_mapping(scenario_text_mapping())
    assert default.allocator_name == "adaptive" and default.allocation.axes == "moments"
    disabled = scenario_from_mapping(scenario_text_mapping(adaptation={"enabled": False}))
    assert disabled.allocator_name == "pseudo_inverse"
    controller = disabled.controller(disabled.design())
    assert controller.allocator.learning_rate == 0.0
    explicit = scenario_from_mapping(scenario_text_mapping(allocation={"allocator": "pseudo_inverse",
                                                                       "axes": "moments_and_thrust"}))
    assert explicit.allocator_name == "pseudo_inverse"
    assert explicit.controller(explicit.design()).theta_hat.shape == (6, 4)
    # A file that says adaptive and disabled at once contradicts itself.
    with pytest.raises(ConfigError, match=r"scenario\.allocation\.allocator: 'adaptive' contradicts "
                                          r"scenario\.adaptation\.enabled: false"):
        scenario_from_mapping(scenario_text_mapping(allocation={"allocator": "adaptive"},
                                                    adaptation={"enabled": False}))
    with pytest.raises(ConfigError, match=r"scenario\.allocation\.axes"):
        scenario_from_mapping(scenario_text_mapping(allocation={"axes": "thrust"}))
    with pytest.raises(ConfigError, match=r"scenario\.allocation\.allocator"):
        scenario_from_mapping(scenario_text_mapping(allocation={"allocator": "lqr"}))
    with pytest.raises(ConfigError, match=r"scenario\.allocation"):
        scenario_from_mapping(scenario_text_mapping(allocation={"axis": "moments"}))


def test_adaptation_enabled_false_on_a_loaded_scenario_still_selects_the_baseline():
    scenario = load_scenario("square_fault")
    baseline = dataclasses.replace(scenario, adaptation=dataclasses.replace(scenario.adaptation, enabled=False))
    assert baseline.allocator_name == "pseudo_inverse"
    assert np.all(baseline.controller(baseline.design()).theta_hat == 0.0)
