"""Allocators by name: the one table a scenario's ``allocation.allocator`` is looked up in.

Adding an allocator is one new module in this package and one line in :data:`ALLOCATORS`;
nothing outside the allocator asks what kind it is (callers use the :class:`Allocator`
protocol, e.g. :attr:`Allocator.learning_rate`, 0 for a static allocator).

Every factory gets the same :class:`AllocatorRequest`: the rate design, the virtual inputs
(moments, or moments and thrust, :mod:`mixers.virtual_inputs`) and the learning options, which
a static allocator ignores.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ..design import Design, check_learning_rate
from ..errors import DesignError
from ..geometry import Frame
from ..virtual_inputs import VirtualInputs
from .adaptive import AdaptiveAllocator
from .ardupilot_matrix import ArduPilotMatrixAllocator
from .base import Allocator
from .learning import FilteredLearning
from .noise_robust import NoiseRobustness
from .pseudo_inverse import PseudoInverseAllocator
from .px4_mixer import Px4Allocator
from .wls import LmsSettings, WlsAllocator


@dataclass(frozen=True, kw_only=True, slots=True)
class AllocatorRequest:
    """What an allocator factory is given.

    Attributes
    ----------
    design : Design          rate design (B, A_r, P, ...)
    inputs : VirtualInputs   M_v, the moment rows M and the bound (19) or (19') for eta0
    eta0 : float or None     learning rate (None: not given; an adaptive allocator refuses it)
    eta0_override : bool     admit eta0 at or slightly above the bound (logged by the caller)
    frame : Frame or None    geometry, for an autopilot's allocator that builds its own effectiveness (PX4's)
    u_min, u_max : (l,) or None  motor limits on u, for an allocator that desaturates itself
    theta_bound : float or None  projection radius for theta_hat (Frobenius norm)
    learning : NoiseRobustness, FilteredLearning or None  the learning rule (:mod:`mixers.allocation.learning`):
                   windowed (10w)/(10l), filtered (10f); None or plain: the one-step law (10)
    """

    design: Design
    inputs: VirtualInputs
    frame: Frame | None = None
    u_min: np.ndarray | None = None
    u_max: np.ndarray | None = None
    eta0: float | None = None
    eta0_override: bool = False
    theta_bound: float | None = None
    learning: NoiseRobustness | FilteredLearning | None = None


def _pseudo_inverse(request: AllocatorRequest) -> Allocator:
    return PseudoInverseAllocator(request.inputs.M_v)


def _adaptive(request: AllocatorRequest) -> Allocator:
    if request.eta0 is None:
        raise DesignError("eta0: required for the adaptive allocator")
    check_learning_rate(request.eta0, request.inputs.eta0_max, override=request.eta0_override)
    inputs = request.inputs
    return AdaptiveAllocator(inputs.M_v, M=inputs.M, B=inputs.B, eta0=request.eta0, theta_bound=request.theta_bound,
                             learning=request.learning)


def _frame(request: AllocatorRequest, name: str) -> Frame:
    if request.frame is None:
        raise DesignError(f"allocation.allocator: '{name}' builds its own effectiveness and needs the frame")
    return request.frame


def _px4(request: AllocatorRequest) -> Allocator:
    return Px4Allocator(request.inputs, _frame(request, "px4"), u_min=request.u_min, u_max=request.u_max)


def _ardupilot(request: AllocatorRequest) -> Allocator:
    return ArduPilotMatrixAllocator(request.inputs, _frame(request, "ardupilot"))


def _wls(request: AllocatorRequest) -> Allocator:
    return WlsAllocator(request.inputs, _frame(request, "wls"), u_min=request.u_min, u_max=request.u_max)


def _wls_lms(request: AllocatorRequest) -> Allocator:
    return WlsAllocator(request.inputs, _frame(request, "wls_lms"), u_min=request.u_min, u_max=request.u_max,
                        lms=LmsSettings(), dt_s=request.design.period_s)


#: Allocator factories by the name a scenario gives under ``allocation.allocator``: the paper's
#: (``pseudo_inverse``, ``adaptive``) and the autopilots' (``px4``: PX4's sequential desaturation;
#: ``ardupilot``: AP_MotorsMatrix; ``wls``, ``wls_lms``: Paparazzi's WLS priority allocation, the second
#: with INDI's LMS effectiveness estimate).
ALLOCATORS: Mapping[str, Callable[[AllocatorRequest], Allocator]] = MappingProxyType({
    "pseudo_inverse": _pseudo_inverse,
    "adaptive": _adaptive,
    "px4": _px4,
    "ardupilot": _ardupilot,
    "wls": _wls,
    "wls_lms": _wls_lms,
})


def build_allocator(name: str, request: AllocatorRequest) -> Allocator:
    """The allocator registered as ``name``, built for ``request``."""
    try:
        factory = ALLOCATORS[name]
    except KeyError:
        raise DesignError(f"allocation.allocator: expected one of {', '.join(ALLOCATORS)}, found {name!r}") from None
    return factory(request)
