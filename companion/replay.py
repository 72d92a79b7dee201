"""``companion replay``: feed recorded telemetry through the controller offline.

What a log is read as comes from the output registry (:data:`companion.outputs.OUTPUTS`, each entry's
``log``): a MAVLink .tlog for the MAVLink outputs, a DDS record file (:mod:`ddsio.record`, told apart
by its magic) for ``px4-dds``. On a log the companion recorded, every message its output sends and
names in :meth:`~companion.outputs.base.AutopilotOutput.compared` (SET_ACTUATOR_CONTROL_TARGET for
``px4-actuator-control``, every AAC_MIX table for ``ardupilot-lua``, ActuatorMotors and
VehicleThrustSetpoint for ``px4-dds``) must equal the recorded one bit for bit (the float32 wire
values), matched by key (the sample time each answers, plus the group, the table's sequence number
or the topic). A .tlog names its output in its first STATUSTEXT and the scenario it was flown with in
the next (:func:`recorded_scenario`); a DDS record is px4-dds's, and the same run's .tlog beside it
brings what came over MAVLink (operators' setpoints) and names the scenario. On a foreign log (e.g.
a real ArduCopter flight) there is nothing to compare: the report gives counts, gaps in the rate
samples and what the companion would have commanded.
"""

from __future__ import annotations

import heapq
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavio.codec import MavlinkCodec
from mavio.statustext import CHUNK_BYTES
from mavio.tlog import read_tlog
from mixers.errors import ConfigError
from mixers.scenario import Scenario

from .config import ServiceConfig
from .loop import STREAM_END_TEXT, ControlLoop, build_loop
from .outputs import LOG_DDS_RECORD, LOG_TLOG, OUTPUT_NAMES, OUTPUTS
from .outputs.base import OUTPUT_TEXT_PREFIX, SCENARIO_TEXT_PREFIX

_STATUSTEXT_ID = mavlink.MAVLINK_MSG_ID_STATUSTEXT
#: First bytes of a DDS record file (ddsio.record.MAGIC; not imported: the base install has no ddsio).
_DDS_RECORD_MAGIC = b"DDSREC\x00\x01"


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


#: One log record: (time in s, the message, sent by the companion, its name for the counts).
Record = tuple[float, Any, bool, str]


def log_kind(path: str | Path) -> str:
    """:data:`~companion.outputs.LOG_DDS_RECORD` for a DDS record file, else :data:`~companion.outputs.LOG_TLOG`."""
    with open(path, "rb") as file:
        return LOG_DDS_RECORD if file.read(len(_DDS_RECORD_MAGIC)) == _DDS_RECORD_MAGIC else LOG_TLOG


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
    """The output the companion named at the start of a .tlog (STATUSTEXT), if any."""
    return _recorded(path, component_id, OUTPUT_TEXT_PREFIX)


def recorded_scenario(path: str | Path, component_id: int) -> str | None:
    """The scenario the companion named at the start of the log (STATUSTEXT after the output's): a
    shipped scenario's name or a file's absolute path; None for a log that names none (a foreign
    log, or one written before the companion named it)."""
    return _recorded(path, component_id, SCENARIO_TEXT_PREFIX)


def _output_of(path: str | Path, kind: str, config: ServiceConfig) -> str:
    """The output a log was recorded with: named in a .tlog, else the only one (or the configured one)
    whose registry entry reads this kind of log."""
    if kind == LOG_TLOG:
        named = recorded_output(path, config.component_id)
        if named is not None and named not in OUTPUT_NAMES:
            raise ConfigError(f"{path}: recorded with output '{named}', not one of {', '.join(OUTPUT_NAMES)}")
        if named is not None:
            return named
    readers = [name for name, entry in OUTPUTS.items() if entry.log == kind]
    if config.output in readers:
        return config.output
    if len(readers) == 1:
        return readers[0]
    raise ConfigError(f"{path}: a {kind} log, which output {config.output} does not write; --output one of "
                      f"{', '.join(readers)}")


def _tlog_records(path: str | Path, component_id: int) -> Iterator[Record]:
    """A .tlog's messages; what arrived after the companion's stream-end STATUSTEXT is left out (never answered)."""
    stream_ended = False
    for time_us, msg in read_tlog(path):
        ours = msg.get_srcComponent() == component_id
        if ours and msg.get_msgId() == _STATUSTEXT_ID and msg.id == 0 and msg.text == STREAM_END_TEXT:
            stream_ended = True
        if ours or not stream_ended:
            yield time_us * 1e-6, msg, ours, msg.get_type()


