"""A thin pymavlink codec: encode with one local system/component, parse without raising.

:class:`MavlinkCodec` wraps one pymavlink ``MAVLink`` object for encoding and
keeps one parser per source for received bytes; malformed input is counted,
never raised.

Datagrams take a lean path: a UDP datagram holds whole packets, so each unsigned
MAVLink 2 packet in it is framed from its header, checked with fastcrc and unpacked
straight into pymavlink's message class. The objects are the ones pymavlink's parser
builds (tests compare every message type of the dialect), in under half of its time
(ATTITUDE 0.47, SET_ACTUATOR_CONTROL_TARGET 0.43 of pymavlink's time, measured here).
Anything else (MAVLink 1, signed packets, junk, a truncated packet, a parser with a
signing key) goes through pymavlink's parser, as before.

Encoding without signing takes the same kind of lean path: the message's fields in wire
order through its class's ``struct.Struct``, trailing zeros trimmed, header and fastcrc
CRC, and the packet bookkeeping pymavlink's ``pack`` leaves on the message (header,
payload, buffer, CRC), byte for byte pymavlink's packet (tests compare every message
type), in three quarters of ``pack``'s time (#139: 1.9 against 2.5 us warm, measured here);
with signing on, ``pack`` signs as before.
"""

from __future__ import annotations

import importlib
import operator
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from pymavlink.dialects.v20.common import MAVLink_message

from mavio.errors import LinkConfigError
from mavio.signing import SigningGuard

__all__ = ["MavlinkCodec", "load_dialect"]

_SETUP_SIGNING_ID = 256  # MAVLINK_MSG_ID_SETUP_SIGNING, the same in every dialect
_MAGIC_V2 = 0xFD
_HEADER_LEN_V2 = 10
_CRC_LEN = 2
_MIN_PACKET_LEN_V2 = _HEADER_LEN_V2 + _CRC_LEN


@dataclass(frozen=True, slots=True)
class _MessageLayout:
    """What the lean decoder and encoder need of one pymavlink message class.

    ``fields`` gives, in declaration (constructor) order, each field's index in the
    unpacked wire tuple and its element count (1: a scalar or a string). ``wire_values``
    reads a message's fields in wire order (a char field as the raw bytes pymavlink packs);
    ``arrays`` gives the position and element count of each numeric array among them;
    ``plain``: the unpacked wire tuple is the constructor's argument list as it is.
    """

    cls: type
    crc_extra: bytes
    unpacker: Any
    fields: tuple[tuple[int, int], ...]
    string_fields: tuple[int, ...]
    wire_values: Callable[[Any], tuple[Any, ...]]
    arrays: tuple[tuple[int, int], ...]
    msg_id_bytes: bytes
    plain: bool


def _as_tuple(getter: Callable[[Any], Any]) -> Callable[[Any], tuple[Any, ...]]:
    """attrgetter of one name returns the value itself; the encoder wants a tuple."""
    return lambda msg: (getter(msg),)


def _is_plain(cls: Any) -> bool:
    """Whether the unpacked wire tuple already is the constructor's argument list: fields in
    declaration order on the wire, no arrays, no strings (ATTITUDE, HIGHRES_IMU, ...)."""
    return (list(cls.orders) == list(range(len(cls.orders))) and not any(cls.array_lengths)
            and "char" not in cls.fieldtypes)


def _layouts(module: ModuleType) -> dict[int, _MessageLayout]:
    layouts = {}
    for msg_id, cls in module.mavlink_map.items():
        # orders: declaration index -> wire index; lengths (wire order): elements per field
        starts = [sum(cls.lengths[:wire]) for wire in range(len(cls.lengths))]
        wire_kinds = [""] * len(cls.orders)
        for kind, wire in zip(cls.fieldtypes, cls.orders, strict=True):
            wire_kinds[wire] = kind
        # pymavlink's generated pack() reads a char field from _<name>_raw
        names = [f"_{name}_raw" if kind == "char" else name
                 for name, kind in zip(cls.ordered_fieldnames, wire_kinds, strict=True)]
        getter: Callable[[Any], Any] = operator.attrgetter(*names)
        layouts[msg_id] = _MessageLayout(
            cls=cls, crc_extra=bytes([cls.crc_extra]), unpacker=cls.unpacker,
            fields=tuple((starts[wire], cls.lengths[wire]) for wire in cls.orders),
            # char fields unpack to bytes, which pymavlink strips of trailing NULs
            string_fields=tuple(i for i, kind in enumerate(cls.fieldtypes) if kind == "char"),
            wire_values=getter if len(names) > 1 else _as_tuple(getter),
            arrays=tuple((wire, cls.array_lengths[wire]) for wire, kind in enumerate(wire_kinds)
                         if cls.array_lengths[wire] and kind != "char"),
            msg_id_bytes=msg_id.to_bytes(3, "little"),
            plain=_is_plain(cls))
    return layouts


