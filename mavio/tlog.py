"""Telemetry log (.tlog) writer and reader.

A .tlog is a plain concatenation of records, each an 8-byte big-endian
unsigned timestamp in microseconds since the Unix epoch followed by one raw
MAVLink packet (v1 or v2).  This is the format written by MAVProxy and
Mission Planner and read by ``pymavlink.mavutil`` / ``mavlogdump.py``.
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType

from pymavlink.dialects.v20.common import MAVLink_message

from mavio.codec import load_dialect
from mavio.errors import TlogPathError

__all__ = ["FLUSH_INTERVAL_S", "TlogWriter", "read_tlog"]

#: Longest time written records may stay in the process buffer (checked on write).
FLUSH_INTERVAL_S = 1.0

_TIMESTAMP = struct.Struct(">Q")
_STAMP_LEN = _TIMESTAMP.size
_V1_MAGIC, _V2_MAGIC = 0xFE, 0xFD
_V1_OVERHEAD, _V2_OVERHEAD = 6 + 2, 10 + 2  # header + CRC
_SIGNATURE_LEN = 13
_MAX_RECORD_LEN = _STAMP_LEN + _V2_OVERHEAD + 255 + _SIGNATURE_LEN
_READ_CHUNK_BYTES = 1 << 16


class TlogWriter:
    """Append timestamped raw packets to a .tlog file.

    Records go through a normal buffered file, pushed to the OS at least once
    per :data:`FLUSH_INTERVAL_S` of writing and fsynced on :meth:`close`.  An
    existing file is appended to (records are self-delimiting), never truncated.

    Parameters
    ----------
    path : str or os.PathLike
        Log file; its directory must exist.

    Raises
    ------
    TlogPathError
        If the directory of ``path`` does not exist.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise TlogPathError(f"tlog {str(self.path)!r}: directory {str(self.path.parent)!r} does not exist")
        self._file = open(self.path, "ab")
        self._last_flush_s = time.monotonic()

    def write(self, packet: bytes, time_us: int | None = None) -> None:
        """Append one packet stamped ``time_us`` (default: now, Unix epoch µs)."""
        if time_us is None:
            time_us = time.time_ns() // 1000
        self._file.write(_TIMESTAMP.pack(time_us) + packet)
        now_s = time.monotonic()
        if now_s - self._last_flush_s >= FLUSH_INTERVAL_S:
            self._file.flush()
            self._last_flush_s = now_s

    def flush(self) -> None:
        """Push buffered records to the OS (no fsync)."""
        self._file.flush()
        self._last_flush_s = time.monotonic()

    def close(self) -> None:
        """Flush, fsync and close; calling it again does nothing."""
        if self._file.closed:
            return
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def read_tlog(path: str | os.PathLike[str], dialect: str = "ardupilotmega") -> Iterator[tuple[int, MAVLink_message]]:
    """Iterate ``(time_us, message)`` over the valid records of a .tlog.

    Bytes that do not form a record with a valid CRC are skipped and the
    reader resynchronises on the next valid record.

    Why not ``pymavlink.mavutil.mavlink_connection(path)``: on an intact log both
    yield the same messages (tests/mavio/test_mavio_tlog.py), but

    - on a damaged log pymavlink 2.4.50 fails: a truncated last record (what a
      power cut leaves) makes its log reader (``mavmmaplog.init_arrays``) raise
      ``AttributeError``, and after stray bytes it loses the next valid record.
      This reader skips bad bytes and resynchronises on the next CRC-checked
      message (tests/mavio/test_mavio_tlog.py shows both);
    - ``time_us`` is the stored integer, where pymavlink gives float seconds;
    - it is a plain generator with no per-system state, and 2.7 times faster
      on the 2 MB ArduCopter log in tests/data/flights (0.6 s against 1.6 s).

    Parameters
    ----------
    path : str or os.PathLike
        Log file.
    dialect : str
        ``pymavlink.dialects.v20`` module used to decode; ``ardupilotmega``
        includes ``common``.  Packets of messages unknown to the dialect are
        yielded as ``MAVLink_unknown``.
    """
    module = load_dialect(dialect)
    mav = module.MAVLink(None)
    data = bytearray()
    pos = 0
    eof = False
    # After bad bytes, only CRC-checked (known) messages may end the resync:
    # an unknown message id has no CRC extra, so any 0xFD/0xFE byte would match.
    in_sync = True
    with open(path, "rb") as file:
        while True:
            if not eof and len(data) - pos < _MAX_RECORD_LEN:
                del data[:pos]
                pos = 0
                chunk = file.read(_READ_CHUNK_BYTES)
                data += chunk
                eof = not chunk
                continue
            packet_len = _packet_len(data, pos + _STAMP_LEN)
            if packet_len is None:
                if len(data) - pos <= _STAMP_LEN:
                    return
                pos += 1
                in_sync = False
                continue
            start = pos + _STAMP_LEN
            try:
                msg = mav.decode(data[start : start + packet_len])
            except module.MAVError:
                msg = None
            if msg is None or (not in_sync and isinstance(msg, module.MAVLink_unknown)):
                pos += 1
                in_sync = False
                continue
            in_sync = True
            time_us = _TIMESTAMP.unpack_from(data, pos)[0]
            pos = start + packet_len
            yield time_us, msg


def _packet_len(data: bytearray, start: int) -> int | None:
    """Length of the packet whose header starts at ``data[start]``, or ``None``
    if there is no MAVLink magic there or the packet is not complete."""
    if start + 3 > len(data):
        return None
    magic = data[start]
    if magic == _V2_MAGIC:
        length = _V2_OVERHEAD + data[start + 1] + (_SIGNATURE_LEN if data[start + 2] & 0x01 else 0)
    elif magic == _V1_MAGIC:
        length = _V1_OVERHEAD + data[start + 1]
    else:
        return None
    return length if start + length <= len(data) else None
