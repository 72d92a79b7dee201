"""Every registered feedback law keeps the FeedbackLaw protocol (mixers.feedback.registry)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.allocation import ALLOCATORS
from mixers.errors import DesignError
from mixers.feedback import FEEDBACK_LAWS, FeedbackLaw, FeedbackRequest, build_feedback
from mixers.feedback.registry import check_parameters

from ..conftest import rate_design

NEW_LAWS = ("px4_rate", "ardupilot_rate", "indi", "indi_on_demand")


def test_the_autopilot_laws_are_registered_with_their_allocators():
    assert {name: FEEDBACK_LAWS[name].allocator for name in FEEDBACK_LAWS} == {
        "reference_model": "adaptive", "px4_rate": "px4", "ardupilot_rate": "ardupilot", "indi": "wls",
        "indi_on_demand": "wls"}
    assert all(entry.allocator in ALLOCATORS for entry in FEEDBACK_LAWS.values())


@pytest.mark.parametrize("name", list(FEEDBACK_LAWS))
@pytest.mark.parametrize("shape", [(), (2,)])
def test_law_keeps_the_protocol(hex_x, name, shape):
    design = rate_design(hex_x)
    law = build_feedback(name, FeedbackRequest(design=design, frame=hex_x, shape=shape))
    assert isinstance(law, FeedbackLaw) and law.name == name
    check_parameters(name, FEEDBACK_LAWS[name].defaults)  # every default is a parameter it takes
    rng = np.random.default_rng(0)
    xs, rs = rng.normal(scale=0.1, size=(2, *shape, 3)), rng.normal(scale=0.1, size=(2, *shape, 3))
    out = np.empty((*shape, 3))
    first = law.step(xs[0], rs[0], out).copy()
    assert first.shape == (*shape, 3) and np.all(np.isfinite(first))
    x_copy = xs[0].copy()
    assert law.desired.shape == law.error.shape == (*shape, 3)
    law.observe(np.zeros((*shape, 3)))
    law.settle()
    law.settle()  # idempotent
    law.step(xs[1], rs[1], out)
    eps = law.prediction_error(np.empty((*shape, 3)))
    if name != "reference_model":  # the paper writes it as e(k+1) - A_r e(k), the same quantity
        expected = xs[1] - xs[0] - (design.B @ first[..., None])[..., 0]
        assert_allclose(eps, expected, rtol=1e-12, atol=1e-15)
    assert np.array_equal(xs[0], x_copy), "inputs are never modified"
    law.resync(xs[1])
    law.reset()
    assert_allclose(law.step(xs[0], rs[0], out), first, rtol=1e-15, atol=1e-17)  # reset: as new


@pytest.mark.parametrize("name", NEW_LAWS)
def test_parameters_are_checked_by_name(hex_x, name):
    with pytest.raises(DesignError, match=f"not a parameter of feedback '{name}'"):
        build_feedback(name, FeedbackRequest(design=rate_design(hex_x), frame=hex_x, parameters={"NOPE": 1.0}))


def test_a_parameter_reaches_the_law(hex_x):
    design = rate_design(hex_x)
    stock = build_feedback("px4_rate", FeedbackRequest(design=design, frame=hex_x))
    doubled = build_feedback("px4_rate", FeedbackRequest(design=design, frame=hex_x,
                                                         parameters={"MC_ROLLRATE_P": 0.3}))
    r = np.array([0.1, 0.0, 0.0])
    assert doubled.step(np.zeros(3), r, np.empty(3))[0] == pytest.approx(
        2.0 * stock.step(np.zeros(3), r, np.empty(3))[0], rel=1e-14)
