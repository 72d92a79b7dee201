"""Loop latency over loopback UDP, seen from a separate process playing the autopilot.

For each rate the fake autopilot (:mod:`.peers` ``autopilot``) streams ATTITUDE and times
the SET_ACTUATOR_CONTROL_TARGET that answers each sample, against the peers below. The
three the targets compare (the first, the echo and MAVSDK's callback thread) run at once
and take turns: in each of :data:`ROUNDS` rounds every one gets a warm-up and its share of
the samples, so that the machine's drift over seconds and minutes (it changes the echo's
p50 by 2x on these hosts) falls on all three alike. The other rows come one after the other.

- ``companion run`` as it ships (udpin, the paper's hexacopter scenario at that rate,
  ``eta0: max``): the keys ``p50_us``, ``p99_us``, ``max_us``, ``missed``, ``cpu_percent``;
- ``companion run`` with the thrust axis (``allocation: {axes: moments_and_thrust}``, the
  shipped ``hover_motor_fault`` scenario at that rate, a 4 x l allocation): ``thrust_*``;
- ``companion run --output ardupilot-lua`` (the ``ardupilot_hex_fault`` scenario at that
  rate, motor 3 at 60 % from the start) against the fake autopilot playing ArduPilot with the
  Lua bridge (:mod:`.ardupilot_side`), which times each AAC_MIX table against the AAC_SAMP
  whose ``time_usec`` it carries: ``ardupilot_lua_*``; ``missed`` counts the samples due a
  table (every 4th, as the output counts them) that got none, and the run is refused unless
  the output had its tables taken and none refused but for their age;
- the floor, a bare pymavlink echo: ``echo_*``;
- MAVSDK-Python MavlinkDirect answering from its callback thread: ``mavsdk_*``, and
  through its asyncio API: ``mavsdk_asyncio_*``;
- MAVSDK's ``Offboard.set_actuator_control`` once per sample:
  ``mavsdk_set_actuator_control_on_wire_percent``, the share of samples that put a
  #139 on the wire.

:func:`health_run` (the ``health`` section): ``companion run`` with the thrust axis at
:data:`HEALTH_RATE_HZ`, health telemetry at its highest rate (50 Hz: an ``EFF_i`` linear
programme every 20 ms, in the worker process) against the same with ``health_rate_hz: 0``,
taking turns as the compared rows do: ``on_*``, ``off_*`` and ``p99_added_us``.
At :data:`PX4_DDS_RATES_HZ` (100 and 400 Hz, also the key ``loop.400``) the px4-dds rows, one
after the other: ``companion run --output px4-dds`` (the ``px4_hover_fault`` scenario at that rate,
rates from ``vehicle_odometry`` at 100 Hz and ``vehicle_angular_velocity`` at 400 Hz) against a PX4
1.16 stand-in on loopback DDS (:mod:`.px4_dds_side`), timing each ActuatorMotors against the sample
whose ``timestamp_sample`` it carries: ``px4_dds_*``; and the #139 path with the same scenario and
controller (``companion run`` against the fake autopilot's ATTITUDE): ``px4_139_*``.
``px4_dds_added_*`` are the differences (the DDS transport both ways, the attitude controller, three
samples written per answer instead of one datagram).

CPU is that of the answering process only, over its measured windows.
"""

from __future__ import annotations

import contextlib
import random
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from mixers.scenario import resolve_scenario_path

from .processes import BenchError, free_udp_port, listening_port, python_module, run_json, started, wait_for_line

RATES_HZ = (100, 250, 1000)
#: The health row: the rate of ArduPilot's rate loop, and health telemetry at its highest rate.
HEALTH_RATE_HZ = 400
HEALTH_TELEMETRY_HZ = 50.0
PX4_DDS_RATES_HZ = (100, 400)
_PEERS = "companion.bench.peers"
_QUICK_SECONDS = 1.5
_FULL_SECONDS = 60.0
_WARMUP_S = 0.5
#: Turns of the compared peers in a full run: 12 windows of 5 s each (one in --quick).
ROUNDS = 12


