"""The personality's names for ArduPilot's rate loop and matrix mixer, whose one home is ``mixers``.

:class:`RatePid` and :class:`RateGains` (``AC_PID``) live in :mod:`mixers.feedback.ardupilot_rate`,
:func:`mix` and :class:`MixLimits` (``AP_MotorsMatrix::output_armed_stabilizing``) in
:mod:`mixers.allocation.ardupilot_matrix`, where the offline baselines fly the same code. This module
keeps the path the stub's callers and tests import them by; nothing is defined here.
"""

from __future__ import annotations

from mixers.allocation.ardupilot_matrix import MixLimits, mix
from mixers.feedback.ardupilot_rate import RateGains, RatePid

__all__ = ["MixLimits", "RateGains", "RatePid", "mix"]
