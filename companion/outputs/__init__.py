"""Autopilot outputs: one file per autopilot behind :class:`base.AutopilotOutput` (docs/outputs.md).

- ``px4_actuator_control``  SET_ACTUATOR_CONTROL_TARGET (#139): PX4 <= 1.13, the SITL stub
- ``ardupilot_lua``         AAC_MIX factor tables for ArduPilot's scripted matrix (Lua bridge)
- ``px4_dds``               ActuatorMotors over uXRCE-DDS: PX4 1.15+ in offboard direct_actuator

Chosen by the config key ``output`` (``companion run --output NAME``). Adding an autopilot is
one new file with a ``build(config, scenario, design)`` and one :class:`OutputEntry` in
:data:`OUTPUTS`; the CLI help, config validation and replay read this registry.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from mixers.design import Design
from mixers.scenario import Scenario

from . import ardupilot_lua, px4_actuator_control, px4_dds
from .base import AutopilotOutput

if TYPE_CHECKING:
    from ..config import ServiceConfig

#: What replay reads: a MAVLink .tlog, or a DDS record file (:mod:`ddsio.record`).
LOG_TLOG = "tlog"
LOG_DDS_RECORD = "dds-record"


@dataclass(frozen=True, kw_only=True, slots=True)
class OutputEntry:
    """One registered output.

    Attributes
    ----------
    build : callable
        ``build(config, scenario, design)``: the output for a scenario (checks its learning rate).
    summary : str
        One line for ``companion run --help`` and docs/outputs.md.
    keys : tuple of str
        Config keys only some outputs read that this one reads (validation refuses the others'
        keys, :func:`companion.config.check_output_keys`).
    log : str
        What replay reads for it: :data:`LOG_TLOG` or :data:`LOG_DDS_RECORD`.
    link : callable or None
        ``link(service)``: the output's own link to the autopilot, an object with ``async run()``
        and ``send(message)``, for an output whose samples and commands do not travel on the
        MAVLink link; None for one whose do.
    """

    build: Callable[[ServiceConfig, Scenario, Design], AutopilotOutput]
    summary: str
    keys: tuple[str, ...] = ()
    log: str = LOG_TLOG
    link: Callable[[Any], Any] | None = None


#: config ``output`` value -> its entry; the first is the default.
OUTPUTS: dict[str, OutputEntry] = {
    px4_actuator_control.Px4ActuatorControl.name: OutputEntry(
        build=px4_actuator_control.build,
        summary="SET_ACTUATOR_CONTROL_TARGET #139: PX4 <= 1.13 with a pass-through mixer, the SITL stub",
        keys=("telemetry", "actuator_group", "reference_source", "max_command_rate_deg_s", "operators")),
    ardupilot_lua.ArdupilotLua.name: OutputEntry(
        build=ardupilot_lua.build,
        summary="AAC_MIX factor tables for the ArduPilot 4.x Lua bridge (companion bridge ardupilot)"),
    px4_dds.Px4Dds.name: OutputEntry(
        build=px4_dds.build,
        summary="ActuatorMotors over uXRCE-DDS: PX4 1.15-1.18 in offboard direct_actuator, the companion "
                "flying attitude and thrust (optional extra dds)",
        keys=("px4_dds", "operators"), log=LOG_DDS_RECORD, link=px4_dds.open_link),
}
OUTPUT_NAMES = tuple(OUTPUTS)
DEFAULT_OUTPUT = OUTPUT_NAMES[0]


def make_output(config: ServiceConfig, scenario: Scenario, design: Design) -> AutopilotOutput:
    """The output named by ``config.output``, built for ``scenario`` (after refusing another output's keys)."""
    from ..config import check_output_keys  # config imports this package

    check_output_keys(config)
    return OUTPUTS[config.output].build(config, scenario, design)


def outputs_help() -> str:
    """``NAME = summary`` for every output, for the CLI's help."""
    return "; ".join(f"{name} = {entry.summary}" for name, entry in OUTPUTS.items())


def known_sample_rate(config: ServiceConfig) -> tuple[float, str] | None:
    """The rate (Hz) samples come at when it is known before the start, and where that is said."""
    if config.sample_rate_hz is not None:
        return config.sample_rate_hz, "config sample_rate_hz"
    if config.output == ardupilot_lua.ArdupilotLua.name:
        return ardupilot_lua.BRIDGE_SAMPLE_RATE_HZ, "the ArduPilot bridge sends AAC_SAMP at its tick"
    return None