#: The ArduPilot run's vehicle: motor 3 of hex_x at 60 % from the start (the fault of
#: ``ardupilot_hex_fault``, without waiting 20 s for it), so that there is something to learn.
ARDUPILOT_EFFECTIVENESS = [1.0, 1.0, 0.6, 1.0, 1.0, 1.0]


def bench_scenario(folder: Path, rate_hz: float) -> Path:
    """The paper's scenario at ``rate_hz`` with ``eta0: max`` (its bound at that rate)."""
    mapping = _shipped_at("paper", rate_hz)
    mapping["adaptation"].update(eta0="max", eta0_override=False)
    return _written(folder, "paper", rate_hz, mapping)


def thrust_scenario(folder: Path, rate_hz: float) -> Path:
    """``hover_motor_fault`` (paper hexacopter, ``axes: moments_and_thrust``) at ``rate_hz``."""
    return _written(folder, "hover_motor_fault", rate_hz, _shipped_at("hover_motor_fault", rate_hz))


def px4_scenario(folder: Path, rate_hz: float) -> Path:
    """``px4_hover_fault`` at ``rate_hz`` (the stand-ins send rates at rest: the environment never shows)."""
    return _written(folder, "px4_hover_fault", rate_hz, _shipped_at("px4_hover_fault", rate_hz))


def ardupilot_scenario(folder: Path, rate_hz: float) -> Path:
    """``ardupilot_hex_fault`` at ``rate_hz`` with motor 3 degraded from the start."""
    mapping = _shipped_at("ardupilot_hex_fault", rate_hz)
    mapping.update(effectiveness=ARDUPILOT_EFFECTIVENESS, faults=[])
    return _written(folder, "ardupilot_hex_fault", rate_hz, mapping)


def companion_config(folder: Path, name: str, scenario: Path, **keys: Any) -> Path:
    """A config file for ``companion run --config``: ``scenario`` and ``keys``."""
    path = folder / f"bench_{name}.config.yaml"
    path.write_text(yaml.safe_dump({"scenario": str(scenario), **keys}), encoding="utf-8")
    return path


def _shipped_at(name: str, rate_hz: float) -> dict[str, Any]:
    mapping: dict[str, Any] = yaml.safe_load(resolve_scenario_path(name).read_text(encoding="utf-8"))
    mapping["rate_hz"] = rate_hz
    return mapping


def _written(folder: Path, name: str, rate_hz: float, mapping: dict[str, Any]) -> Path:
    path = folder / f"bench_{name}_{rate_hz:g}hz.yaml"
    path.write_text(yaml.safe_dump(mapping), encoding="utf-8")
    return path


def _autopilot(peers: Sequence[tuple[str, int, int]], rate_hz: float, samples: int, rounds: int = 1,
               role: str = "autopilot", extra: Sequence[str] = ()) -> list[dict[str, Any]]:
    """One fake autopilot against ``peers`` (what, port, pid), taking turns for ``rounds``."""
    targets = [argument for _, port, pid in peers for argument in ("--target", f"127.0.0.1:{port}",
                                                                 "--watch-pid", str(pid))]
    warmup = max(50, round(_WARMUP_S * rate_hz))
    command = python_module(_PEERS, role, *targets, "--rate-hz", str(rate_hz), "--samples", str(samples),
                            "--warmup", str(warmup), "--rounds", str(rounds), *extra)
    names = " and ".join(what for what, _, _ in peers)
    wall_s = len(peers) * (samples + rounds * warmup) / rate_hz
    results: list[dict[str, Any]] = run_json(command, f"autopilot against {names}",
                                             timeout_s=60.0 + 3.0 * wall_s)["peers"]
    for (what, _, _), result in zip(peers, results, strict=True):
        if result["answered"] + result["missed"] != result["due"]:
            raise BenchError(f"{what}: {result['answered']} answered + {result['missed']} missed "
                             f"!= {result['due']} samples due an answer")
    return results


