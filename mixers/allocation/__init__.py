"""Allocators: virtual command v (n) -> actuator command u (l).

Every allocator implements :class:`~mixers.allocation.base.Allocator`; a new
algorithm is a new module here, never a branch in an old one.
"""

from .adaptive import AdaptiveAllocator
from .base import Allocator
from .pseudo_inverse import PseudoInverseAllocator

__all__ = ["AdaptiveAllocator", "Allocator", "PseudoInverseAllocator"]
