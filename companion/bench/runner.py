"""``companion bench [--quick] [--json OUT.json]``: every figure in one run, a table, JSON.

JSON keys (times in microseconds)::

    allocator.<n>x<l>.{adaptive_us, pinv_us, floor_us}
    controller.<feedback law>.{step_us, peak_alloc_bytes, adaptive_step_us, adaptive_peak_alloc_bytes}
        (each law with its autopilot's allocator, and with the adaptive allocation)
    loop.<rate_hz>.{p50_us, p99_us, max_us, answered, missed, cpu_percent, echo_p50_us, echo_p99_us,
                    echo_answered, echo_missed, echo_cpu_percent, mavsdk_p50_us, mavsdk_p99_us,
                    mavsdk_answered, mavsdk_missed, mavsdk_cpu_percent,
                    thrust_p50_us, thrust_p99_us, thrust_max_us, thrust_answered, thrust_missed, thrust_cpu_percent,
                    ardupilot_lua_p50_us, ardupilot_lua_p99_us, ardupilot_lua_max_us, ardupilot_lua_due,
                    ardupilot_lua_missed, ardupilot_lua_cpu_percent, ardupilot_lua_answered, ...}
    health.<rate_hz>.{on_p50_us, on_p90_us, on_p99_us, on_max_us, on_answered, on_missed, on_cpu_percent, off_...,
                      p99_added_us, health_rate_hz, samples, compared_windows}
    loop.<100|400>.{px4_139_p50_us, px4_139_p99_us, px4_139_max_us, px4_139_missed, px4_139_cpu_percent,
                    px4_dds_p50_us, px4_dds_p99_us, px4_dds_max_us, px4_dds_missed, px4_dds_cpu_percent,
                    px4_dds_added_p50_us, px4_dds_added_p99_us, px4_dds_added_cpu_percent, px4_dds_samples}
    sim.{linear_x_realtime, rigid_body_x_realtime, rigid_body_lockstep_x_realtime,
         rigid_body_lockstep_echo_x_realtime}
    machine.{...}  (versions, cores, load average, duration of the run)

``compared_windows``: the turns the first row, the echo and MAVSDK's callback thread took
(:mod:`.latency`); ``thrust_*``: ``companion run`` with ``allocation: {axes: moments_and_thrust}``;
``ardupilot_lua_*``: ``companion run --output ardupilot-lua`` against a fake ArduPilot with
the Lua bridge, one AAC_MIX per 4 AAC_SAMP (``missed`` of the samples due one); ``px4_dds_*``:
``companion run --output px4-dds`` against a PX4 stand-in on loopback DDS, ``px4_139_*`` the #139
path with the same scenario, ``px4_dds_added_*`` the difference (:mod:`.latency`). ``loop.400``
holds only these.

``health``: ``companion run`` with the thrust axis at 400 Hz, health telemetry at 50 Hz against
none, taking turns (:func:`.latency.health_run`).

``answered + missed`` is the samples due an answer: every sample for the #139 rows (``health``'s
``on_``/``off_`` too), every 4th for ``ardupilot_lua_*`` (``ardupilot_lua_due``).

``--quick`` runs 1.5 s per latency figure, 20 simulated seconds per throughput figure and batches of 500
calls per step time (about 90 s in all); the full run 60 s, 120 s and 20 000 calls.
"""

from __future__ import annotations

import math
import os
import platform
import time
from importlib import metadata
from typing import Any

from mixers.feedback import FEEDBACK_LAWS

from . import allocator, latency, throughput
from .processes import BenchError

#: Rows of the loop table: label and the prefix of its keys.
_LOOP_ROWS = (("companion run", ""), ("companion run, thrust axis", "thrust_"),
              ("companion run, ardupilot-lua", "ardupilot_lua_"), ("bare echo (floor)", "echo_"),
              ("MAVSDK callback thread", "mavsdk_"), ("MAVSDK asyncio", "mavsdk_asyncio_"))
_PACKAGES = ("numpy", "scipy", "pymavlink", "fastcrc", "uvloop", "mavsdk")


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info(started_s: float) -> dict[str, object]:
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    from pymavlink.dialects.v20 import ardupilotmega

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "versions": versions,
        # pymavlink computes CRCs with fastcrc when it could import it, else in pure Python.
        "fastcrc_used_by_pymavlink": ardupilotmega.mcrf4xx is not None,
        "duration_s": time.monotonic() - started_s,
    }