def _start_peer(stack: contextlib.ExitStack, command: Sequence[str], what: str,
                port: int | None = None) -> tuple[str, int, int]:
    """Start a peer; (what, port, pid). ``port``: it listens there, else it prints
    ``listening on udpin://HOST:PORT``."""
    process, stderr = stack.enter_context(started(command))
    return what, listening_port(process, what, stderr) if port is None else port, process.pid


def measure_listening(command: Sequence[str], what: str, rate_hz: float, samples: int,
                      role: str = "autopilot", extra: Sequence[str] = ()) -> dict[str, Any]:
    """Round trips against a peer that prints ``listening on udpin://HOST:PORT``."""
    with contextlib.ExitStack() as stack:
        return _autopilot([_start_peer(stack, command, what)], rate_hz, samples, role=role, extra=extra)[0]


def measure_ardupilot_lua(rate_hz: float, samples: int, folder: Path, duration_s: str) -> dict[str, Any]:
    """``companion run --output ardupilot-lua`` against the fake ArduPilot; refused unless the
    script side took tables and refused none for anything but their age (else the figure would
    time nothing real; a table older than 200 ms is the script's answer to a stalled companion)."""
    scenario = ardupilot_scenario(folder, rate_hz)
    # The fake plays the bridge ticking at the benchmark rate, not the shipped script's 100 Hz.
    config = companion_config(folder, f"ardupilot_{rate_hz:g}hz", scenario, output="ardupilot-lua",
                              sample_rate_hz=rate_hz)
    result = measure_listening(
        python_module("companion", "run", "--config", str(config),
                      "--connect", "udpin://127.0.0.1:0", "--duration", duration_s),
        "companion run --output ardupilot-lua", rate_hz, samples, "autopilot-ardupilot",
        ("--scenario", str(scenario)))
    refused = sum(count for why, count in result["tables_refused"].items() if why != "stale time")
    if result["tables_accepted"] == 0 or refused:
        raise BenchError(f"companion run --output ardupilot-lua: {result['tables_accepted']} tables taken, "
                         f"{refused} refused ({result['tables_refused']}); its texts: {result['texts']}")
    return result


def _start_mavsdk(stack: contextlib.ExitStack, role: str, duration_s: float) -> tuple[str, int, int]:
    """A MAVSDK peer listening on a port chosen here."""
    port = free_udp_port()
    return _start_peer(stack, python_module(_PEERS, role, "--port", str(port), "--duration", str(duration_s)),
                       f"MAVSDK {role}", port)


def measure_mavsdk(role: str, rate_hz: float, samples: int, duration_s: float) -> dict[str, Any]:
    """Round trips against a MAVSDK peer."""
    with contextlib.ExitStack() as stack:
        return _autopilot([_start_mavsdk(stack, role, duration_s)], rate_hz, samples)[0]


def measure_compared(scenario: Path, rate_hz: float, samples: int, rounds: int,
                     duration_s: float) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """``companion run``, the bare echo and MAVSDK's callback thread, taking turns (module docstring)."""
    with contextlib.ExitStack() as stack:
        peers = [
            _start_peer(stack, python_module("companion", "run", "--scenario", str(scenario), "--connect",
                                             "udpin://127.0.0.1:0", "--duration", str(duration_s)), "companion run"),
            _start_peer(stack, python_module(_PEERS, "echo", "--duration", str(duration_s)), "bare echo"),
            _start_mavsdk(stack, "mavsdk-callback", duration_s),
        ]
        ours, echo, callback = _autopilot(peers, rate_hz, samples, rounds)
    return ours, echo, callback


