"""Autopilot outputs: one file per autopilot behind :class:`base.AutopilotOutput`.

- ``px4_actuator_control``  SET_ACTUATOR_CONTROL_TARGET (#139): PX4 <= 1.13, the SITL stub
- ``ardupilot_lua``         AAC_MIX factor tables for ArduPilot's scripted matrix (Lua bridge)

Chosen by the config key ``output`` (``companion run --output NAME``). Adding an
autopilot is one new file with a ``build(config, scenario, design)`` and one line in
:data:`OUTPUTS`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from mixers.design import Design
from mixers.scenario import Scenario

from . import ardupilot_lua, px4_actuator_control
from .base import AutopilotOutput

if TYPE_CHECKING:
    from ..config import ServiceConfig

#: config ``output`` value -> build(config, scenario, design)
OUTPUTS: dict[str, Callable[[ServiceConfig, Scenario, Design], AutopilotOutput]] = {
    px4_actuator_control.Px4ActuatorControl.name: px4_actuator_control.build,
    ardupilot_lua.ArdupilotLua.name: ardupilot_lua.build,
}
OUTPUT_NAMES = tuple(OUTPUTS)
DEFAULT_OUTPUT = px4_actuator_control.Px4ActuatorControl.name


def make_output(config: ServiceConfig, scenario: Scenario, design: Design) -> AutopilotOutput:
    """The output named by ``config.output``, built for ``scenario``."""
    return OUTPUTS[config.output](config, scenario, design)


def known_sample_rate(config: ServiceConfig) -> tuple[float, str] | None:
    """The rate (Hz) samples come at when it is known before the start, and where that is said."""
    if config.sample_rate_hz is not None:
        return config.sample_rate_hz, "config sample_rate_hz"
    if config.output == ardupilot_lua.ArdupilotLua.name:
        return ardupilot_lua.BRIDGE_SAMPLE_RATE_HZ, "the ArduPilot bridge sends AAC_SAMP at its tick"
    return None
