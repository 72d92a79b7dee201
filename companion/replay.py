"""``companion replay``: feed recorded telemetry through the controller offline.

On a log the companion recorded, every message its output sends (the output is
named in the log's first STATUSTEXT: SET_ACTUATOR_CONTROL_TARGET for
``px4-actuator-control``, every AAC_MIX table for ``ardupilot-lua``; the scenario in
the next, :func:`recorded_scenario`) must equal
the recorded one bit for bit (the float32 wire values), matched by key (the
sample time each answers, plus the group or the table's sequence number). On a foreign log (e.g. a
real ArduCopter flight) there is nothing to compare: the report gives counts,
gaps in the rate samples and what the companion would have commanded.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavio.codec import MavlinkCodec
from mavio.statustext import CHUNK_BYTES
from mavio.tlog import read_tlog
from mixers.errors import ConfigError
from mixers.scenario import Scenario

from .config import ServiceConfig
from .loop import STREAM_END_TEXT, build_loop
from .outputs import OUTPUT_NAMES
from .outputs.base import OUTPUT_TEXT_PREFIX, SCENARIO_TEXT_PREFIX
from .outputs.px4_actuator_control import Px4ActuatorControl

_STATUSTEXT_ID = mavlink.MAVLINK_MSG_ID_STATUSTEXT


@dataclass(slots=True)
class ReplayReport:
    output: str = ""
    records: int = 0
    samples: int = 0
    commands_recomputed: int = 0
    commands_recorded: int = 0
    commands_compared: int = 0
    mismatches: int = 0
    first_mismatches: list[dict[str, object]] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)
    message_counts: dict[str, int] = field(default_factory=dict)
    sample_interval_median_s: float | None = None
    gaps: int = 0
    max_gap_s: float | None = None
    would_command: dict[str, list[float]] = field(default_factory=dict)
    autopilot: list[int] | None = None

    def as_dict(self) -> dict[str, object]:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


def _companion_texts(path: str | Path, component_id: int) -> Iterator[str]:
    """The companion's STATUSTEXTs in the log, in order, MAVLink 2 chunks joined (a chunk shorter
    than the 50-byte field ends its text)."""
    chunks: dict[int, list[str]] = {}
    for _, msg in read_tlog(path):
        if msg.get_srcComponent() != component_id or msg.get_msgId() != _STATUSTEXT_ID:
            continue
        if msg.id == 0:
            yield msg.text
            continue
        if msg.chunk_seq == 0:
            chunks[msg.id] = []
        parts = chunks.get(msg.id)
        if parts is None:
            continue  # a chunk whose first one the log does not have
        parts.append(msg.text)
        if len(msg.text.encode("utf-8", errors="replace")) < CHUNK_BYTES:
            yield "".join(chunks.pop(msg.id))


def _recorded(path: str | Path, component_id: int, prefix: str) -> str | None:
    for text in _companion_texts(path, component_id):
        if text.startswith(prefix):
            return text[len(prefix):]
    return None


def recorded_output(path: str | Path, component_id: int) -> str | None:
    """The output the companion named at the start of the log (STATUSTEXT), if any."""
    return _recorded(path, component_id, OUTPUT_TEXT_PREFIX)


def recorded_scenario(path: str | Path, component_id: int) -> str | None:
    """The scenario the companion named at the start of the log (STATUSTEXT after the output's): a
    shipped scenario's name or a file's absolute path; None for a log that names none (a foreign
    log, or one written before the companion named it)."""
    return _recorded(path, component_id, SCENARIO_TEXT_PREFIX)


def replay_tlog(path: str | Path, config: ServiceConfig, scenario: Scenario) -> ReplayReport:
    """Replay ``path`` through a fresh controller built from ``config`` and ``scenario``.

    The output is the one the log names (else ``config.output``); every message that output
    sends is compared with the recorded one by its key (sample time, group or sequence number).

    Raises
    ------
    ConfigError
        The log names an output this version does not know.
    """
    named = recorded_output(path, config.component_id)
    if named is not None:
        if named not in OUTPUT_NAMES:
            raise ConfigError(f"{path}: recorded with output '{named}', not one of {', '.join(OUTPUT_NAMES)}")
        config = config.replace(output=named)
    codec = MavlinkCodec(config.system_id or 1, config.component_id, dialect="ardupilotmega")
    loop, _ = build_loop(config, scenario, codec.mav)
    output = loop.output
    report = ReplayReport(output=output.name)
    recorded: dict[tuple[int, ...], np.ndarray] = {}
    recomputed: list[tuple[tuple[int, ...], np.ndarray]] = []
    sample_times: list[float] = []
    types: Counter[str] = Counter()
    stream_ended = False
    for time_us, msg in read_tlog(path):
        report.records += 1
        types[msg.get_type()] += 1
        if msg.get_srcComponent() == config.component_id:
            sent = output.compared(msg)
            if sent is not None:
                recorded[sent[0]] = sent[1]
            elif msg.get_msgId() == _STATUSTEXT_ID and msg.id == 0 and msg.text == STREAM_END_TEXT:
                stream_ended = True  # what arrived after this was recorded but never answered
            continue  # our own packets are outputs, not inputs
        if stream_ended:
            continue
        arrival_s = time_us * 1e-6
        commands = loop.handle(msg, arrival_s)
        loop.check_stale(arrival_s)
        sample_time_s = loop.sample_time_s(msg)
        if sample_time_s is not None:
            sample_times.append(sample_time_s)
        for command in commands:
            compared = output.compared(command)
            if compared is not None:
                recomputed.append(compared)
    counters = loop.counters
    report.samples = counters.samples
    report.commands_recomputed = len(recomputed)
    report.commands_recorded = len(recorded)
    report.skipped = {"non_finite": counters.skipped_non_finite, "implausible": counters.skipped_implausible,
                      "not_newer": counters.skipped_not_newer, "early": counters.skipped_early,
                      "unpredicted": counters.skipped_unpredicted, "foreign_messages": counters.foreign_messages}
    report.message_counts = dict(types.most_common())
    report.autopilot = list(loop.autopilot) if loop.autopilot is not None else None
    if recorded:
        seen: set[tuple[int, ...]] = set()
        for key, bits in recomputed:
            expected = recorded.get(key)
            if expected is None:
                _mismatch(report, key, "recomputed a command the log does not have", bits, None)
                continue
            seen.add(key)
            report.commands_compared += 1
            if not np.array_equal(bits, expected):
                _mismatch(report, key, "commands differ", bits, expected)
        for key in sorted(recorded.keys() - seen):
            _mismatch(report, key, "recorded command not reproduced", None, recorded[key])
    _sample_statistics(report, sample_times, scenario.period_s * config.safety.stale_after_periods)
    if recomputed and isinstance(output, Px4ActuatorControl):
        report.would_command = _motor_command_statistics(recomputed, output.motor_count)
    return report


def _motor_command_statistics(recomputed: list[tuple[tuple[int, ...], np.ndarray]],
                              motor_count: int) -> dict[str, list[float]]:
    """min/mean/max per motor of #139 commands (groups of one sample joined in order)."""
    per_sample: dict[int, list[np.ndarray]] = {}
    for (time_usec, _group), bits in recomputed:
        per_sample.setdefault(time_usec, []).append(bits.view(np.float32))
    commands = np.array([np.concatenate(groups)[:motor_count] for groups in per_sample.values()])
    return {"min": commands.min(axis=0).tolist(), "mean": commands.mean(axis=0).tolist(),
            "max": commands.max(axis=0).tolist()}


def _as_floats(bits: np.ndarray | None) -> list[float] | None:
    return None if bits is None else bits.view(np.float32).tolist()


def _mismatch(report: ReplayReport, key: tuple[int, ...], reason: str, got: np.ndarray | None,
              expected: np.ndarray | None) -> None:
    report.mismatches += 1
    if len(report.first_mismatches) < 10:
        report.first_mismatches.append({"time_usec": key[0], "key": list(key), "reason": reason,
                                        "recomputed": _as_floats(got), "recorded": _as_floats(expected)})


def _sample_statistics(report: ReplayReport, times_s: list[float], gap_s: float) -> None:
    if len(times_s) < 2:
        return
    intervals = np.diff(np.array(times_s))
    forward = intervals[intervals > 0]
    if forward.size:
        report.sample_interval_median_s = float(np.median(forward))
    report.gaps = int(np.count_nonzero(intervals > gap_s))
    report.max_gap_s = float(intervals.max())
