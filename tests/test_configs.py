"""The example configs in configs/: each loads, names a scenario that resolves and a link URL that parses."""

import textwrap
from configparser import ConfigParser
from pathlib import Path

import pytest
import yaml

import companion.config
from companion.config import load_config
from companion.loop import service_design
from mavio.url import parse_url
from mixers.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
UNIT = REPO / "deploy" / "systemd" / "companion.service"
NAMES = ("routed.yaml", "serial.yaml", "sitl.yaml")


def _key_tree(mapping: dict) -> dict:
    return {k: _key_tree(v) if isinstance(v, dict) else None for k, v in mapping.items()}


def _documented_keys() -> dict:
    """Every key of the config format, from the example in companion/config.py's docstring (the contract)."""
    block = companion.config.__doc__.split("::", 1)[1]
    return _key_tree(yaml.safe_load(textwrap.dedent(block)))


def test_the_three_configs_exist():
    assert sorted(p.name for p in CONFIGS.glob("*.yaml")) == sorted(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_config_loads_and_resolves(name):
    path = CONFIGS / name
    config = load_config(path)
    load_scenario(config.scenario)  # raises if the config's scenario does not resolve
    parse_url(config.connect)
    assert config.component_id == 191  # MAV_COMP_ID_ONBOARD_COMPUTER (docs/reference.md section 4)


@pytest.mark.parametrize("name", NAMES)
def test_learning_rate_respects_the_bound_for_the_envelope_flown(name):
    # The service recomputes the bound (19) for its command envelope (the scenario's reference,
    # or max_command_rate_deg_s for live commands); a fixed eta0 with a larger envelope can
    # diverge (docs/reference.md section 1). Only the paper's own 0.11 % excess, overridden, passes.
    config = load_config(CONFIGS / name)
    scenario = load_scenario(config.scenario)
    design = service_design(config, scenario)
    eta0 = scenario.learning_rate(design)
    assert 0.0 < eta0
    if scenario.adaptation.eta0_override:
        assert eta0 <= 1.002 * design.eta0_max, f"eta0 {eta0:.6g} vs bound {design.eta0_max:.6g}"
    else:
        assert eta0 < design.eta0_max


@pytest.mark.parametrize("name", NAMES)
def test_config_spells_out_every_key(name):
    # The examples double as templates: every key of the contract, none missing, none extra.
    written = _key_tree(yaml.safe_load((CONFIGS / name).read_text()))
    assert written == _documented_keys()


def test_sitl_config_listens_where_the_stub_sends():
    config = load_config(CONFIGS / "sitl.yaml")
    address = parse_url(config.connect)
    assert (address.scheme, address.port) == ("udpin", 14540)
    assert config.telemetry == "attitude"
    assert config.reference_source == "scenario"
    assert config.checkpoint.path is None, "SITL runs start from theta_hat = 0"


def test_serial_config_is_a_real_vehicle_behind_systemd():
    config = load_config(CONFIGS / "serial.yaml")
    address = parse_url(config.connect)
    assert (address.scheme, address.device, address.baud) == ("serial", "/dev/ttyAMA0", 921600)
    assert config.telemetry in ("highres_imu", "attitude")
    assert config.autopilot.system_id is not None
    # Writable paths under ProtectSystem=strict are exactly the unit's State/LogsDirectory.
    unit = ConfigParser(strict=False, interpolation=None, delimiters=("=",))
    unit.optionxform = str
    unit.read_string(UNIT.read_text())
    state = Path("/var/lib") / unit["Service"]["StateDirectory"]
    logs = Path("/var/log") / unit["Service"]["LogsDirectory"]
    assert config.checkpoint.path is not None and config.checkpoint.path.parent == state
    assert config.tlog is not None and config.tlog.parent == logs
    assert config.checkpoint.path.suffix == ".json"  # companion/checkpoint.py writes JSON


def test_routed_config_names_its_autopilot():
    config = load_config(CONFIGS / "routed.yaml")
    address = parse_url(config.connect)
    assert (address.scheme, address.port) == ("udpin", 14541)
    # Behind a router other systems (MAVProxy is 255) send HEARTBEATs too.
    assert config.autopilot.system_id == 1
    assert config.autopilot.component_id == 1


def test_relative_scenario_path_is_relative_to_the_config(tmp_path):
    # What the serial.yaml comment tells users to do with their own vehicle's scenario.
    (tmp_path / "vehicle.yaml").write_text((REPO / "scenarios" / "paper.yaml").read_text())
    text = (CONFIGS / "serial.yaml").read_text().replace("scenario: sine\n", "scenario: vehicle.yaml\n", 1)
    assert "scenario: vehicle.yaml" in text
    (tmp_path / "config.yaml").write_text(text)
    config = load_config(tmp_path / "config.yaml")
    assert Path(config.scenario) == tmp_path / "vehicle.yaml"
    assert load_scenario(config.scenario).rate_hz == 10