def stamp_source(msg: MAVLink_message, system_id: int, component_id: int) -> MAVLink_message:
    """Give a message built in-process the header of one received from ``system_id``/``component_id``,
    without packing it (so its floats keep their double values): for feeding a message handler
    directly, as the offline simulator feeds the service's control loop."""
    module = load_dialect("ardupilotmega")
    msg._header = module.MAVLink_header(msg.get_msgId(), 0, 0, 0, 0, system_id, component_id)
    return msg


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
        self._header_type = self._module.MAVLink_header
        # pymavlink found fastcrc (a declared dependency) if mcrf4xx is set; else no lean path.
        self._crc16 = getattr(self._module, "mcrf4xx", None)
        self._layouts = _layouts(self._module) if self._crc16 is not None else {}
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
        layout = self._layouts.get(msg.get_msgId()) if self.signing is None else None
        if layout is not None:
            data = self._encode_lean(msg, layout)
        else:
            if self.signing is not None:
                self.signing.refresh_timestamp()
            data = msg.pack(self.mav)
        # pack() alone does not advance seq (MAVLink.send would); receivers use
        # seq gaps to measure packet loss.
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def _encode_lean(self, msg: MAVLink_message, layout: _MessageLayout) -> bytes:
        """pymavlink's ``pack`` for an unsigned MAVLink 2 packet (see the module docstring)."""
        values = layout.wire_values(msg)
        for wire, count in reversed(layout.arrays):  # right to left: earlier positions stay valid
            values = values[:wire] + tuple(values[wire][:count]) + values[wire + 1:]  # elements 0..count-1
        payload = layout.unpacker.pack(*values)
        # MAVLink 2 trims trailing zero bytes, keeping at least one.
        payload = payload.rstrip(b"\x00") or payload[:1]
        mav = self.mav
        header = bytes((_MAGIC_V2, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent)) + layout.msg_id_bytes
        crc16 = self._crc16
        assert crc16 is not None  # layouts exist only with fastcrc
        crc = crc16(layout.crc_extra, crc16(header[1:] + payload))
        packet = header + payload + crc.to_bytes(2, "little")
        msg._payload = payload
        msg._header = self._header_type(msg.get_msgId(), 0, 0, len(payload), mav.seq, mav.srcSystem,
                                        mav.srcComponent)
        msg._msgbuf = bytearray(packet)
        msg._crc = crc
        return packet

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
        parser = self._parser(source, datagram)
        crc16 = self._crc16
        if datagram and crc16 is not None and parser.signing.secret_key is None:
            return self._parse_datagram(parser, data, crc16)
        return self._parse_stream(parser, data)

    def _parse_stream(self, parser, data: bytes) -> list[MAVLink_message]:
        msgs = parser.parse_buffer(data)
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

    def _parse_datagram(self, parser, data: bytes, crc16: Callable[..., int]) -> list[MAVLink_message]:
        """Whole unsigned MAVLink 2 packets framed here; the first thing that is not one
        (and all after it) goes to pymavlink's parser, so corner cases behave as before."""
        msgs: list[MAVLink_message] = []
        size = len(data)
        start = 0
        while start < size:
            if size - start < _MIN_PACKET_LEN_V2 or data[start] != _MAGIC_V2 or data[start + 2]:
                msgs += self._parse_stream(parser, data[start:])  # v1, signed/unknown flags, junk
                break
            end = start + _MIN_PACKET_LEN_V2 + data[start + 1]
            if end > size:
                msgs += self._parse_stream(parser, data[start:])  # truncated
                break
            msg_id = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
            layout = self._layouts.get(msg_id)
            if msg_id == _SETUP_SIGNING_ID:
                self.refused_setup_signing += 1  # a key never comes from the link
            elif layout is None:
                self.unknown_messages += 1
            else:
                crc = crc16(layout.crc_extra, crc16(data[start + 1:end - _CRC_LEN]))
                if crc != data[end - 2] | data[end - 1] << 8:
                    self.bad_packets += 1
                else:
                    msg = self._decode(layout, data, start, end, msg_id, crc)
                    if msg is None:
                        self.bad_packets += 1
                    else:
                        msgs.append(msg)
            start = end
        return msgs

    def _decode(self, layout: _MessageLayout, data: bytes, start: int, end: int, msg_id: int,
                crc: int) -> MAVLink_message | None:
        """pymavlink's ``MAVLink.decode`` for the framed, CRC-checked, unsigned MAVLink 2 packet
        ``data[start:end]`` with id ``msg_id``."""
        unpacker = layout.unpacker
        payload_start = start + _HEADER_LEN_V2
        missing = unpacker.size - (end - _CRC_LEN - payload_start)
        if missing > 0:  # MAVLink 2 trims trailing zero bytes
            wire = unpacker.unpack(data[payload_start:end - _CRC_LEN] + bytes(missing))
        else:  # a newer sender may add extension fields, which are ignored
            wire = unpacker.unpack_from(data, payload_start)
        if layout.plain:
            fields: Any = wire
        else:
            fields = [wire[first] if count == 1 else list(wire[first:first + count]) for first, count in layout.fields]
            for i in layout.string_fields:
                fields[i] = fields[i].rstrip(b"\x00")
        try:
            msg = layout.cls(*fields)
        except Exception:  # as pymavlink's decode: a constructor that refuses the values
            return None
        packet = bytearray(data[start:end])
        msg._signed = False
        msg._msgbuf = packet
        msg._payload = packet[6:-_CRC_LEN]  # pymavlink's own slice, kept for equal objects
        msg._crc = crc
        msg._header = self._header_type(msg_id, 0, packet[3], packet[1], packet[4], packet[5], packet[6])
        return msg
