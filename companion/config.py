"""Service configuration: deployment settings loaded once at start-up.

A scenario alone is enough to fly (vehicle, rates, reference, adaptation); a
config file adds deployment settings; command-line flags override both. Every
key, with its unit and default (degrees only in keys ending ``_deg_s``)::

    scenario: paper                  # scenario name or path (relative to this file)
    connect: udpin://0.0.0.0:14540   # link to the autopilot (mavio URL syntax)
    output: px4-actuator-control     # px4-actuator-control (#139) | ardupilot-lua (Lua bridge)
    component_id: 191                # MAV_COMP_ID_ONBOARD_COMPUTER
    system_id: null                  # null: the autopilot's system id once seen
    autopilot:
      system_id: 1                   # MAV_SYS_ID of the autopilot; null (first heartbeat seen) only with signing
      component_id: 1
    telemetry: attitude              # px4-actuator-control samples: attitude (#30) | highres_imu (#105)
    sample_rate_hz: null             # the rate the autopilot sends samples at, when known before the start:
                                     #   rate_hz must equal it (else exit 2); null: the ArduPilot bridge's
                                     #   100 Hz tick for ardupilot-lua, else only measured from the stream
    reference_source: scenario       # scenario | mavlink (SET_ATTITUDE_TARGET body rates)
    max_command_rate_deg_s: 30       # envelope of live commands, for the bound (19)
    actuator_group: 0                # SET_ACTUATOR_CONTROL_TARGET.group_mlx
    operators: []                    # senders whose SET_ATTITUDE_TARGET counts (with signing required:
                                     #   any signed sender), e.g. [{system_id: 255, component_id: 190}]
    safety:
      stale_after_periods: 5         # no valid sample for this many periods -> stop, freeze
      max_plausible_rate_deg_s: 2000 # samples beyond this are skipped and counted
      theta_bound: null              # projection radius for theta_hat (Frobenius); null: the scenario's,
                                     #   else 3 ||M^+||_F (mixers.safe_adaptation.default_theta_radius)
      prediction_margin: 2           # samples farther than this x the frame's one-step physical limit
                                     #   from the prediction A x + B M u are dropped and counted
      prediction_floor_deg_s: 3      # least gyro-noise allowance on that limit (the measured one when larger)
      resume_after_s: 1              # clean telemetry needed before adaptation resumes after a fall-back
                                     #   (doubled with each further trip of the same cause)
      rate_mismatch: redesign        # measured sample rate off rate_hz by > 10 %: redesign (for the measured
                                     #   rate) | refuse (no adaptation for the run)
      frozen_after_s: 0.25           # rates repeated bit for bit this long while the model predicts motion: the
                                     #   rate sensor is frozen, commands stop (the autopilot keeps control)
    health_rate_hz: 2                # NAMED_VALUE_FLOAT / DEBUG_VECT health telemetry; 0: none
    checkpoint:
      path: null                     # theta_hat checkpoint file; null: none
      interval_s: 10
    tlog: null                       # .tlog of every packet in and out; null: none
    health_file: null                # JSON state and counters, rewritten every second (container health checks)
    log_level: INFO
    reconnect: true                  # re-open a lost tcp/serial link (back-off 0.1 s doubling to 1 s);
                                     #   false: stop with exit code 1 when it is lost
    signing: null                    # MAVLink 2 signing, e.g. {key_file: /etc/companion/mav.key, require: true}
    #   key_file: 32 key bytes or a passphrase (sha256 as MAVProxy), mode 600 (mavio.signing)
    #   require: true                # refuse unsigned packets (false: accept them, sign ours)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavio.errors import LinkConfigError
from mavio.url import parse_url
from mixers.errors import ConfigError
from mixers.fields import Section, load_yaml_mapping

from .outputs import DEFAULT_OUTPUT, OUTPUT_NAMES

TELEMETRY_SOURCES = ("attitude", "highres_imu")
RATE_MISMATCH_ACTIONS = ("redesign", "refuse")
REFERENCE_SOURCES = ("scenario", "mavlink")
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
DEFAULT_CONNECT = "udpin://0.0.0.0:14540"


@dataclass(frozen=True, kw_only=True, slots=True)
class AutopilotSelector:
    system_id: int | None = 1
    component_id: int = 1


@dataclass(frozen=True, kw_only=True, slots=True)
class SafetyConfig:
    stale_after_periods: float = 5.0
    max_plausible_rate_rad_s: float = math.radians(2000.0)
    theta_bound: float | None = None
    prediction_margin: float = 2.0
    prediction_floor_rad_s: float = math.radians(3.0)
    resume_after_s: float = 1.0
    rate_mismatch: str = "redesign"
    frozen_after_s: float = 0.25


@dataclass(frozen=True, kw_only=True, slots=True)
class CheckpointConfig:
    path: Path | None = None
    interval_s: float = 10.0


@dataclass(frozen=True, kw_only=True, slots=True)
class SigningConfig:
    key_file: Path
    require: bool = True


@dataclass(frozen=True, kw_only=True, slots=True)
class ServiceConfig:
    scenario: str = "paper"
    connect: str = DEFAULT_CONNECT
    output: str = DEFAULT_OUTPUT
    component_id: int = 191
    system_id: int | None = None
    autopilot: AutopilotSelector = AutopilotSelector()
    telemetry: str = "attitude"
    sample_rate_hz: float | None = None
    reference_source: str = "scenario"
    max_command_rate_rad_s: float = math.radians(30.0)
    actuator_group: int = 0
    operators: tuple[tuple[int, int], ...] = ()
    safety: SafetyConfig = SafetyConfig()
    health_rate_hz: float = 2.0
    checkpoint: CheckpointConfig = CheckpointConfig()
    tlog: Path | None = None
    health_file: Path | None = None
    log_level: str = "INFO"
    reconnect: bool = True
    signing: SigningConfig | None = None

    def replace(self, **changes: Any) -> ServiceConfig:
        return dataclasses.replace(self, **changes)


def _path(value: Any, name: str, base_dir: Path | None) -> Path | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{name}: expected a file path, found {value!r}")
    path = Path(value)
    return path if path.is_absolute() or base_dir is None else base_dir / path


def check_connect(url: str, name: str = "connect") -> str:
    try:
        parse_url(url)
    except LinkConfigError as exc:
        raise ConfigError(f"{name}: {exc}") from exc
    return url


def config_from_mapping(mapping: dict, *, base_dir: Path | None = None, where: str = "config") -> ServiceConfig:
    """Validate a parsed config file; relative paths are relative to ``base_dir``."""
    s = Section(mapping, where)
    scenario = s.string("scenario", "paper")
    if base_dir is not None and scenario.endswith((".yaml", ".yml")) and (base_dir / scenario).is_file():
        scenario = str(base_dir / scenario)
    autopilot = s.section("autopilot", {})
    selector = AutopilotSelector(
        system_id=(None if autopilot.raw("system_id", 1) is None else  # null: allowed with signing only
                   autopilot.number("system_id", 1, integer=True, minimum=1, maximum=255)),
        component_id=autopilot.number("component_id", 1, integer=True, minimum=0, maximum=255),
    )
    autopilot.finish()
    safety = s.section("safety", {})
    safety_config = SafetyConfig(
        stale_after_periods=safety.number("stale_after_periods", 5.0, minimum=1.0),
        max_plausible_rate_rad_s=math.radians(safety.number("max_plausible_rate_deg_s", 2000.0, positive=True)),
        theta_bound=safety.number("theta_bound", None, positive=True),
        prediction_margin=safety.number("prediction_margin", 2.0, minimum=1.0, maximum=1e6),
        prediction_floor_rad_s=math.radians(safety.number("prediction_floor_deg_s", 3.0, minimum=0.0,
                                                          maximum=1e6)),
        resume_after_s=safety.number("resume_after_s", 1.0, positive=True, maximum=3600.0),
        rate_mismatch=safety.string("rate_mismatch", "redesign", choices=RATE_MISMATCH_ACTIONS),
        frozen_after_s=safety.number("frozen_after_s", 0.25, positive=True, maximum=60.0),
    )
    safety.finish()
    checkpoint = s.section("checkpoint", {})
    checkpoint_config = CheckpointConfig(
        path=_path(checkpoint.raw("path", None), f"{where}.checkpoint.path", base_dir),
        interval_s=checkpoint.number("interval_s", 10.0, positive=True),
    )
    checkpoint.finish()
    signing_config = None
    if s.raw("signing", None) is not None:
        signing = s.section("signing", {})
        key_file = _path(signing.raw("key_file", None), f"{where}.signing.key_file", base_dir)
        if key_file is None:
            raise ConfigError(f"{where}.signing.key_file: required when signing is configured")
        signing_config = SigningConfig(key_file=key_file, require=signing.boolean("require", True))
        signing.finish()
    operators = []
    for i, entry in enumerate(s.sequence("operators", [])):
        operator = Section(entry, f"{where}.operators[{i}]")
        operators.append((operator.number("system_id", integer=True, minimum=1, maximum=255),
                          operator.number("component_id", integer=True, minimum=0, maximum=255)))
        operator.finish()
    config = ServiceConfig(
        scenario=scenario,
        connect=check_connect(s.string("connect", DEFAULT_CONNECT), f"{where}.connect"),
        output=s.string("output", DEFAULT_OUTPUT, choices=OUTPUT_NAMES),
        component_id=s.number("component_id", 191, integer=True, minimum=1, maximum=255),
        system_id=s.number("system_id", None, integer=True, minimum=1, maximum=255),
        autopilot=selector,
        telemetry=s.string("telemetry", "attitude", choices=TELEMETRY_SOURCES),
        sample_rate_hz=s.number("sample_rate_hz", None, positive=True, maximum=1000.0),
        reference_source=s.string("reference_source", "scenario", choices=REFERENCE_SOURCES),
        max_command_rate_rad_s=math.radians(s.number("max_command_rate_deg_s", 30.0, positive=True)),
        actuator_group=s.number("actuator_group", 0, integer=True, minimum=0, maximum=255),
        operators=tuple(operators),
        safety=safety_config,
        health_rate_hz=s.number("health_rate_hz", 2.0, minimum=0.0, maximum=50.0),
        checkpoint=checkpoint_config,
        tlog=_path(s.raw("tlog", None), f"{where}.tlog", base_dir),
        health_file=_path(s.raw("health_file", None), f"{where}.health_file", base_dir),
        log_level=s.string("log_level", "INFO", choices=LOG_LEVELS),
        reconnect=s.boolean("reconnect", True),
        signing=signing_config,
    )
    s.finish()
    return config


def load_config(path: str | Path) -> ServiceConfig:
    path = Path(path)
    return config_from_mapping(load_yaml_mapping(path, "config"), base_dir=path.parent, where=f"config '{path}'")
