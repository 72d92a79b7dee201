"""MAVLink 2 message signing on top of pymavlink's own implementation.

pymavlink signs outgoing packets and checks incoming ones (``MAVLink.signing``,
``MAVLink.check_signature``); :class:`SigningGuard` adds what a flight link needs
and pymavlink does not do by itself:

* **one state for every parser.** :class:`mavio.codec.MavlinkCodec` keeps a parser
  per source; with a signing state each, a packet replayed from a new address would
  meet an empty timestamp table and pass. The guard gives all parsers and the
  encoder the same ``MAVLinkSigning`` object.
* **signature before timestamp.** pymavlink records a stream's timestamp *before*
  it compares the signature, so one forged packet with a far-future timestamp would
  make every genuine packet after it look like a replay. The guard checks the HMAC
  first and only then lets pymavlink apply its timestamp rules.
* **no new streams from the past.** pymavlink accepts a new (link id, system,
  component) stream whose timestamp is at most a minute old, so a packet captured on
  another link of the same sender (another link id) would be accepted as a "new
  stream". The guard accepts a new link id of a sender only with a timestamp above
  every timestamp already accepted from that (system, component) on any link (a
  sender keeps one signing clock for all its links, as ArduPilot does).
* **refusals counted by kind** (:attr:`SigningGuard.refused`): ``bad_signature``
  (forged, wrong key), ``unsigned`` (MAVLink 1 or unsigned MAVLink 2),
  ``replay`` (timestamp not above the stream's last one), ``too_old`` (a new
  stream more than a minute behind our clock), ``cross_link``.
* **a timestamp that follows the wall clock.** pymavlink adds 1 (10 us) per sent
  packet; :meth:`SigningGuard.refresh_timestamp` keeps it at least at the clock,
  as MAVProxy's signing module does every 10 s, so a peer that restarts does not
  see our stream as a minute old.

SETUP_SIGNING (#256) is refused by the codec whether signing is on or not: a key is
provisioned from a file, never from the link.

Keys: a file of exactly 32 bytes is the key; anything else is a passphrase (one line,
ASCII, trailing newline ignored) hashed with SHA-256, as MAVProxy's
``signing setup PASSPHRASE`` does. A key file readable or writable by group or others
is refused.

Timestamps are in 10 us units since 2015-01-01 00:00:00 UTC (MAVLink signing spec).
"""

from __future__ import annotations

import hashlib
import hmac
import stat
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mavio.errors import LinkConfigError

__all__ = ["KEY_LENGTH", "REFUSAL_KINDS", "SigningGuard", "load_signing_key", "signing_timestamp"]

KEY_LENGTH = 32
#: 2015-01-01T00:00:00Z, the origin of signing timestamps.
SIGNING_EPOCH_UNIX_S = 1420070400
#: pymavlink's rule: a new stream may be at most this far behind (10 us units = 60 s).
NEW_STREAM_MAX_AGE = 6000 * 1000
REFUSAL_KINDS = ("bad_signature", "unsigned", "replay", "too_old", "cross_link")
_SIGNATURE_BLOCK = struct.Struct("<BIH")  # link id, timestamp low 32 bits, high 16 bits


def signing_timestamp(unix_s: float | None = None) -> int:
    """Signing timestamp (10 us units since 2015-01-01) of ``unix_s`` (default: now)."""
    now = time.time() if unix_s is None else unix_s
    return int(max(now - SIGNING_EPOCH_UNIX_S, 0.0) * 1e5)


