"""Exceptions raised by :mod:`mavio`."""

from __future__ import annotations

__all__ = ["LinkClosedError", "LinkConfigError", "TlogPathError"]


class LinkConfigError(ValueError):
    """A connection URL, link option or codec setting is invalid."""


class LinkClosedError(ConnectionError):
    """The link was closed by its owner and can no longer be used."""


class TlogPathError(ValueError):
    """A telemetry log cannot be created at the requested path."""
