"""Feedback laws by name: the one table a scenario's ``controller.feedback`` is looked up in.

Adding a law is one new module in this package and one line in :data:`FEEDBACK_LAWS`; nothing
outside the law asks what kind it is. Each entry names the allocator its autopilot flies it with
(``px4_rate`` -> ``px4``, ``ardupilot_rate`` -> ``ardupilot``, ``indi`` and ``indi_on_demand`` -> ``wls``, the paper's
``reference_model`` -> ``adaptive``), so naming only the feedback flies the autopilot as it is.

Every factory gets the same :class:`FeedbackRequest`: the rate design, the frame, the control rate
and the law's own parameters under their autopilot names (``MC_ROLLRATE_P`` for PX4's,
``ATC_RAT_RLL_P`` for ArduPilot's, ``STABILIZATION_INDI_REF_RATE_P`` for Paparazzi's INDI), which
override its defaults.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from ..allocation.ardupilot_matrix import ardupilot_torque_units
from ..allocation.px4_mixer import px4_mix
from ..design import Design
from ..errors import DesignError
from ..geometry import Frame
from .ardupilot_rate import ARDUPILOT_RATE_DEFAULTS, ArduPilotRateFeedback, ardupilot_rate_gains
from .base import FeedbackLaw
from .indi import INDI_DEFAULTS, IndiFeedback, indi_parameters
from .indi_on_demand import INDI_ON_DEMAND_DEFAULTS, IndiOnDemandFeedback, check_indi_on_demand, indi_on_demand
from .px4_rate import PX4_RATE_DEFAULTS, Px4RateFeedback, px4_rate_parameters
from .reference_model import ReferenceModelFeedback


@dataclass(frozen=True, kw_only=True, slots=True)
class FeedbackRequest:
    """What a feedback-law factory is given.

    Attributes
    ----------
    design : Design      rate design at the control rate (B = dt J^-1, the reference model, P)
    frame : Frame        geometry, inertia, motor lag, motor limits
    parameters : mapping  the law's parameters by their autopilot names, overriding its defaults
    shape : tuple         leading member axes (a batch)
    """

    design: Design
    frame: Frame
    parameters: Mapping[str, float] = field(default_factory=dict)
    shape: tuple[int, ...] = ()


def _no_values(parameters: Mapping[str, float], frame: Frame) -> None:
    """A law without parameters has no values to check."""


@dataclass(frozen=True, kw_only=True, slots=True)
class FeedbackEntry:
    """A registered law: its factory, its parameters with their defaults (the names a scenario may set),
    the allocator its autopilot flies it with (used when a scenario names no ``allocation.allocator``) and the
    check of its parameters' values for a frame (raises DesignError naming ``controller.parameters.NAME``)."""

    build: Callable[[FeedbackRequest], FeedbackLaw]
    defaults: Mapping[str, float]
    allocator: str
    check_values: Callable[[Mapping[str, float], Frame], object] = _no_values


def _reference_model(request: FeedbackRequest) -> FeedbackLaw:
    return ReferenceModelFeedback(request.design, request.shape)


def _px4_rate(request: FeedbackRequest) -> FeedbackLaw:
    return Px4RateFeedback(request.design, px4_mix(request.frame).torque_units_Nm,
                           px4_rate_parameters(request.parameters), request.shape)


def _ardupilot_rate(request: FeedbackRequest) -> FeedbackLaw:
    return ArduPilotRateFeedback(request.design, ardupilot_torque_units(request.frame),
                                 ardupilot_rate_gains(request.parameters), request.shape)


def _indi(request: FeedbackRequest) -> FeedbackLaw:
    return IndiFeedback(request.design, request.frame, indi_parameters(request.parameters, request.frame),
                        request.shape)


def _indi_on_demand(request: FeedbackRequest) -> FeedbackLaw:
    return indi_on_demand(request.design, request.frame, px4_mix(request.frame).torque_units_Nm,
                          request.parameters, request.shape)


#: Feedback laws by the name a scenario gives under ``controller.feedback``.
FEEDBACK_LAWS: Mapping[str, FeedbackEntry] = MappingProxyType({
    ReferenceModelFeedback.name: FeedbackEntry(build=_reference_model, defaults=MappingProxyType({}),
                                               allocator="adaptive"),
    Px4RateFeedback.name: FeedbackEntry(build=_px4_rate, defaults=PX4_RATE_DEFAULTS, allocator="px4",
                                        check_values=lambda parameters, frame: px4_rate_parameters(parameters)),
    ArduPilotRateFeedback.name: FeedbackEntry(build=_ardupilot_rate, defaults=ARDUPILOT_RATE_DEFAULTS,
                                              allocator="ardupilot",
                                              check_values=lambda parameters, frame: ardupilot_rate_gains(parameters)),
    IndiFeedback.name: FeedbackEntry(build=_indi, defaults=INDI_DEFAULTS, allocator="wls",
                                     check_values=indi_parameters),
    IndiOnDemandFeedback.name: FeedbackEntry(build=_indi_on_demand, defaults=INDI_ON_DEMAND_DEFAULTS,
                                             allocator="wls", check_values=check_indi_on_demand),
})

DEFAULT_FEEDBACK = ReferenceModelFeedback.name


def check_parameters(name: str, parameters: Mapping[str, float], where: str = "controller.parameters",
                     frame: Frame | None = None) -> None:
    """Refuse a parameter the law ``name`` does not have (the message lists the ones it has) and, given the
    ``frame``, a value it does not take, before anything is built (a scenario file's errors name it)."""
    entry = _entry(name)
    for key in parameters:
        if key not in entry.defaults:
            known = ", ".join(entry.defaults) or "none"
            raise DesignError(f"{where}.{key}: not a parameter of feedback '{name}' (known: {known})")
    if frame is None:
        return
    try:
        entry.check_values(parameters, frame)
    except DesignError as exc:  # the laws name their parameters controller.parameters.NAME
        raise DesignError(str(exc).replace("controller.parameters.", f"{where}.", 1)) from None


def build_feedback(name: str, request: FeedbackRequest) -> FeedbackLaw:
    """The law registered as ``name``, built for ``request``."""
    check_parameters(name, request.parameters)
    return _entry(name).build(request)


def _entry(name: str) -> FeedbackEntry:
    try:
        return FEEDBACK_LAWS[name]
    except KeyError:
        raise DesignError(f"controller.feedback: expected one of {', '.join(FEEDBACK_LAWS)}, found {name!r}") from None