def _check_finite(results: dict[str, object], where: str = "") -> None:
    for key, value in results.items():
        name = f"{where}.{key}" if where else key
        if isinstance(value, dict):
            _check_finite(value, name)
        elif isinstance(value, float) and not math.isfinite(value):
            raise BenchError(f"{name} is {value}: a figure could not be measured")


def check_peers_installed() -> None:
    """The MAVSDK peer needs MAVSDK-Python 4.x (ctypes MavlinkDirect), a test dependency only."""
    try:
        version = metadata.version("mavsdk")
    except metadata.PackageNotFoundError:
        raise BenchError("MAVSDK-Python is not installed (the peer figures need it): "
                         "pip install 'mavsdk>=4'") from None
    if int(version.split(".", 1)[0]) < 4:
        raise BenchError(f"MAVSDK-Python {version} is installed; the peer figures need 4.x: pip install 'mavsdk>=4'")


def run_bench(quick: bool) -> dict[str, Any]:
    """All figures; raises :class:`BenchError` when a process fails or a figure is missing."""
    check_peers_installed()
    started_s = time.monotonic()
    results: dict[str, Any] = {
        "quick": quick,
        "allocator": allocator.run(quick),
        "controller": allocator.run_controllers(quick),
        "health_estimate": allocator.run_health_estimate(quick),
        "loop": latency.run(quick),
        "health": latency.health_run(quick),
        "sim": throughput.run(quick),
    }
    results["machine"] = machine_info(started_s)
    _check_finite(results)
    return results


def _ratio(ours: float, theirs: float) -> str:
    return f"{ours / theirs:.2f}" if theirs > 0.0 else "n/a (MAVSDK added none)"


def _added_over_the_echo(row: dict[str, Any]) -> list[str]:
    """What the companion and MAVSDK's callback thread add to the bare echo, and the ratios the
    performance targets compare (our added p50 and CPU over MAVSDK's, docs/performance.md)."""
    added_p50 = row["p50_us"] - row["echo_p50_us"]
    mavsdk_added_p50 = row["mavsdk_p50_us"] - row["echo_p50_us"]
    added_cpu = row["cpu_percent"] - row["echo_cpu_percent"]
    mavsdk_added_cpu = row["mavsdk_cpu_percent"] - row["echo_cpu_percent"]
    return [f"    added over the echo: p50 {added_p50:.1f} us (MAVSDK {mavsdk_added_p50:.1f} us), "
            f"p99 {row['p99_us'] - row['echo_p99_us']:.1f} us, CPU {added_cpu:.1f} % (MAVSDK {mavsdk_added_cpu:.1f} %)",
            f"    ours over MAVSDK's: added p50 {_ratio(added_p50, mavsdk_added_p50)}, "
            f"added CPU {_ratio(added_cpu, mavsdk_added_cpu)}"]


def _mavlink_rows(rate: str, row: dict[str, Any]) -> list[str]:
    lines = [f"  {rate} Hz, {row['samples']} samples (the first row, the echo and MAVSDK's callback thread "
             f"in {row['compared_windows']} turns)"]
    for label, prefix in _LOOP_ROWS:
        lines.append(f"    {label:<28s} {row[f'{prefix}p50_us']:8.0f} {row[f'{prefix}p99_us']:8.0f} "
                     f"{row[f'{prefix}max_us']:8.0f} {row[f'{prefix}missed']:7d} "
                     f"{row[f'{prefix}cpu_percent']:5.1f}")
    lines.extend(_added_over_the_echo(row))
    lines.append(f"    MAVSDK set_actuator_control: {row['mavsdk_set_actuator_control_on_wire_percent']:.2f} % "
                 f"of samples reached the wire")
    lines.append(f"    ardupilot-lua: {row['ardupilot_lua_answered']} of {row['ardupilot_lua_due']} tables due "
                 f"answered; the script took {row['ardupilot_lua_tables_accepted']}, refused "
                 f"{row['ardupilot_lua_tables_refused']} (stale); largest factor change "
                 f"{row['ardupilot_lua_flown_change_from_nominal_max']:.3f} from nominal")
    return lines