def load_signing_key(path: str | Path, what: str = "signing key") -> bytes:
    """Read a 32-byte key, or a passphrase hashed with SHA-256 (MAVProxy's convention).

    Raises
    ------
    LinkConfigError
        Missing/unreadable file, a file other users can read or write, an empty or
        non-ASCII passphrase. The message names the file.
    """
    path = Path(path)
    try:
        mode = path.stat().st_mode
        data = path.read_bytes()
    except OSError as exc:
        raise LinkConfigError(f"{what} '{path}': cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):
        raise LinkConfigError(f"{what} '{path}': not a regular file")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise LinkConfigError(f"{what} '{path}': readable or writable by other users "
                              f"(mode {stat.S_IMODE(mode):04o}); chmod 600 it")
    if len(data) == KEY_LENGTH:
        return data
    passphrase = data.rstrip(b"\r\n")
    if not passphrase or b"\n" in passphrase or not passphrase.isascii():
        raise LinkConfigError(f"{what} '{path}': expected {KEY_LENGTH} key bytes or one line of ASCII "
                              f"passphrase, found {len(data)} bytes")
    return hashlib.sha256(passphrase).digest()


class SigningGuard:
    """Signing state shared by one codec's encoder and all its parsers.

    Parameters
    ----------
    key : bytes
        The 32-byte secret key.
    require : bool
        True: unsigned packets are refused. False: unsigned packets are accepted
        (wrongly signed ones are still refused), for a migration period.
    link_id : int
        Link id (0-255) written into our signatures.
    clock : callable, optional
        Returns Unix seconds (tests use a fake clock).
    """

    def __init__(self, key: bytes, *, require: bool = True, link_id: int = 0,
                 clock: Callable[[], float] = time.time) -> None:
        if len(key) != KEY_LENGTH:
            raise LinkConfigError(f"signing key: expected {KEY_LENGTH} bytes, found {len(key)}")
        if not 0 <= link_id <= 255:
            raise LinkConfigError(f"signing link id {link_id!r} out of range 0-255")
        self.key = bytes(key)
        self._link_id = link_id
        self.require = require
        self._clock = clock
        self._state: Any = None
        self._latest: dict[tuple[int, int], int] = {}  # (system, component) -> newest accepted timestamp
        self._refusing = False
        self.refused = dict.fromkeys(REFUSAL_KINDS, 0)
        self.accepted_unsigned = 0

    def attach(self, mav: Any) -> None:
        """Make ``mav`` (a pymavlink ``MAVLink``) sign with, and check against, this state."""
        if self._state is None:
            self._state = mav.signing
            self._state.secret_key = self.key
            self._state.sign_outgoing = True
            self._state.link_id = self._link_id
            self._state.timestamp = signing_timestamp(self._clock())
            self._state.allow_unsigned_callback = self._allow_unsigned
        mav.signing = self._state
        pymavlink_check = mav.check_signature
        mav.check_signature = lambda msgbuf, system, component: self._check(pymavlink_check, msgbuf, system, component)

    def refresh_timestamp(self) -> None:
        """Keep our outgoing timestamp at least at the wall clock."""
        state = self._state
        if state is not None:
            now = signing_timestamp(self._clock())
            state.timestamp = max(state.timestamp, now)

    @property
    def refused_total(self) -> int:
        return sum(self.refused.values())

    def _refuse(self, kind: str) -> bool:
        self.refused[kind] += 1
        self._refusing = True  # tells _allow_unsigned that this packet was signed, and failed
        return False

    def _check(self, pymavlink_check: Callable[[bytearray, int, int], bool], msgbuf: bytearray,
               system: int, component: int) -> bool:
        """Our order: signature, cross-link, then pymavlink's timestamp rules (and its own HMAC check)."""
        expected = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            return self._refuse("bad_signature")
        link_id, low, high = _SIGNATURE_BLOCK.unpack(bytes(msgbuf[-13:-6]))
        timestamp = low | (high << 32)
        sender = (system, component)
        known = self._state.stream_timestamps.get((link_id, system, component))
        if known is None:
            if timestamp + NEW_STREAM_MAX_AGE < self._state.timestamp:
                return self._refuse("too_old")
            if sender in self._latest and timestamp <= self._latest[sender]:
                return self._refuse("cross_link")
        elif timestamp <= known:
            return self._refuse("replay")
        if not pymavlink_check(msgbuf, system, component):
            # pymavlink applies the same timestamp rules and HMAC; it can only disagree if its
            # own rules change in a later release: refuse, counted with the timestamp failures.
            return self._refuse("replay")
        self._latest[sender] = max(timestamp, self._latest.get(sender, 0))
        return True

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        if self._refusing:  # pymavlink asks about every packet that failed, signed or not
            self._refusing = False
            return False
        if self.require:
            self.refused["unsigned"] += 1
            return False
        self.accepted_unsigned += 1
        return True