def bench_rate(rate_hz: float, seconds: float, folder: Path, rounds: int) -> dict[str, Any]:
    samples = round(seconds * rate_hz)
    # Every peer stops by itself, even if never told to (the compared three wait for their turns).
    duration_s = str(120.0 + 9.0 * seconds)
    scenario = bench_scenario(folder, rate_hz)
    ours, echo, callback = measure_compared(scenario, rate_hz, samples, rounds, float(duration_s))
    thrust = measure_listening(
        python_module("companion", "run", "--scenario", str(thrust_scenario(folder, rate_hz)),
                      "--connect", "udpin://127.0.0.1:0", "--duration", duration_s),
        "companion run, thrust axis", rate_hz, samples)
    lua = measure_ardupilot_lua(rate_hz, samples, folder, duration_s)
    asyncio_api = measure_mavsdk("mavsdk-asyncio", rate_hz, samples, float(duration_s))
    offboard = measure_mavsdk("mavsdk-offboard", rate_hz, samples, float(duration_s))
    return {
        "samples": samples,
        "p50_us": ours["p50_us"], "p99_us": ours["p99_us"], "max_us": ours["max_us"],
        "answered": ours["answered"], "missed": ours["missed"], "cpu_percent": ours["cpu_percent"],
        "compared_windows": ours["windows"],
        "echo_p50_us": echo["p50_us"], "echo_p99_us": echo["p99_us"], "echo_max_us": echo["max_us"],
        "echo_answered": echo["answered"], "echo_missed": echo["missed"], "echo_cpu_percent": echo["cpu_percent"],
        "mavsdk_p50_us": callback["p50_us"], "mavsdk_p99_us": callback["p99_us"],
        "mavsdk_max_us": callback["max_us"], "mavsdk_answered": callback["answered"],
        "mavsdk_missed": callback["missed"],
        "mavsdk_cpu_percent": callback["cpu_percent"],
        "mavsdk_asyncio_p50_us": asyncio_api["p50_us"], "mavsdk_asyncio_p99_us": asyncio_api["p99_us"],
        "mavsdk_asyncio_max_us": asyncio_api["max_us"], "mavsdk_asyncio_answered": asyncio_api["answered"],
        "mavsdk_asyncio_missed": asyncio_api["missed"],
        "mavsdk_asyncio_cpu_percent": asyncio_api["cpu_percent"],
        "mavsdk_set_actuator_control_on_wire_percent": 100.0 * offboard["replies_139"] / samples,
        "thrust_p50_us": thrust["p50_us"], "thrust_p99_us": thrust["p99_us"], "thrust_max_us": thrust["max_us"],
        "thrust_answered": thrust["answered"], "thrust_missed": thrust["missed"],
        "thrust_cpu_percent": thrust["cpu_percent"],
        "ardupilot_lua_p50_us": lua["p50_us"], "ardupilot_lua_p99_us": lua["p99_us"],
        "ardupilot_lua_max_us": lua["max_us"], "ardupilot_lua_due": lua["due"],
        "ardupilot_lua_answered": lua["answered"], "ardupilot_lua_missed": lua["missed"],
        "ardupilot_lua_cpu_percent": lua["cpu_percent"],
        "ardupilot_lua_tables_accepted": lua["tables_accepted"],
        "ardupilot_lua_tables_refused": sum(lua["tables_refused"].values()),
        "ardupilot_lua_flown_change_from_nominal_max": lua["flown_change_from_nominal_max"],
    }


def health_run(quick: bool) -> dict[str, dict[str, Any]]:
    """The ``health`` section (module docstring): health telemetry on and off, taking turns."""
    seconds, rounds = (_QUICK_SECONDS, 1) if quick else (_FULL_SECONDS, ROUNDS)
    rate_hz = HEALTH_RATE_HZ
    samples = round(seconds * rate_hz)
    duration_s = 120.0 + 9.0 * seconds
    with tempfile.TemporaryDirectory(prefix="companion-bench-") as name, contextlib.ExitStack() as stack:
        folder = Path(name)
        scenario = thrust_scenario(folder, rate_hz)
        peers = [_start_peer(stack, python_module(
            "companion", "run", "--config", str(companion_config(folder, what, scenario, health_rate_hz=health_hz)),
            "--connect", "udpin://127.0.0.1:0", "--duration", str(duration_s)), f"companion run, health {what}")
            for what, health_hz in (("on", HEALTH_TELEMETRY_HZ), ("off", 0.0))]
        on, off = _autopilot(peers, rate_hz, samples, rounds)
    row: dict[str, Any] = {"samples": samples, "health_rate_hz": HEALTH_TELEMETRY_HZ, "compared_windows": on["windows"]}
    for what, result in (("on", on), ("off", off)):
        row.update({f"{what}_{key}": result[key] for key in ("p50_us", "p90_us", "p99_us", "max_us", "answered",
                                                             "missed", "cpu_percent")})
    row["p99_added_us"] = on["p99_us"] - off["p99_us"]
    return {str(rate_hz): row}


