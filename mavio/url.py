"""Connection-string parsing.

A link is described by one URL of the form ``SCHEME://...``.  This syntax is a
public contract shared by every program that opens a MAVLink link:

``udpin://HOST:PORT``
    Listen for UDP datagrams on ``HOST:PORT``.  ``PORT`` may be ``0`` to let
    the OS pick a free port.  Replies go to the peer that sent last, or to the
    peer fixed with ``Link.lock_peer``.
``udpout://HOST:PORT``
    Send UDP datagrams to ``HOST:PORT`` from an ephemeral local port.  The
    destination never changes, whatever is received.
``tcp://HOST:PORT``
    TCP client: connect to ``HOST:PORT``.
``tcpin://HOST:PORT``
    TCP server: listen on ``HOST:PORT`` (``0`` picks a free port) and accept
    any number of clients.
``serial://DEVICE_PATH[?baud=N]``
    Serial port, e.g. ``serial:///dev/ttyUSB0?baud=921600``.  ``baud``
    defaults to 57600.

``HOST`` is an IPv4 address, a host name, or an IPv6 address in brackets
(``udpin://[::1]:14540``).  ``PORT`` is 0-65535; 0 is only allowed for the
listening schemes ``udpin`` and ``tcpin``.  Scheme names are lower case.
Network URLs take no path or query.  Invalid URLs raise
:class:`~mavio.errors.LinkConfigError` naming the offending part and value.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Callable
from dataclasses import dataclass

from mavio.errors import LinkConfigError

__all__ = ["DEFAULT_BAUD", "SCHEMES", "LinkAddress", "parse_url"]

SCHEMES: tuple[str, ...] = ("udpin", "udpout", "tcp", "tcpin", "serial")
LISTEN_SCHEMES: frozenset[str] = frozenset({"udpin", "tcpin"})
DEFAULT_BAUD = 57600

_PORT_MAX = 65535
_DIGITS = re.compile(r"[0-9]+")
# Host names and IPv4 literals; IPv6 literals are validated by ``ipaddress``.
_HOSTNAME = re.compile(r"[A-Za-z0-9_]([A-Za-z0-9_.-]*[A-Za-z0-9_])?")


@dataclass(frozen=True, slots=True, kw_only=True)
class LinkAddress:
    """Parsed connection URL.

    Attributes
    ----------
    scheme : str
        One of :data:`SCHEMES`.
    host : str
        Network host without brackets (``""`` for serial).
    port : int
        Network port (``0`` for serial, or "pick a free port" when listening).
    device : str or None
        Serial device path (``None`` for network schemes).
    baud : int or None
        Serial baud rate (``None`` for network schemes).
    """

    scheme: str
    host: str
    port: int
    device: str | None = None
    baud: int | None = None

    def __str__(self) -> str:
        """Return the canonical URL, which :func:`parse_url` maps back to ``self``."""
        if self.scheme == "serial":
            return f"serial://{self.device}?baud={self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


def parse_url(text: str) -> LinkAddress:
    """Parse a connection URL (syntax in the module docstring).

    Parameters
    ----------
    text : str
        URL such as ``"udpin://0.0.0.0:14550"``.

    Returns
    -------
    LinkAddress

    Raises
    ------
    LinkConfigError
        If any part of the URL is missing or invalid.
    """

    def fail(problem: str) -> LinkConfigError:
        return LinkConfigError(f"connection URL {text!r}: {problem}")

    scheme, sep, rest = text.partition("://")
    if not sep:
        raise fail("missing '://' (expected SCHEME://..., SCHEME one of " + ", ".join(SCHEMES) + ")")
    if scheme not in SCHEMES:
        raise fail(f"unknown scheme {scheme!r} (expected one of {', '.join(SCHEMES)})")
    if scheme == "serial":
        return _parse_serial(rest, fail)

    if "/" in rest or "?" in rest:
        raise fail(f"unexpected path or query in {rest!r} (expected HOST:PORT)")
    if rest.startswith("["):
        host, bracket, port_text = rest[1:].partition("]")
        if not bracket:
            raise fail(f"unterminated IPv6 host {rest!r} (expected [ADDRESS]:PORT)")
        if not port_text.startswith(":"):
            raise fail(f"missing port after host '[{host}]'")
        port_text = port_text[1:]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise fail(f"invalid IPv6 host {host!r}") from None
    else:
        host, colon, port_text = rest.rpartition(":")
        if not colon:
            raise fail(f"missing port in {rest!r} (expected HOST:PORT)")
        if ":" in host:
            raise fail(f"IPv6 host {host!r} must be in brackets, e.g. [{host}]:{port_text}")
        if not host:
            raise fail("missing host (expected HOST:PORT)")
        if not _HOSTNAME.fullmatch(host):
            raise fail(f"invalid host {host!r}")

    if not _DIGITS.fullmatch(port_text):
        raise fail(f"port {port_text!r} is not a non-negative integer")
    port = int(port_text)
    if port > _PORT_MAX:
        raise fail(f"port {port_text!r} out of range 0-{_PORT_MAX}")
    if port == 0 and scheme not in LISTEN_SCHEMES:
        raise fail(f"port '0' is only allowed for the listening schemes udpin and tcpin, not {scheme!r}")
    return LinkAddress(scheme=scheme, host=host, port=port)


def _parse_serial(rest: str, fail: Callable[[str], LinkConfigError]) -> LinkAddress:
    """Parse the ``DEVICE_PATH[?baud=N]`` part of a serial URL."""
    device, _, query = rest.partition("?")
    if not device:
        raise fail("missing serial device (expected serial://DEVICE_PATH[?baud=N])")
    baud = DEFAULT_BAUD
    if query:
        for item in query.split("&"):
            key, eq, value = item.partition("=")
            if key != "baud" or not eq:
                raise fail(f"unknown serial option {item!r} (expected baud=N)")
            if not _DIGITS.fullmatch(value) or int(value) == 0:
                raise fail(f"baud {value!r} is not a positive integer")
            baud = int(value)
    return LinkAddress(scheme="serial", host="", port=0, device=device, baud=baud)