def _dds_records(path: str | Path, release: str) -> Iterator[Record]:
    """A DDS record's samples decoded with ``release``'s layouts (the companion's setpoint topic too). What
    arrived after the last sample the companion sent is left out: the stream had ended (``--max-steps``),
    and the link took samples it did not answer before it closed."""
    from ddsio import decode_record, message_types, read_records  # the optional extra dds

    from .outputs.px4_dds import SETPOINT_TOPIC

    setpoint_type = message_types(release)["vehicle_attitude_setpoint"][0]
    last_sent = max((i for i, record in enumerate(read_records(path)) if record.direction == "out"), default=-1)
    for i, record in enumerate(read_records(path)):
        if i > last_sent:
            return
        if record.topic.endswith("/" + SETPOINT_TOPIC):
            sample = setpoint_type.deserialize(record.payload)
        else:
            sample = decode_record(record, release)
        yield record.time_us * 1e-6, sample, record.direction == "out", record.topic


def replay_log(path: str | Path, config: ServiceConfig, scenario: Scenario,
               tlog: str | Path | None = None) -> ReplayReport:
    """Replay ``path`` (a .tlog or a DDS record) through a fresh controller built from ``config`` and
    ``scenario``; the output is the one the log was recorded with (:func:`_output_of`). With a DDS
    record, ``tlog`` is the same run's .tlog: what came over MAVLink (operators' attitude setpoints)
    joins the DDS samples in the order the two files' stamps give (one clock, stamped on arrival in
    one thread, before each was handled).

    Raises
    ------
    ConfigError
        The log names an output this version does not know, or is of a kind the configured output
        does not write while several others do; a ``tlog`` beside a .tlog.
    """
    kind = log_kind(path)
    if tlog is not None and kind != LOG_DDS_RECORD:
        raise ConfigError(f"--tlog {tlog}: only beside a DDS record; {path} is a .tlog itself")
    config = config.replace(output=_output_of(path, kind, config))
    codec = MavlinkCodec(config.system_id or 1, config.component_id, dialect="ardupilotmega")
    loop, _ = build_loop(config, scenario, codec.mav)
    if kind == LOG_TLOG:
        return _replay(_tlog_records(path, config.component_id), loop, scenario, config, loop.handle,
                       loop.sample_time_s)
    records = _dds_records(path, config.px4_dds.release)
    if tlog is not None:
        records = heapq.merge(records, _tlog_records(tlog, config.component_id), key=lambda record: record[0])
    return _replay(records, loop, scenario, config, _feed_either(loop), _either_sample_time(loop))


def _feed_either(loop: ControlLoop) -> Callable[[Any, float], list[Any]]:
    """MAVLink messages to :meth:`ControlLoop.handle`, the output's own link's to :meth:`ControlLoop.handle_input`."""
    def feed(item: Any, arrival_s: float) -> list[Any]:
        if isinstance(item, mavlink.MAVLink_message):
            return loop.handle(item, arrival_s)
        return loop.handle_input(item, arrival_s)

    return feed


def _either_sample_time(loop: ControlLoop) -> Callable[[Any], float | None]:
    def sample_time_s(item: Any) -> float | None:
        if isinstance(item, mavlink.MAVLink_message):
            return loop.sample_time_s(item)
        sample = loop.output.read_sample(item)
        return None if sample is None else sample[0]

    return sample_time_s


def _replay(records: Iterable[Record], loop: ControlLoop, scenario: Scenario, config: ServiceConfig,
            feed: Callable[[Any, float], list[Any]], sample_time: Callable[[Any], float | None]) -> ReplayReport:
    output = loop.output
    report = ReplayReport(output=output.name)
    recorded: dict[tuple[int, ...], np.ndarray] = {}
    recomputed: list[tuple[tuple[int, ...], np.ndarray]] = []
    motor_commands: list[tuple[int, int, np.ndarray]] = []
    sample_times: list[float] = []
    types: Counter[str] = Counter()
    for arrival_s, item, ours, name in records:
        report.records += 1
        types[name] += 1
        if ours:
            sent = output.compared(item)
            if sent is not None:
                recorded[sent[0]] = sent[1]
            continue  # our own packets are outputs, not inputs
        commands = feed(item, arrival_s)
        loop.check_stale(arrival_s)
        sample_time_s = sample_time(item)
        if sample_time_s is not None:
            sample_times.append(sample_time_s)
        for command in commands:
            compared = output.compared(command)
            if compared is not None:
                recomputed.append(compared)
            carried = output.motor_commands(command)
            if carried is not None:
                motor_commands.append(carried)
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
    if motor_commands:
        report.would_command = _motor_command_statistics(motor_commands, output.motor_count)
    return report


def _motor_command_statistics(carried: list[tuple[int, int, np.ndarray]], motor_count: int) -> dict[str, list[float]]:
    """min/mean/max per motor of the commands the output's messages carry (each sample's pieces in order)."""
    per_sample: dict[int, np.ndarray] = {}
    for key, first, values in carried:
        commands = per_sample.setdefault(key, np.full(motor_count, np.nan, dtype=np.float32))
        piece = values[:max(0, motor_count - first)]
        commands[first:first + piece.size] = piece
    table = np.array(list(per_sample.values()))
    return {"min": table.min(axis=0).tolist(), "mean": table.mean(axis=0).tolist(), "max": table.max(axis=0).tolist()}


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
