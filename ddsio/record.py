"""DDS record files: the samples a link sent and received, as the bytes on the wire (the .tlog of DDS).

A file is the 8-byte magic :data:`MAGIC` followed by records, each written whole in one call::

    offset  size  field
    0       8     time_us: microseconds since the Unix epoch, unsigned, big-endian (as in a .tlog)
    8       1     direction: b"I" received, b"O" sent
    9       1     topic name length T (1..255)
    10      1     type name length N (1..255)
    11      2     payload length P, unsigned big-endian (4..65535)
    13      T     DDS topic name, ASCII (``rt/fmu/in/actuator_motors``)
    13+T    N     DDS type name, ASCII (``px4_msgs::msg::dds_::ActuatorMotors_``)
    13+T+N  P     the serialised sample with its 4-byte encapsulation header (``00 01 00 00``)

Habits of :mod:`mavio.tlog`: the file is appended to, never truncated; records go through a
buffered file pushed to the OS at least once per :data:`FLUSH_INTERVAL_S` and fsynced on close; a
truncated last record (what a power cut leaves) ends the reading quietly. Unlike a .tlog, a record
is not self-checking, so bytes that do not parse as a record are an error
(:class:`~ddsio.errors.RecordFormatError` naming the offset), not skipped.

Decoding a recorded payload (:func:`decode_record`) gives back the sample, and serialising that
sample again gives the recorded bytes bit for bit (tests/ddsio/test_record.py). A received payload
may end in up to 3 bytes more, of no meaning: Cyclone pads serialised data to a multiple of 4 bytes
on the wire without clearing the pad (and leaves the encapsulation options at 0, where XTypes would
count the pad), and a record keeps what arrived (tests/ddsio/test_px4_peer_e2e.py).
"""

from __future__ import annotations

import os
import re
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

from cyclonedds.idl import IdlStruct

from ddsio.errors import RecordFormatError, RecordPathError
from ddsio.px4_msgs import dds_type_name, message_types

__all__ = [
    "FLUSH_INTERVAL_S",
    "MAGIC",
    "DdsRecord",
    "DdsRecorder",
    "decode_record",
    "read_records",
]

#: First bytes of every record file.
MAGIC = b"DDSREC\x00\x01"
#: Longest time written records may stay in the process buffer.
FLUSH_INTERVAL_S = 1.0

_HEADER = struct.Struct(">QcBBH")
_DIRECTIONS = {b"I": "in", b"O": "out"}
_CODES = {name: code for code, name in _DIRECTIONS.items()}
_MIN_PAYLOAD_BYTES = 4  # the encapsulation header alone
_READ_CHUNK_BYTES = 1 << 16
_BASE_OF = re.compile(r"^rt/(?:.+/)?fmu/(?:in|out)/([a-z0-9_]+?)(?:_v\d+)?$")


@dataclass(frozen=True, slots=True)
class DdsRecord:
    """One recorded sample.

    Attributes
    ----------
    time_us : int
        When it was sent or taken, µs since the Unix epoch.
    direction : str
        ``"in"`` (received) or ``"out"`` (sent).
    topic : str
        DDS topic name.
    type_name : str
        DDS type name.
    payload : bytes
        The serialised sample, encapsulation header included.
    """

    time_us: int
    direction: str
    topic: str
    type_name: str
    payload: bytes


def _encode(record: DdsRecord) -> bytes:
    topic = record.topic.encode("ascii")
    type_name = record.type_name.encode("ascii")
    for label, value in (("topic", topic), ("type name", type_name)):
        if not 1 <= len(value) <= 255:
            raise RecordFormatError(f"record {label} {value!r}: length {len(value)} is outside 1..255")
    if not _MIN_PAYLOAD_BYTES <= len(record.payload) <= 0xFFFF:
        raise RecordFormatError(f"record payload of {len(record.payload)} B on {record.topic}: outside 4..65535 B")
    if record.direction not in _CODES:
        raise RecordFormatError(f"record direction {record.direction!r}: use 'in' or 'out'")
    header = _HEADER.pack(record.time_us, _CODES[record.direction], len(topic), len(type_name), len(record.payload))
    return header + topic + type_name + record.payload


