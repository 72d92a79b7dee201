"""STATUSTEXT with MAVLink 2 chunking, for texts longer than the 50-byte field.

A text that fits goes out as one message with ``id = 0``. A longer one is split
into 50-byte chunks sharing a non-zero ``id`` with ``chunk_seq`` 0, 1, ...; a
receiver knows a chunk is the last when its text holds a NUL, so a text whose
length is an exact multiple of 50 ends with an empty chunk.
"""

from __future__ import annotations

from types import ModuleType

CHUNK_BYTES = 50


class StatustextEncoder:
    """Builds STATUSTEXT messages with a rolling chunk-group id (1..65535).

    Parameters
    ----------
    dialect : module
        The pymavlink dialect module whose ``MAVLink_statustext_message`` to build.
    """

    def __init__(self, dialect: ModuleType) -> None:
        self._message = dialect.MAVLink_statustext_message
        self._last_id = 0

    def messages(self, severity: int, text: str) -> list:
        """The message(s) carrying ``text`` (UTF-8; undecodable characters replaced)."""
        data = text.encode("utf-8", errors="replace")
        if len(data) <= CHUNK_BYTES:
            return [self._message(severity, data, 0, 0)]
        self._last_id = self._last_id % 65535 + 1
        chunks = [data[i:i + CHUNK_BYTES] for i in range(0, len(data) + 1, CHUNK_BYTES)]
        return [self._message(severity, chunk, self._last_id, seq) for seq, chunk in enumerate(chunks)]
