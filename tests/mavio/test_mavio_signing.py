"""MAVLink 2 signing: keys from files, and every kind of bad packet refused and counted."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavio.codec import MavlinkCodec
from mavio.errors import LinkConfigError
from mavio.signing import SigningGuard, load_signing_key, signing_timestamp

KEY = hashlib.sha256(b"test passphrase").digest()
OTHER_KEY = hashlib.sha256(b"wrong passphrase").digest()
NOW_S = 1_800_000_000.0


def sender(key: bytes | None = KEY, *, link_id: int = 0, clock_s: float = NOW_S, system: int = 1) -> MavlinkCodec:
    guard = None if key is None else SigningGuard(key, link_id=link_id, clock=lambda: clock_s)
    return MavlinkCodec(system, 1, dialect="ardupilotmega", signing=guard)


def receiver(require: bool = True) -> tuple[MavlinkCodec, SigningGuard]:
    guard = SigningGuard(KEY, require=require, clock=lambda: NOW_S)
    return MavlinkCodec(255, 191, dialect="ardupilotmega", signing=guard), guard


def heartbeat(codec: MavlinkCodec) -> bytes:
    return codec.encode(codec.mav.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4))


def private_file(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    path.chmod(0o600)
    return path


def test_key_file_of_32_bytes_is_the_key_and_anything_else_a_mavproxy_passphrase(tmp_path: Path) -> None:
    raw = bytes(range(32))
    assert load_signing_key(private_file(tmp_path / "raw.key", raw)) == raw
    # MAVProxy's `signing setup PASSPHRASE`: sha256 of the ASCII passphrase
    assert load_signing_key(private_file(tmp_path / "pass.key", b"test passphrase\n")) == KEY


@pytest.mark.parametrize(("mode", "data", "message"), [
    (0o644, bytes(32), "readable or writable by other users"),
    (0o620, bytes(32), "readable or writable by other users"),
    (0o600, b"", "expected 32 key bytes or one line"),
    (0o600, b"two\nlines\n", "expected 32 key bytes or one line"),
    (0o600, "pässphrase".encode(), "expected 32 key bytes or one line"),
])
def test_unsafe_or_malformed_key_files_are_refused_naming_the_file(tmp_path: Path, mode: int, data: bytes,
                                                                 message: str) -> None:
    path = tmp_path / "bad.key"
    path.write_bytes(data)
    path.chmod(mode)
    with pytest.raises(LinkConfigError, match=message) as info:
        load_signing_key(path)
    assert str(path) in str(info.value)


def test_missing_key_file_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(LinkConfigError, match=r"nothing\.key"):
        load_signing_key(tmp_path / "nothing.key")


def test_signed_packets_pass_and_every_kind_of_bad_packet_is_refused_and_counted() -> None:
    codec, guard = receiver()
    autopilot = sender()
    good = heartbeat(autopilot)
    assert [m.get_type() for m in codec.parse(good, "a")] == ["HEARTBEAT"]
    assert codec.parse(heartbeat(sender(OTHER_KEY)), "a") == []  # wrong key (or forged)
    assert codec.parse(heartbeat(sender(None)), "a") == []  # unsigned MAVLink 2
    assert codec.parse(good, "a") == []  # the same packet again
    assert codec.parse(good, "b") == []  # again, from an address with a fresh parser
    assert codec.parse(heartbeat(sender(link_id=7)), "a") == []  # captured on another link of the sender
    assert codec.parse(heartbeat(sender(clock_s=NOW_S - 61.0, system=2)), "a") == []  # a minute old
    assert [m.get_type() for m in codec.parse(heartbeat(autopilot), "a")] == ["HEARTBEAT"]
    assert guard.refused == {"bad_signature": 1, "unsigned": 1, "replay": 2, "too_old": 1, "cross_link": 1}
    assert codec.bad_packets == 0  # refusals are counted by kind, not as corrupt packets


def test_a_second_link_of_the_sender_with_a_newer_clock_is_accepted() -> None:
    codec, guard = receiver()
    assert len(codec.parse(heartbeat(sender()), "a")) == 1
    assert len(codec.parse(heartbeat(sender(link_id=2, clock_s=NOW_S + 0.01)), "a")) == 1
    assert guard.refused_total == 0


def test_mavlink1_packets_are_unsigned_and_refused() -> None:
    codec, guard = receiver()
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = v1.heartbeat_encode(2, 12, 0, 0, 4).pack(v1, force_mavlink1=True)
    assert packet[0] == mavlink.PROTOCOL_MARKER_V1
    assert codec.parse(packet, "a") == []
    assert guard.refused["unsigned"] == 1


def test_a_forged_packet_with_a_future_timestamp_does_not_lock_out_the_real_sender() -> None:
    codec, guard = receiver()
    forger = sender(OTHER_KEY, clock_s=NOW_S + 3600.0)
    assert codec.parse(heartbeat(forger), "a") == []
    assert [m.get_type() for m in codec.parse(heartbeat(sender()), "a")] == ["HEARTBEAT"]
    assert guard.refused["bad_signature"] == 1


def test_without_require_unsigned_packets_pass_but_wrongly_signed_ones_do_not() -> None:
    codec, guard = receiver(require=False)
    assert len(codec.parse(heartbeat(sender(None)), "a")) == 1
    assert codec.parse(heartbeat(sender(OTHER_KEY)), "a") == []
    assert guard.accepted_unsigned == 1 and guard.refused["bad_signature"] == 1


@pytest.mark.parametrize("signed", [True, False])
def test_setup_signing_is_never_accepted_from_the_link(signed: bool) -> None:
    codec = receiver()[0] if signed else MavlinkCodec(255, 191, dialect="ardupilotmega")
    ground = sender() if signed else sender(None)
    packet = ground.encode(ground.mav.setup_signing_encode(255, 191, list(OTHER_KEY), 0))
    assert codec.parse(packet, "a") == []
    assert codec.refused_setup_signing == 1


def test_outgoing_timestamps_follow_the_wall_clock() -> None:
    clock = [NOW_S]
    guard = SigningGuard(KEY, clock=lambda: clock[0])
    codec = MavlinkCodec(1, 1, dialect="ardupilotmega", signing=guard)
    heartbeat(codec)
    clock[0] += 100.0
    packet = heartbeat(codec)
    stamp = int.from_bytes(packet[-12:-6], "little")
    assert stamp == signing_timestamp(NOW_S + 100.0)
