"""A thin pymavlink codec: encode with one local system/component, parse without raising.

:class:`MavlinkCodec` wraps one pymavlink ``MAVLink`` object for encoding and
keeps one parser per source for received bytes; malformed input is counted,
never raised.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any

from pymavlink.dialects.v20.common import MAVLink_message

from mavio.errors import LinkConfigError
from mavio.signing import SigningGuard

__all__ = ["MavlinkCodec", "load_dialect"]

_SETUP_SIGNING_ID = 256  # MAVLINK_MSG_ID_SETUP_SIGNING, the same in every dialect


def load_dialect(name: str) -> ModuleType:
    """Import ``pymavlink.dialects.v20.<name>``.

    Raises
    ------
    LinkConfigError
        If there is no such dialect.
    """
    if not name.isidentifier():
        raise LinkConfigError(f"MAVLink dialect {name!r} is not a module name")
    try:
        return importlib.import_module(f"pymavlink.dialects.v20.{name}")
    except ModuleNotFoundError:
        raise LinkConfigError(f"unknown MAVLink dialect {name!r}") from None


class MavlinkCodec:
    """MAVLink 2 encoder/parser for one local system/component.

    Parsing keeps one parser state per ``source`` (the key the link passes to
    ``on_bytes``), so byte streams from several TCP clients never interleave in
    one half-parsed frame; with ``datagram=True`` (UDP) the state is reset first,
    because a datagram holds whole packets and a truncated one must not swallow
    the next.

    Parameters
    ----------
    system_id, component_id : int
        Source ids written into encoded packets (0-255).
    dialect : str
        Name of a ``pymavlink.dialects.v20`` module.
    signing : SigningGuard, optional
        Sign every encoded packet and check every received one (see :mod:`mavio.signing`);
        the encoder and all per-source parsers share its state.

    Attributes
    ----------
    mav : pymavlink MAVLink object
        Use it to build messages, e.g. ``codec.mav.heartbeat_encode(...)``.
    bad_packets : int
        Malformed chunks or packets with a bad CRC seen by :meth:`parse`.
    unknown_messages : int
        Valid packets whose message id the dialect does not know (dropped).
    refused_setup_signing : int
        SETUP_SIGNING packets dropped: a key never comes from the link.
    """

    #: Parser states kept for distinct sources; the oldest is forgotten beyond this.
    MAX_SOURCES = 32

    def __init__(self, system_id: int, component_id: int, dialect: str = "common",
                 signing: SigningGuard | None = None) -> None:
        for name, value in (("system_id", system_id), ("component_id", component_id)):
            if not 0 <= value <= 255:
                raise LinkConfigError(f"{name} {value!r} out of range 0-255")
        self._module = load_dialect(dialect)
        self.signing = signing
        self.mav = self._new_mav(system_id, component_id)
        self._bad_data_type = self._module.MAVLink_bad_data
        self._unknown_type = self._module.MAVLink_unknown
        self._parsers: dict[object, Any] = {}  # pymavlink MAVLink objects (untyped)
        self.bad_packets = 0
        self.unknown_messages = 0
        self.refused_setup_signing = 0

    def _new_mav(self, system_id: int, component_id: int):
        mav = self._module.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        # Robust mode returns BAD_DATA pseudo-messages instead of raising.
        mav.robust_parsing = True
        if self.signing is not None:
            self.signing.attach(mav)
        return mav

    def encode(self, msg: MAVLink_message) -> bytes:
        """Pack ``msg`` into a MAVLink 2 packet and advance the sequence number."""
        if self.signing is not None:
            self.signing.refresh_timestamp()
        data = msg.pack(self.mav)
        # pack() alone does not advance seq (MAVLink.send would); receivers use
        # seq gaps to measure packet loss.
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def _parser(self, source: object, datagram: bool):
        parser = self._parsers.get(source)
        if parser is None:
            if len(self._parsers) >= self.MAX_SOURCES:
                del self._parsers[next(iter(self._parsers))]
            parser = self._parsers[source] = self._new_mav(self.mav.srcSystem, self.mav.srcComponent)
        elif datagram and (parser.buf_index or parser.buf):
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = self._module.HEADER_LEN_V1 + 2
        return parser

    def forget_sources(self) -> None:
        """Drop every source's parser state (a re-opened link reuses source keys)."""
        self._parsers.clear()

    def parse(self, data: bytes, source: object = None, *, datagram: bool = False) -> list[MAVLink_message]:
        """Feed bytes received from ``source``; return the complete valid messages (possibly none)."""
        msgs = self._parser(source, datagram).parse_buffer(data)
        if msgs is None:
            return []
        good = [m for m in msgs if not isinstance(m, (self._bad_data_type, self._unknown_type))]
        if len(good) != len(msgs):
            for m in msgs:
                if isinstance(m, self._unknown_type):
                    self.unknown_messages += 1
                elif isinstance(m, self._bad_data_type) and m.reason != "Invalid signature":
                    self.bad_packets += 1  # signature refusals are counted by kind in SigningGuard.refused
        if any(m.get_msgId() == _SETUP_SIGNING_ID for m in good):
            self.refused_setup_signing += sum(m.get_msgId() == _SETUP_SIGNING_ID for m in good)
            good = [m for m in good if m.get_msgId() != _SETUP_SIGNING_ID]
        return good
