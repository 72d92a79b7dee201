"""``companion replay``: feed recorded telemetry through the controller offline.

On a log the companion recorded, every recomputed SET_ACTUATOR_CONTROL_TARGET
must equal the recorded one bit for bit (the float32 wire values), matched by
``time_usec`` (the sample time each command answers). On a foreign log (e.g. a
real ArduCopter flight) there is nothing to compare: the report gives counts,
gaps in the rate samples and what the companion would have commanded.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavio.codec import MavlinkCodec
from mavio.tlog import read_tlog
from mixers.scenario import Scenario

from .config import ServiceConfig
from .loop import STREAM_END_TEXT, build_loop

_COMMAND_ID = mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET
_STATUSTEXT_ID = mavlink.MAVLINK_MSG_ID_STATUSTEXT


@dataclass(slots=True)
class ReplayReport:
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


def _float32_bits(values) -> np.ndarray:
    return np.asarray(values, dtype=np.float32).view(np.uint32)


def replay_tlog(path: str | Path, config: ServiceConfig, scenario: Scenario) -> ReplayReport:
    """Replay ``path`` through a fresh controller built from ``config`` and ``scenario``."""
    codec = MavlinkCodec(config.system_id or 1, config.component_id, dialect="ardupilotmega")
    loop, _ = build_loop(config, scenario, codec.mav)
    report = ReplayReport()
    recorded: dict[int, np.ndarray] = {}
    recomputed: list[tuple[int, np.ndarray]] = []
    sample_times: list[float] = []
    types: Counter[str] = Counter()
    stream_ended = False
    for time_us, msg in read_tlog(path):
        report.records += 1
        types[msg.get_type()] += 1
        if msg.get_srcComponent() == config.component_id:
            if msg.get_msgId() == _COMMAND_ID:
                recorded[msg.time_usec] = _float32_bits(msg.controls)
            elif msg.get_msgId() == _STATUSTEXT_ID and msg.id == 0 and msg.text == STREAM_END_TEXT:
                # Whole text, one unchunked message (id 0): a chunk of a longer text, such as the
                # empty last chunk of a 100-byte one, is never the marker.
                stream_ended = True  # what arrived after this was recorded but never answered
            continue  # our own packets are outputs, not inputs
        if stream_ended:
            continue
        arrival_s = time_us * 1e-6
        command = loop.handle(msg, arrival_s)
        loop.check_stale(arrival_s)
        sample_time_s = loop.sample_time_s(msg)
        if sample_time_s is not None:
            sample_times.append(sample_time_s)
        if command is not None:
            recomputed.append((command.time_usec, _float32_bits(command.controls)))
    counters = loop.counters
    report.samples = counters.samples
    report.commands_recomputed = len(recomputed)
    report.commands_recorded = len(recorded)
    report.skipped = {"non_finite": counters.skipped_non_finite, "implausible": counters.skipped_implausible,
                      "not_newer": counters.skipped_not_newer, "foreign_messages": counters.foreign_messages}
    report.message_counts = dict(types.most_common())
    report.autopilot = list(loop.autopilot) if loop.autopilot is not None else None
    if recorded:
        seen: set[int] = set()
        for time_usec, bits in recomputed:
            expected = recorded.get(time_usec)
            if expected is None:
                _mismatch(report, time_usec, "recomputed a command the log does not have", bits, None)
                continue
            seen.add(time_usec)
            report.commands_compared += 1
            if not np.array_equal(bits, expected):
                _mismatch(report, time_usec, "commands differ", bits, expected)
        for time_usec in recorded.keys() - seen:
            _mismatch(report, time_usec, "recorded command not reproduced", None, recorded[time_usec])
    _sample_statistics(report, sample_times, scenario.period_s * config.safety.stale_after_periods)
    if recomputed:
        commands = np.array([bits for _, bits in recomputed]).view(np.float32)[:, :scenario.frame.motor_count]
        report.would_command = {"min": commands.min(axis=0).tolist(), "mean": commands.mean(axis=0).tolist(),
                                "max": commands.max(axis=0).tolist()}
    return report


def _as_floats(bits: np.ndarray | None) -> list[float] | None:
    return None if bits is None else bits.view(np.float32).tolist()


def _mismatch(report: ReplayReport, time_usec: int, reason: str, got: np.ndarray | None,
              expected: np.ndarray | None) -> None:
    report.mismatches += 1
    if len(report.first_mismatches) < 10:
        report.first_mismatches.append({"time_usec": time_usec, "reason": reason, "recomputed": _as_floats(got),
                                        "recorded": _as_floats(expected)})


def _sample_statistics(report: ReplayReport, times_s: list[float], gap_s: float) -> None:
    if len(times_s) < 2:
        return
    intervals = np.diff(np.array(times_s))
    forward = intervals[intervals > 0]
    if forward.size:
        report.sample_interval_median_s = float(np.median(forward))
    report.gaps = int(np.count_nonzero(intervals > gap_s))
    report.max_gap_s = float(intervals.max())
