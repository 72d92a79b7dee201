"""Allocators: virtual command v (n_v) -> actuator command u (l).

Every allocator implements :class:`~mixers.allocation.base.Allocator`; a new
algorithm is a new module here and one line in :data:`~mixers.allocation.registry.ALLOCATORS`,
never a branch in an old one. Build one by name with
:func:`~mixers.allocation.registry.build_allocator` (or a whole controller with
:func:`mixers.controller.make_controller`).
"""

from .adaptive import AdaptiveAllocator
from .ardupilot_matrix import ArduPilotMatrixAllocator
from .base import Allocator
from .noise_robust import NoiseRobustness
from .pseudo_inverse import PseudoInverseAllocator
from .px4_mixer import Px4Allocator
from .registry import ALLOCATORS, AllocatorRequest, build_allocator
from .wls import WlsAllocator

__all__ = ["ALLOCATORS", "AdaptiveAllocator", "Allocator", "AllocatorRequest", "ArduPilotMatrixAllocator",
           "NoiseRobustness", "PseudoInverseAllocator", "Px4Allocator", "WlsAllocator", "build_allocator"]