def measure_px4_dds(rate_hz: float, samples: int, folder: Path, duration_s: str) -> dict[str, Any]:
    """``companion run --output px4-dds`` against :mod:`.px4_dds_side`, on a DDS domain of its own."""
    from ddsio.config import loopback_config  # the optional extra dds, only for these rows

    domain_id = random.SystemRandom().randint(100, 230)
    rates_topic = "vehicle_odometry" if rate_hz <= 100 else "vehicle_angular_velocity"
    config = folder / f"bench_px4_dds_{rate_hz:g}hz.yaml"
    config.write_text(yaml.safe_dump({"scenario": str(px4_scenario(folder, rate_hz)), "connect": "udpin://127.0.0.1:0",
                                      "output": "px4-dds",
                                      "px4_dds": {"domain_id": domain_id, "rates_topic": rates_topic}}))
    env = {"CYCLONEDDS_URI": loopback_config()}
    warmup = max(50, round(_WARMUP_S * rate_hz))
    with contextlib.ExitStack() as stack:
        process, stderr = stack.enter_context(started(
            python_module("companion", "run", "--config", str(config), "--duration", duration_s), env))
        wait_for_line(process, "listening on ", "companion run --output px4-dds", stderr)
        command = python_module("companion.bench.px4_dds_side", "--domain-id", str(domain_id), "--rates-topic",
                                rates_topic, "--rate-hz", str(rate_hz), "--samples", str(samples), "--warmup",
                                str(warmup), "--watch-pid", str(process.pid))
        return run_json(command, "PX4 DDS stand-in against companion run --output px4-dds",
                        timeout_s=60.0 + 3.0 * (samples + warmup) / rate_hz, env=env)


def bench_px4_dds(rate_hz: float, seconds: float, folder: Path) -> dict[str, Any]:
    """The px4-dds rows and the #139 path with the same scenario (module docstring)."""
    samples = round(seconds * rate_hz)
    duration_s = str(120.0 + 3.0 * seconds)
    mavlink = measure_listening(
        python_module("companion", "run", "--scenario", str(px4_scenario(folder, rate_hz)), "--connect",
                      "udpin://127.0.0.1:0", "--duration", duration_s), "companion run, px4 scenario (#139)",
        rate_hz, samples)
    dds = measure_px4_dds(rate_hz, samples, folder, duration_s)
    row: dict[str, Any] = {"px4_dds_samples": samples}
    for prefix, result in (("px4_139_", mavlink), ("px4_dds_", dds)):
        row.update({f"{prefix}{key}": result[key] for key in ("p50_us", "p99_us", "max_us", "missed", "cpu_percent")})
    for key in ("p50_us", "p99_us", "cpu_percent"):
        row[f"px4_dds_added_{key}"] = row[f"px4_dds_{key}"] - row[f"px4_139_{key}"]
    return row


def run(quick: bool) -> dict[str, dict[str, Any]]:
    seconds, rounds = (_QUICK_SECONDS, 1) if quick else (_FULL_SECONDS, ROUNDS)
    with tempfile.TemporaryDirectory(prefix="companion-bench-") as folder:
        rows = {str(rate): bench_rate(rate, seconds, Path(folder), rounds) for rate in RATES_HZ}
        for rate in PX4_DDS_RATES_HZ:
            rows.setdefault(str(rate), {}).update(bench_px4_dds(rate, seconds, Path(folder)))
        return rows
