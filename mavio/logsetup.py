"""The one log format of both programs (``companion`` and ``sitl-stub``), on stderr.

Text: ``2026-12-15 02:40:00,123 WARNING companion.service: message``; with ``json_lines`` one
JSON object per line with the keys ``time``, ``level``, ``logger``, ``message`` (and
``exception`` when there is one), for log collectors.
"""

from __future__ import annotations

import json
import logging
import sys

__all__ = ["LOG_FORMAT", "LOG_LEVELS", "JsonLogFormatter", "configure_logging"]

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


class JsonLogFormatter(logging.Formatter):
    """One JSON object per record: ``{"time": ..., "level": ..., "logger": ..., "message": ...}``."""

    def format(self, record: logging.LogRecord) -> str:
        entry = {"time": self.formatTime(record, "%Y-%m-%dT%H:%M:%S"), "level": record.levelname,
                 "logger": record.name, "message": record.getMessage()}
        if record.exc_info:
            entry["exception"] = self.formatException(record.exc_info)
        return json.dumps(entry)


def configure_logging(level: str, *, json_lines: bool = False) -> None:
    """Send every logger's records at ``level`` and above to stderr in the format above."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonLogFormatter() if json_lines else logging.Formatter(LOG_FORMAT))
    logging.basicConfig(level=level, handlers=[handler], force=True)
