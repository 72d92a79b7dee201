"""companion bridge ardupilot --install DIR: the rendered script, the parameters, bad input."""

import re

import numpy as np
import pytest
import yaml

from companion.bridge.ardupilot.install import PLACEHOLDER, render_script, script_template
from mixers.ardupilot import nominal_factor_table
from mixers.geometry import load_frame


def _table_from_script(text: str) -> np.ndarray:
    line = next(line for line in text.splitlines() if line.startswith("local NOMINAL = {frame"))
    columns = [re.search(rf"{axis} = \{{([^}}]*)\}}", line).group(1) for axis in ("roll", "pitch", "yaw", "throttle")]
    return np.array([[float(v) for v in c.split(",")] for c in columns]).T


def test_install_writes_the_frames_nominal_table_and_prints_the_parameters(run_cli, tmp_path):
    result = run_cli("companion", "bridge", "ardupilot", "--install", str(tmp_path / "scripts"), "--frame", "octo_x")
    assert result.returncode == 0, result.stderr
    text = (tmp_path / "scripts" / "aac_bridge.lua").read_text(encoding="utf-8")
    assert PLACEHOLDER not in text and text.count("local NOMINAL = ") == 1
    np.testing.assert_array_equal(_table_from_script(text), nominal_factor_table(load_frame("octo_x")))
    assert text == render_script(load_frame("octo_x"))
    for parameter in ("FRAME_CLASS 17", "SCR_ENABLE 1", "SCR_HEAP_SIZE 100000", "SERVOi_FUNCTION 32+i for i = 1..8"):
        assert parameter in result.stdout
    assert [p.name for p in (tmp_path / "scripts").iterdir()] == ["aac_bridge.lua"]  # no temporary left


def test_install_takes_the_scenarios_frame(run_cli, tmp_path):
    result = run_cli("companion", "bridge", "ardupilot", "--install", str(tmp_path),
                     "--scenario", "ardupilot_hex_fault")
    assert result.returncode == 0, result.stderr
    assert "(hex_x, 6 motors" in result.stdout


@pytest.mark.parametrize(("args", "message"), [
    (["--frame", "no_such_frame"], "frame 'no_such_frame': no such shipped frame"),
    (["--scenario", "no_such_scenario"], "no_such_scenario"),
])
def test_bad_frame_or_scenario_is_one_line_and_exit_2(run_cli, tmp_path, args, message):
    result = run_cli("companion", "bridge", "ardupilot", "--install", str(tmp_path / "s"), *args)
    assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "s" / "aac_bridge.lua").exists()


def test_install_into_a_file_is_refused(run_cli, tmp_path):
    target = tmp_path / "file"
    target.write_text("x", encoding="utf-8")
    result = run_cli("companion", "bridge", "ardupilot", "--install", str(target))
    assert result.returncode == 2 and f"--install {target}: exists and is not a directory" in result.stderr


def test_more_motors_than_arducopter_supports_are_refused(run_cli, tmp_path):
    rotors = [{"azimuth_deg": 360.0 * i / 14, "spin": "ccw" if i % 2 else "cw"} for i in range(14)]
    frame = {"name": "tetradeca", "inertia_kg_m2": [0.1, 0.1, 0.2], "mass_kg": 3.0, "arm_length_m": 0.5,
             "thrust_coefficient": 8.5e-6, "drag_coefficient": 1.4e-7, "max_rotor_speed_rad_s": 838.0,
             "motor_time_constant_s": 0.025, "rotors": rotors}
    path = tmp_path / "tetradeca.yaml"
    path.write_text(yaml.safe_dump(frame), encoding="utf-8")
    result = run_cli("companion", "bridge", "ardupilot", "--install", str(tmp_path / "s"), "--frame", str(path))
    assert result.returncode == 2
    assert "frame 'tetradeca': 14 motors, the ArduPilot bridge supports at most 12" in result.stderr


def test_the_template_holds_the_placeholder_once():
    assert script_template().count(PLACEHOLDER) == 1
