"""Exceptions raised by :mod:`ddsio`: each message is one line naming the field or topic and the value."""

from __future__ import annotations

__all__ = [
    "DdsConfigError",
    "DdsLinkClosedError",
    "DdsPeerLostError",
    "DdsTimeoutError",
    "RecordFormatError",
    "RecordPathError",
    "TopicNotFoundError",
    "TopicVersionMismatchError",
]


class DdsConfigError(ValueError):
    """A release, namespace, domain id, topic base name or rate is invalid."""


class TopicVersionMismatchError(ValueError):
    """The peer's topic carries a message version other than the configured release's layout."""


class RecordPathError(ValueError):
    """A DDS record file cannot be created at the requested path."""


class RecordFormatError(ValueError):
    """A DDS record file is not in the format :mod:`ddsio.record` writes."""


class DdsLinkClosedError(ConnectionError):
    """The link was closed by its owner and can no longer be used."""


class DdsPeerLostError(ConnectionError):
    """Every remote endpoint that had matched a topic went away (e.g. the XRCE agent or PX4 stopped)."""


class DdsTimeoutError(ConnectionError, TimeoutError):
    """A bounded wait ended with nothing received (also a :class:`TimeoutError`)."""


class TopicNotFoundError(DdsTimeoutError):
    """No remote participant offered the topic within the discovery timeout."""