def _px4_dds_rows(rate: str, row: dict[str, Any]) -> list[str]:
    """px4-dds against the #139 path with the same scenario, and what DDS adds."""
    lines = [f"  {rate} Hz, px4_hover_fault, {row['px4_dds_samples']} samples"]
    for label, prefix in (("companion run, #139", "px4_139_"), ("companion run, px4-dds", "px4_dds_")):
        lines.append(f"    {label:<28s} {row[f'{prefix}p50_us']:8.0f} {row[f'{prefix}p99_us']:8.0f} "
                     f"{row[f'{prefix}max_us']:8.0f} {row[f'{prefix}missed']:7d} {row[f'{prefix}cpu_percent']:5.1f}")
    lines.append(f"    px4-dds added over #139: p50 {row['px4_dds_added_p50_us']:.1f} us, p99 "
                 f"{row['px4_dds_added_p99_us']:.1f} us, CPU {row['px4_dds_added_cpu_percent']:.1f} %")
    return lines


def format_table(results: dict[str, Any]) -> str:
    """The figures as plain-text tables (what ``companion bench`` prints)."""
    lines = ["allocator step (us, median)      adaptive      pinv     floor  adaptive/pinv"]
    for size, row in results["allocator"].items():
        lines.append(f"  {size:<30s} {row['adaptive_us']:9.2f} {row['pinv_us']:9.2f} {row['floor_us']:9.2f} "
                     f"{row['adaptive_us'] / row['pinv_us']:14.2f}")
    lines.append("")
    lines.append("controller step, hex X 400 Hz (us, median)  allocator   step  peak alloc (B)")
    for name, row in results["controller"].items():
        lines.append(f"  {name:<40s} {FEEDBACK_LAWS[name].allocator:>10s} {row['step_us']:6.1f} "
                     f"{row['peak_alloc_bytes']:15.0f}")
        if FEEDBACK_LAWS[name].allocator != "adaptive":
            lines.append(f"  {name:<40s} {'adaptive':>10s} {row['adaptive_step_us']:6.1f} "
                         f"{row['adaptive_peak_alloc_bytes']:15.0f}")
    row = results["health_estimate"]
    lines.append(f"  {'health estimate (EFF_i, per sample)':<40s} {'-':>10s} {row['step_us']:6.1f} "
                 f"{row['peak_alloc_bytes']:15.0f}")
    lines.append("")
    lines.append("loop round trip (us), CPU (%)       p50      p99      max  missed   CPU")
    for rate, row in results["loop"].items():
        if "p50_us" in row:
            lines.extend(_mavlink_rows(rate, row))
        if "px4_dds_p50_us" in row:
            lines.extend(_px4_dds_rows(rate, row))
    lines.append("")
    lines.append("health telemetry (us, round trip)     p50      p90      p99      max  missed   CPU")
    for rate, row in results["health"].items():
        lines.append(f"  {rate} Hz, thrust axis, {row['samples']} samples each, in {row['compared_windows']} turns")
        for what, label in (("on", f"health at {row['health_rate_hz']:g} Hz"), ("off", "health off")):
            lines.append(f"    {label:<28s} {row[f'{what}_p50_us']:8.0f} {row[f'{what}_p90_us']:8.0f} "
                         f"{row[f'{what}_p99_us']:8.0f} "
                         f"{row[f'{what}_max_us']:8.0f} {row[f'{what}_missed']:7d} {row[f'{what}_cpu_percent']:5.1f}")
        lines.append(f"    p99 added by health: {row['p99_added_us']:.1f} us")
    lines.append("")
    sim = results["sim"]
    lines.append("simulation (simulated s per wall s)")
    for label, key in (("linear, offline", "linear_x_realtime"), ("rigid_body, offline", "rigid_body_x_realtime"),
                       ("rigid_body, lockstep over UDP (stub + companion run)", "rigid_body_lockstep_x_realtime"),
                       ("rigid_body, lockstep, stub + bare echo", "rigid_body_lockstep_echo_x_realtime")):
        lines.append(f"  {label:<54s} {sim[key]:8.1f}")
    machine = results["machine"]
    lines.append("")
    lines.append(f"machine: {machine['cpu_model']}, {machine['platform']}, {machine['cpu_count']} cores, "
                 f"load {machine['load_average_1min']:.2f} at the end, Python {machine['python']}; "
                 f"run took {machine['duration_s']:.0f} s")
    return "\n".join(lines)
