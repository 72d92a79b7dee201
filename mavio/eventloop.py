"""Run the programs' event loop: uvloop where it is installed (Linux, macOS), else asyncio.

uvloop's libuv-based loop cuts the per-datagram overhead of the receive and send
path: the SITL stub in lockstep over loopback UDP went from 44.5x to 52x real
time with it (an in-process lockstep benchmark since replaced by ``companion bench``),
and the companion answers from inside the same callbacks.
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from types import ModuleType
from typing import Any, TypeVar

uvloop: ModuleType | None
try:
    import uvloop
except ImportError:  # Windows: uvloop does not build there
    uvloop = None

T = TypeVar("T")


def run(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(main)`` on the fastest event loop available."""
    if uvloop is not None:
        return uvloop.run(main)
    return asyncio.run(main)
