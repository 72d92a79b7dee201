"""``companion demo --autopilot px4``: PX4 1.15+ over DDS, the stub's PX4 personality as a separate process.

Three runs of ``sitl-stub --autopilot px4`` (hovering at 10 m, the user's planner stood in for by the
personality's altitude hold, ``--planner-hz``) on a DDS domain of their own, on loopback:

- ``adapted``: ``companion run --output px4-dds`` flies attitude and thrust; the personality's pilot
  switches to offboard once the heartbeat has run (``--pilot-offboard``), before the fault; in
  lockstep (``--lockstep``: each step waits for the answer to the last sample, so the machine's load
  does not add delay to the loop);
- ``px4``: no companion, PX4's own controllers fly it (what the pilot would get without it);
- ``oracle``: no companion, PX4's own controllers allocating with the true effectiveness
  (``--oracle``: the best any allocation could do behind PX4's loops).

Without the lockstep an answer later than the period adds a period of delay to the loop: at speedup
4 the adapted run's RMS rate before the fault was 0.570 rad/s against 0.124 at 1 and 2, and on a
machine at load 6 a speedup of 2 tipped the vehicle 58 deg (docs/px4_dds.md section 10).

Each reports the personality's figures around the scenario's first fault (RMS of the body-rate norm
before and after it, the largest tilt and altitude error after it) and a DDS record of its samples
(the companion's for ``adapted``: ``companion replay`` reproduces its commands bit for bit).
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from mixers.errors import ConfigError
from mixers.scenario import load_scenario, resolve_scenario_path

from .atomic import write_atomic
from .demo import DEFAULT_OUTPUT_DIR, DemoError, _stop, _wait_for_address

DEFAULT_PX4_SCENARIO = "px4_hover_fault"
#: The runs: (name, companion flies, the personality allocates with the true effectiveness).
PX4_RUNS = (("adapted", True, False), ("px4", False, False), ("oracle", False, True))
PX4_RELEASE = "1.16"
PLANNER_HZ = 50.0
_START_TIMEOUT_S = 30.0
_FIGURES = ("rms_before_fault_rad_s", "rms_after_fault_rad_s", "max_tilt_after_fault_deg",
            "max_altitude_error_after_fault_m", "rms_altitude_error_after_fault_m")


def _loopback_xml() -> str:
    from ddsio import loopback_config  # the optional extra dds: only once this demo runs

    return loopback_config()


def _run(*, scenario_path: Path, companion: bool, oracle: bool, record: Path, folder: Path, domain_id: int,
         speedup: float, duration_s: float, log_level: str) -> dict[str, Any]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "CYCLONEDDS_URI": _loopback_xml()}
    if record.exists():
        record.unlink()  # the record of this run only (records are appended to)
    process = None
    if companion:
        config = folder / "px4-dds.yaml"
        write_atomic(config, yaml.safe_dump({
            "scenario": str(scenario_path), "connect": "udpin://127.0.0.1:0", "output": "px4-dds",
            "px4_dds": {"domain_id": domain_id, "release": PX4_RELEASE, "record": str(record)}}))
        process = subprocess.Popen([sys.executable, "-m", "companion", "--log-level", log_level, "run", "--config",
                                    str(config), "--summary-json", str(folder / "px4-dds-summary.json")],
                                   stdout=subprocess.PIPE, text=True, env=env)
        # The stub's clock starts with it, and the pilot's switch must come before the fault: start it only
        # once the companion is up (imports, config, EFF worker) and about to discover PX4's topics. Started
        # together, a loaded machine made the switch late (5.56 s for a fault at 5 s).
        try:
            _wait_for_address(process, time.monotonic() + _START_TIMEOUT_S)
        except DemoError:
            _stop(process)
            raise
    stub_cmd = [sys.executable, "-m", "sitl_stub", "--log-level", log_level, "--autopilot", "px4", "--scenario",
                str(scenario_path), "--release", PX4_RELEASE, "--domain-id", str(domain_id), "--loopback",
                "--planner-hz", repr(PLANNER_HZ), "--speedup", repr(speedup), "--duration", repr(duration_s)]
    if companion:
        stub_cmd += ["--pilot-offboard", "--lockstep"]
    else:
        stub_cmd += ["--record", str(record)]
    if oracle:
        stub_cmd.append("--oracle")
    stub = subprocess.Popen(stub_cmd, stdout=subprocess.PIPE, text=True, env=env)
    timeout_s = _START_TIMEOUT_S + 3.0 * duration_s / speedup
    try:
        try:
            stdout, _ = stub.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            raise DemoError(f"the PX4 personality did not fly {duration_s:g} s within {timeout_s:.0f} s") from exc
        if stub.returncode != 0:
            raise DemoError(f"the PX4 personality exited with code {stub.returncode}")
    finally:
        _stop(stub)
        code = _stop(process) if process is not None else 0
    if code != 0:
        raise DemoError(f"companion exited with code {code}")
    summary = next((json.loads(line.removeprefix("summary ")) for line in stdout.splitlines()
                    if line.startswith("summary ")), None)
    if summary is None:
        raise DemoError("the PX4 personality ended without its summary line")
    result: dict[str, Any] = {key: summary["flight"][key] for key in _FIGURES}
    result.update(offboard_at_s=summary["offboard_at_s"][0] if summary["offboard_at_s"] else None,
                  failsafe_at_s=summary["failsafe_at_s"], record=str(record))
    if companion:
        result["answered_share"] = summary["answered"]["vehicle_odometry"]["share"]
    return result


def run_px4_demo(scenario_name: str, *, record: Path | None, speedup: float = 1.0,
                 log_level: str = "WARNING") -> dict[str, Any]:
    """Fly ``scenario_name`` three times with the stub's PX4 personality (module docstring).

    Returns ``{"scenario", "first_fault_s", "speedup", "adapted": {...}, "px4": {...}, "oracle": {...}}``;
    each run has the figures of :data:`_FIGURES`, ``offboard_at_s`` and its DDS ``record``.

    Raises
    ------
    ConfigError
        The scenario has no fault, or is not a 100 Hz rigid body (PX4 exports odometry at 100 Hz).
    DemoError
        A process failed, or the pilot's switch to offboard came after the fault.
    """
    scenario_path = resolve_scenario_path(scenario_name).resolve()
    scenario = load_scenario(scenario_path)
    if not scenario.faults:
        raise ConfigError(f"scenario '{scenario_name}': the PX4 demo compares before and after a fault; it has none")
    outputs = DEFAULT_OUTPUT_DIR if record is None else record.parent
    outputs.mkdir(parents=True, exist_ok=True)
    record = (record or outputs / "px4.ddsrec").resolve()  # the companion's config file is elsewhere
    first_fault_s = min(f.time_s for f in scenario.faults)
    result: dict[str, Any] = {"scenario": scenario.name, "first_fault_s": first_fault_s, "speedup": speedup,
                              "release": PX4_RELEASE}
    domain_id = random.SystemRandom().randint(100, 230)  # a domain other DDS users of the host are unlikely on
    for name, companion, oracle in PX4_RUNS:
        run_record = record if name == "adapted" else record.with_name(f"{record.stem}-{name}{record.suffix}")
        started_s = time.monotonic()
        result[name] = _run(scenario_path=scenario_path, companion=companion, oracle=oracle, record=run_record,
                            folder=outputs, domain_id=domain_id, speedup=speedup, duration_s=scenario.duration_s,
                            log_level=log_level)
        result[name]["wall_s"] = time.monotonic() - started_s
    switched = result["adapted"]["offboard_at_s"]
    if switched is None or switched >= first_fault_s:
        raise DemoError(f"the pilot's switch to offboard came at {switched} s, not before the fault at "
                        f"{first_fault_s:g} s: the companion started too late")
    return result