class DdsRecorder:
    """Append DDS samples to a record file.

    Parameters
    ----------
    path : str or os.PathLike
        Record file; its directory must exist. A new or empty file gets :data:`MAGIC` first; an
        existing one must already be a record file.

    Raises
    ------
    RecordPathError
        If the directory of ``path`` does not exist.
    RecordFormatError
        If ``path`` exists, is not empty and does not start with :data:`MAGIC`.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise RecordPathError(f"record file {str(self.path)!r}: directory {str(self.path.parent)!r} does not exist")
        if self.path.exists() and self.path.stat().st_size:
            with open(self.path, "rb") as existing:
                start = existing.read(len(MAGIC))
            if start != MAGIC:
                raise RecordFormatError(f"record file {str(self.path)!r} starts with {start!r}, not {MAGIC!r}: "
                                        f"not appending to a file of another format")
        self._file = open(self.path, "ab")
        if self._file.tell() == 0:
            self._file.write(MAGIC)
            self._file.flush()  # a reader may open the file before the first record is pushed
        self._last_flush_s = time.monotonic()

    def write(self, direction: str, topic: str, type_name: str, payload: bytes, time_us: int | None = None) -> None:
        """Append one sample (``direction`` ``"in"`` or ``"out"``) stamped ``time_us`` (default: now)."""
        if time_us is None:
            time_us = time.time_ns() // 1000
        self._file.write(_encode(DdsRecord(time_us, direction, topic, type_name, payload)))
        now_s = time.monotonic()
        if now_s - self._last_flush_s >= FLUSH_INTERVAL_S:
            self.flush()

    def flush(self) -> None:
        """Push buffered records to the OS (no fsync)."""
        self._file.flush()
        self._last_flush_s = time.monotonic()

    @property
    def closed(self) -> bool:
        return self._file.closed

    def close(self) -> None:
        """Flush, fsync and close; calling it again does nothing."""
        if self._file.closed:
            return
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def __enter__(self) -> DdsRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def read_records(path: str | os.PathLike[str]) -> Iterator[DdsRecord]:
    """Iterate the records of a record file; a truncated last record is ignored.

    Raises
    ------
    RecordFormatError
        If the file does not start with :data:`MAGIC`, or a complete record is malformed (the
        message names its byte offset).
    """
    with open(path, "rb") as file:
        if file.read(len(MAGIC)) != MAGIC:
            raise RecordFormatError(f"{str(path)!r} is not a DDS record file (no {MAGIC!r} at the start)")
        data = bytearray()
        base_offset = len(MAGIC)  # file offset of data[0]
        eof = False
        while True:
            if not eof:
                chunk = file.read(_READ_CHUNK_BYTES)
                eof = not chunk
                data += chunk
            pos = 0
            while len(data) - pos >= _HEADER.size:
                time_us, code, topic_len, type_len, payload_len = _HEADER.unpack_from(data, pos)
                end = pos + _HEADER.size + topic_len + type_len + payload_len
                if end > len(data):
                    break
                yield _parse(data, pos, base_offset + pos, time_us, code, topic_len, type_len, payload_len)
                pos = end
            del data[:pos]
            base_offset += pos
            if eof:
                return


def _parse(data: bytearray, pos: int, offset: int, time_us: int, code: bytes, topic_len: int, type_len: int,
           payload_len: int) -> DdsRecord:
    if code not in _DIRECTIONS:
        raise RecordFormatError(f"record at byte {offset}: direction {code!r} is neither b'I' nor b'O'")
    if not (topic_len and type_len) or payload_len < _MIN_PAYLOAD_BYTES:
        raise RecordFormatError(f"record at byte {offset}: lengths topic {topic_len}, type {type_len}, "
                                f"payload {payload_len} B are not those of a sample")
    start = pos + _HEADER.size
    try:
        topic = data[start:start + topic_len].decode("ascii")
        type_name = data[start + topic_len:start + topic_len + type_len].decode("ascii")
    except UnicodeDecodeError:
        raise RecordFormatError(f"record at byte {offset}: topic or type name is not ASCII") from None
    payload_start = start + topic_len + type_len
    payload = bytes(data[payload_start:payload_start + payload_len])
    return DdsRecord(time_us, _DIRECTIONS[code], topic, type_name, payload)


def decode_record(record: DdsRecord, release: str) -> IdlStruct:
    """The sample a record holds, decoded with ``release``'s layout of its topic.

    Raises
    ------
    RecordFormatError
        If the topic is not one of PX4's, or its type name is not the release's type of that topic.
    """
    hit = _BASE_OF.match(record.topic)
    types = message_types(release)
    if not hit or hit.group(1) not in types:
        raise RecordFormatError(f"record topic {record.topic!r} is not a PX4 topic ddsio knows")
    cls, _version = types[hit.group(1)]
    if dds_type_name(cls) != record.type_name:
        raise RecordFormatError(f"record type {record.type_name!r} on {record.topic} is not {dds_type_name(cls)!r}")
    return cls.deserialize(record.payload)
