"""Tests for mavio.url connection-string parsing."""

from __future__ import annotations

import dataclasses

import pytest

from mavio.errors import LinkConfigError
from mavio.url import LinkAddress, parse_url


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("udpin://0.0.0.0:14550", LinkAddress(scheme="udpin", host="0.0.0.0", port=14550)),
        ("udpin://127.0.0.1:0", LinkAddress(scheme="udpin", host="127.0.0.1", port=0)),
        ("udpout://127.0.0.1:14550", LinkAddress(scheme="udpout", host="127.0.0.1", port=14550)),
        ("tcp://localhost:5760", LinkAddress(scheme="tcp", host="localhost", port=5760)),
        ("tcpin://0.0.0.0:0", LinkAddress(scheme="tcpin", host="0.0.0.0", port=0)),
        ("udpin://[::1]:14540", LinkAddress(scheme="udpin", host="::1", port=14540)),
        ("tcp://[fe80::1%eth0]:5760", LinkAddress(scheme="tcp", host="fe80::1%eth0", port=5760)),
        (
            "serial:///dev/ttyUSB0?baud=921600",
            LinkAddress(scheme="serial", host="", port=0, device="/dev/ttyUSB0", baud=921600),
        ),
        ("serial:///dev/ttyS0", LinkAddress(scheme="serial", host="", port=0, device="/dev/ttyS0", baud=57600)),
    ],
)
def test_valid_urls_parse_and_round_trip(text: str, expected: LinkAddress) -> None:
    address = parse_url(text)
    assert address == expected
    assert parse_url(str(address)) == address


def test_canonical_form() -> None:
    assert str(parse_url("udpin://[::1]:14540")) == "udpin://[::1]:14540"
    assert str(parse_url("serial:///dev/ttyS0")) == "serial:///dev/ttyS0?baud=57600"


def test_link_address_is_frozen_kw_only() -> None:
    address = parse_url("tcp://127.0.0.1:5760")
    with pytest.raises(dataclasses.FrozenInstanceError):
        address.port = 1  # type: ignore[misc]
    with pytest.raises(TypeError):
        LinkAddress("tcp", "127.0.0.1", 5760)  # type: ignore[misc]
    assert not hasattr(address, "__dict__")


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        ("udp://x:1", ["'udp://x:1'", "unknown scheme 'udp'", "udpin, udpout, tcp, tcpin, serial"]),
        ("UDPIN://x:1", ["unknown scheme 'UDPIN'"]),
        ("127.0.0.1:14550", ["'127.0.0.1:14550'", "missing '://'"]),
        ("udpin://127.0.0.1:abc", ["port 'abc'"]),
        ("udpin://127.0.0.1:-1", ["port '-1'"]),
        ("udpin://127.0.0.1:", ["port ''"]),
        ("udpin://127.0.0.1", ["missing port", "'127.0.0.1'"]),
        ("tcp://127.0.0.1:70000", ["port '70000'", "out of range"]),
        ("tcp://127.0.0.1:0", ["port '0'", "'tcp'"]),
        ("udpout://127.0.0.1:0", ["port '0'", "'udpout'"]),
        ("tcpin://:5760", ["missing host"]),
        ("tcp://bad host:5760", ["host 'bad host'"]),
        ("udpin://::1:14540", ["'::1'", "brackets"]),
        ("udpin://[::1:14540", ["'[::1:14540'", "unterminated"]),
        ("udpin://[::1]", ["missing port", "'[::1]'"]),
        ("udpin://[zz::1]:14540", ["IPv6 host 'zz::1'"]),
        ("tcp://127.0.0.1:5760/path", ["'127.0.0.1:5760/path'", "path or query"]),
        ("serial://?baud=57600", ["missing serial device"]),
        ("serial:///dev/ttyS0?baud=fast", ["baud 'fast'"]),
        ("serial:///dev/ttyS0?baud=0", ["baud '0'"]),
        ("serial:///dev/ttyS0?parity=N", ["option 'parity=N'"]),
    ],
)
def test_errors_name_the_offending_value(text: str, fragments: list[str]) -> None:
    with pytest.raises(LinkConfigError) as info:
        parse_url(text)
    message = str(info.value)
    assert message.startswith(f"connection URL {text!r}: ")
    for fragment in fragments:
        assert fragment in message
    assert isinstance(info.value, ValueError)
