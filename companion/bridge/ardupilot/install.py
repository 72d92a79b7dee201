"""``companion bridge ardupilot --install DIR``: write the Lua bridge for a frame and say how to enable it.

The script ``aac_bridge.lua`` ships as package data with one placeholder line; installing it
replaces that line with the frame's nominal factor table
(:func:`mixers.ardupilot.nominal_factor_table`, motors in frame-file order, motor ``i`` on
ArduPilot output ``i``) and writes the result into ArduPilot's scripts directory (temporary
file, then rename: never half a script).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from mixers.ardupilot import nominal_factor_table
from mixers.errors import ConfigError
from mixers.geometry import Frame

from ...atomic import write_atomic

__all__ = [
    "PLACEHOLDER",
    "SCRIPT_NAME",
    "SCR_HEAP_SIZE",
    "install_script",
    "parameter_lines",
    "render_script",
    "script_template",
]

SCRIPT_NAME = "aac_bridge.lua"
PLACEHOLDER = "local NOMINAL = nil -- @AAC_NOMINAL_TABLE@ (replaced by the install command)"
#: Script motor limit (AP_MOTORS_MAX_NUM_MOTORS).
MAX_MOTORS = 12
#: Heap to ask for (bytes): ArduPilot's default is 43 kB on most boards; the bridge with a
#: 12-motor table held well under 64 kB in the emulator's 64-bit Lua (32-bit Lua needs less).
SCR_HEAP_SIZE = 100000


def script_template() -> str:
    """The shipped script text, placeholder included."""
    return (resources.files(__package__) / SCRIPT_NAME).read_text(encoding="utf-8")


def _lua_numbers(values: np.ndarray) -> str:
    return "{" + ", ".join(repr(float(v)) for v in values) + "}"


def render_script(frame: Frame) -> str:
    """The script with ``frame``'s nominal factor table in place of the placeholder.

    Raises
    ------
    ConfigError
        The frame has more motors than the script supports.
    """
    if frame.motor_count > MAX_MOTORS:
        raise ConfigError(
            f"frame '{frame.name}': {frame.motor_count} motors, the ArduPilot bridge supports at most {MAX_MOTORS}"
        )
    table = nominal_factor_table(frame)
    columns = ", ".join(f"{axis} = {_lua_numbers(table[:, i])}" for i, axis in
                        enumerate(("roll", "pitch", "yaw", "throttle")))
    line = f"local NOMINAL = {{frame = {frame.name!r}, {columns}}} -- written by companion bridge ardupilot --install"
    template = script_template()
    if template.count(PLACEHOLDER) != 1:
        raise RuntimeError(f"{SCRIPT_NAME}: the nominal-table placeholder is missing from the packaged script")
    return template.replace(PLACEHOLDER, line.replace("'", '"'))


def install_script(directory: Path, frame: Frame) -> Path:
    """Write the rendered script into ``directory`` (created if missing); returns its path."""
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise ConfigError(f"--install {directory}: exists and is not a directory")
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / SCRIPT_NAME
    write_atomic(path, render_script(frame))
    return path


def parameter_lines(frame: Frame) -> list[str]:
    """The ArduPilot parameters to set, one ``NAME VALUE  # why`` line each."""
    return [
        "FRAME_CLASS 17        # dynamic scripting matrix: the script defines the motors",
        "SCR_ENABLE 1          # Lua scripting on (reboot after setting it)",
        f"SCR_HEAP_SIZE {SCR_HEAP_SIZE}  # room for the bridge beside other scripts",
        "SCR_VM_I_COUNT 10000  # default instruction budget; the bridge stays below it",
        f"SERVOi_FUNCTION 32+i for i = 1..{frame.motor_count}  # Motor{{i}} on output i, the frame file's rotor order",
        "SRn_* stream rates: none needed; the script sends AAC_SAMP itself at 100 Hz",
        "GCS_PID_MASK 7        # optional: PID_TUNING for roll, pitch, yaw (rate error on the ground station)",
    ]
