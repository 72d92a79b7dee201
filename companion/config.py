"""Service configuration: deployment settings loaded once at start-up.

A scenario alone is enough to fly (vehicle, rates, reference, adaptation); a
config file adds deployment settings; command-line flags override both. Keys
marked ``[output, ...]`` are read only by those outputs (:data:`companion.outputs.OUTPUTS`
lists them per output): set away from their default with another output they are
refused (:func:`check_output_keys`), not silently ignored. Every key, with its unit
and default (degrees only in keys ending ``_deg_s``)::

    scenario: paper                  # scenario name or path (relative to this file)
    connect: udpin://0.0.0.0:14540   # link to the autopilot (mavio URL syntax)
    output: px4-actuator-control     # px4-actuator-control (#139) | ardupilot-lua (Lua bridge) | px4-dds
    component_id: 191                # MAV_COMP_ID_ONBOARD_COMPUTER
    system_id: null                  # null: the autopilot's system id once seen
    autopilot:
      system_id: 1                   # MAV_SYS_ID of the autopilot; null (first heartbeat seen) only with signing
      component_id: 1
    telemetry: attitude              # [px4-actuator-control] samples: attitude (#30) | highres_imu (#105)
    sample_rate_hz: null             # the rate the autopilot sends samples at, when known before the start:
                                     #   rate_hz must equal it (else exit 2); null: the ArduPilot bridge's
                                     #   100 Hz tick for ardupilot-lua, else only measured from the stream
    reference_source: scenario       # [px4-actuator-control] scenario | mavlink (SET_ATTITUDE_TARGET body rates)
    max_command_rate_deg_s: 30       # [px4-actuator-control] envelope of live commands, for the bound (19)
    actuator_group: 0                # [px4-actuator-control] SET_ACTUATOR_CONTROL_TARGET.group_mlx
    operators: []                    # [px4-actuator-control, px4-dds] senders whose SET_ATTITUDE_TARGET
                                     #   counts (with signing required: any signed sender),
                                     #   e.g. [{system_id: 255, component_id: 190}]
    px4_dds:                         # [px4-dds] PX4 1.15+ over uXRCE-DDS (docs/px4_dds.md section 10)
      domain_id: 0                   #   PX4's UXRCE_DDS_DOM_ID (0..232)
      namespace: null                #   PX4's uxrce_dds_client -n namespace; null: none
      release: "1.16"                #   message layouts: "1.15" | "1.16" | "1.17" | "1.18"
      rates_topic: vehicle_odometry  #   body rates from vehicle_odometry (stock, 100 Hz) |
                                     #     vehicle_angular_velocity (a custom export, up to 400 Hz)
      engage: false                  #   true: request offboard (176) and arm (400) once the heartbeat ran 1 s
      record: null                   #   DDS record file of every sample in and out (replayable); null: none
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
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavio.errors import LinkConfigError
from mavio.url import parse_url
from mixers.errors import ConfigError
from mixers.fields import Section, load_yaml_mapping

from .outputs import DEFAULT_OUTPUT, OUTPUT_NAMES, OUTPUTS

TELEMETRY_SOURCES = ("attitude", "highres_imu")
RATE_MISMATCH_ACTIONS = ("redesign", "refuse")
#: PX4 releases whose message layouts ddsio knows (ddsio.px4_msgs.RELEASES; not imported from there, which
#: would load cyclonedds for every output: tests/companion/test_px4_dds.py checks they agree).
PX4_RELEASES = ("1.15", "1.16", "1.17", "1.18")
PX4_RATES_TOPICS = ("vehicle_odometry", "vehicle_angular_velocity")
#: Highest DDS domain id (ddsio.config.MAX_DOMAIN_ID).
MAX_DOMAIN_ID = 232
_NAMESPACE = re.compile(r"[A-Za-z0-9_]+(/[A-Za-z0-9_]+)*")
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
class Px4DdsConfig:
    """``px4_dds:``, read by output px4-dds (module docstring)."""

    domain_id: int = 0
    namespace: str = ""  # "" for none
    release: str = "1.16"
    rates_topic: str = "vehicle_odometry"
    engage: bool = False
    record: Path | None = None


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
    px4_dds: Px4DdsConfig = Px4DdsConfig()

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
    px4 = s.section("px4_dds", {})
    namespace = px4.raw("namespace", None)
    if namespace is not None and not (isinstance(namespace, str) and
                                      (namespace.strip("/") == "" or _NAMESPACE.fullmatch(namespace.strip("/")))):
        raise ConfigError(f"{where}.px4_dds.namespace: expected letters, digits, '_' and '/' between segments, "
                          f"found {namespace!r}")
    release = px4.raw("release", "1.16")
    if isinstance(release, float) and repr(release) in PX4_RELEASES:
        release = repr(release)  # an unquoted 1.16 in YAML is a float
    if release not in PX4_RELEASES:
        raise ConfigError(f"{where}.px4_dds.release: expected one of {', '.join(PX4_RELEASES)}, found {release!r}")
    px4_config = Px4DdsConfig(
        domain_id=px4.number("domain_id", 0, integer=True, minimum=0, maximum=MAX_DOMAIN_ID),
        namespace="" if namespace is None else namespace.strip("/"),
        release=release,
        rates_topic=px4.string("rates_topic", "vehicle_odometry", choices=PX4_RATES_TOPICS),
        engage=px4.boolean("engage", False),
        record=_path(px4.raw("record", None), f"{where}.px4_dds.record", base_dir),
    )
    px4.finish()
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
        px4_dds=px4_config,
    )
    s.finish()
    check_output_keys(config, where)
    return config


#: Output-specific config keys: file key -> (ServiceConfig field, how its value is shown).
_OUTPUT_KEYS = {
    "telemetry": ("telemetry", repr),
    "actuator_group": ("actuator_group", repr),
    "reference_source": ("reference_source", repr),
    "max_command_rate_deg_s": ("max_command_rate_rad_s", lambda v: f"{math.degrees(v):g}"),
    "operators": ("operators", lambda v: repr([{"system_id": s, "component_id": c} for s, c in v])),
    "px4_dds": ("px4_dds", lambda v: "a section"),
}


def check_output_keys(config: ServiceConfig, where: str = "config") -> None:
    """Refuse an output-specific key (``[output]`` in the module docstring) set away from its default
    when the chosen output does not read it.

    Raises
    ------
    ConfigError
        Naming the key, its value, the output and the outputs that read it.
    """
    defaults = ServiceConfig()
    reads = OUTPUTS[config.output].keys
    for key, (field_name, shown) in _OUTPUT_KEYS.items():
        value = getattr(config, field_name)
        if key in reads or value == getattr(defaults, field_name):
            continue
        readers = [name for name, entry in OUTPUTS.items() if key in entry.keys]
        raise ConfigError(f"{where}.{key}: {shown(value)} cannot be used with output {config.output} "
                          f"(read by {', '.join(readers)} only)")


def load_config(path: str | Path) -> ServiceConfig:
    path = Path(path)
    return config_from_mapping(load_yaml_mapping(path, "config"), base_dir=path.parent, where=f"config '{path}'")
