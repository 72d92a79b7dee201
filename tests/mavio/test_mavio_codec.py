"""The lean datagram path of :class:`mavio.codec.MavlinkCodec` builds what pymavlink builds.

Every message type of the ardupilotmega dialect (random field values, strings and arrays
included) is parsed both ways and compared field by field, with header, raw bytes, CRC and
the bad/unknown counters, also for the inputs the lean path hands on (MAVLink 1, signed,
junk, truncated, bad CRC, unknown ids, several packets per datagram).
"""

from __future__ import annotations

import random

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.generator.mavcrc import x25crc

from mavio.codec import MavlinkCodec

_INT_RANGES = {
    "int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
    "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}


def random_value(kind: str, rng: random.Random) -> object:
    if kind == "char":
        return b"x"
    if kind in ("float", "double"):
        return rng.choice([0.0, rng.uniform(-1e3, 1e3)])
    low, high = _INT_RANGES[kind]
    return rng.choice([0, low, high, rng.randint(low, high)])


def random_message(cls: type, rng: random.Random) -> mavlink.MAVLink_message:
    args: list[object] = []
    # fieldtypes are in declaration order, array_lengths in wire order (orders maps one to the other)
    for kind, wire_index in zip(cls.fieldtypes, cls.orders, strict=True):
        length = cls.array_lengths[wire_index]
        if kind == "char" and length:
            args.append("".join(rng.choice("ab c") for _ in range(rng.randint(0, length))).encode())
        elif length:
            args.append([random_value(kind, rng) for _ in range(length)])
        else:
            args.append(random_value(kind, rng))
    return cls(*args)


def reference_parse(data: bytes) -> tuple[list[mavlink.MAVLink_message], int, int]:
    """pymavlink's own parser, robust mode, with the codec's counting."""
    parser = mavlink.MAVLink(None, 1, 191)
    parser.robust_parsing = True
    msgs = parser.parse_buffer(data) or []
    good = [m for m in msgs if not isinstance(m, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown))]
    unknown = sum(isinstance(m, mavlink.MAVLink_unknown) for m in msgs)
    return good, len(msgs) - len(good) - unknown, unknown


def lean_parse(data: bytes) -> tuple[list[mavlink.MAVLink_message], int, int]:
    codec = MavlinkCodec(1, 191, dialect="ardupilotmega")
    msgs = codec.parse(data, ("127.0.0.1", 1), datagram=True)
    return msgs, codec.bad_packets, codec.unknown_messages


def assert_same(lean: mavlink.MAVLink_message, reference: mavlink.MAVLink_message) -> None:
    assert type(lean) is type(reference)
    assert lean.to_dict() == reference.to_dict()
    for name in reference.get_fieldnames():
        assert getattr(lean, name) == getattr(reference, name), name
    assert vars(lean.get_header()) == vars(reference.get_header())
    assert lean.get_msgbuf() == reference.get_msgbuf()
    assert lean.get_payload() == reference.get_payload()
    assert (lean.get_crc(), lean.get_signed()) == (reference.get_crc(), reference.get_signed())
    assert lean == reference


def assert_parses_alike(data: bytes) -> list[mavlink.MAVLink_message]:
    lean, lean_bad, lean_unknown = lean_parse(data)
    reference, bad, unknown = reference_parse(data)
    assert (lean_bad, lean_unknown) == (bad, unknown)
    assert len(lean) == len(reference)
    for a, b in zip(lean, reference, strict=True):
        assert_same(a, b)
    return lean


SETUP_SIGNING_ID = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING


@pytest.mark.parametrize("msg_id", sorted(set(mavlink.mavlink_map) - {SETUP_SIGNING_ID}))
def test_every_message_type_decodes_as_pymavlink_decodes_it(msg_id: int) -> None:
    rng = random.Random(msg_id)
    sender = mavlink.MAVLink(None, rng.randint(1, 255), rng.randint(0, 255))
    for _ in range(3):
        msg = random_message(mavlink.mavlink_map[msg_id], rng)
        sender.seq = rng.randint(0, 255)
        (parsed,) = assert_parses_alike(msg.pack(sender))
        assert parsed.get_msgId() == msg_id


def packet(msg: mavlink.MAVLink_message, **sender: int) -> bytes:
    return msg.pack(mavlink.MAVLink(None, sender.get("system", 1), sender.get("component", 1)))


ATTITUDE = mavlink.MAVLink_attitude_message(1234, 0.1, -0.2, 0.3, 0.01, -0.02, 0.005)
COMMAND = mavlink.MAVLink_set_actuator_control_target_message(99, 0, 1, 1, [0.5] * 6 + [0.0] * 2)


def corrupted(data: bytes, index: int) -> bytes:
    return data[:index] + bytes([data[index] ^ 0xFF]) + data[index + 1:]


def unknown_id_packet() -> bytes:
    data = bytearray(packet(ATTITUDE))
    data[7:10] = (0xFFFFF0).to_bytes(3, "little")  # not in the dialect
    return bytes(data)


def extended_packet(msg: mavlink.MAVLink_message, extra: bytes) -> bytes:
    """``msg`` as a newer sender packs it: ``extra`` payload bytes (fields this dialect lacks) appended."""
    data = packet(msg)
    payload = data[10:-2] + extra
    header = bytes([data[0], len(payload)]) + data[2:10]
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([type(msg).crc_extra]))
    return header + payload + crc.crc.to_bytes(2, "little")


def mavlink1_packet() -> bytes:
    sender = mavlink.MAVLink(None, 1, 1)
    return ATTITUDE.pack(sender, force_mavlink1=True)


def signed_packet() -> bytes:
    sender = mavlink.MAVLink(None, 1, 1)
    sender.signing.secret_key = bytes(range(32))
    sender.signing.sign_outgoing = True
    return ATTITUDE.pack(sender)


@pytest.mark.parametrize("data", [
    packet(ATTITUDE) + packet(COMMAND) + packet(ATTITUDE, system=7),   # several packets
    packet(mavlink.MAVLink_attitude_message(5, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)),  # trailing zeros trimmed
    extended_packet(ATTITUDE, b"\x01\x02\x03\x04") + packet(COMMAND),        # longer than this dialect's
    extended_packet(COMMAND, b"\x05") + packet(ATTITUDE),
    corrupted(packet(ATTITUDE), 12),                                    # bad CRC (payload byte)
    corrupted(packet(ATTITUDE), len(packet(ATTITUDE)) - 1) + packet(COMMAND),  # bad CRC, then good
    packet(ATTITUDE)[:-3],                                              # truncated
    packet(ATTITUDE) + packet(COMMAND)[:15],                            # good, then truncated
    b"\x00\x01junk" + packet(ATTITUDE),                                 # junk first
    packet(ATTITUDE) + b"\x00junk",                                     # junk after
    unknown_id_packet() + packet(ATTITUDE),                             # unknown id
    mavlink1_packet() + packet(ATTITUDE),                               # MAVLink 1
    signed_packet(),                                                    # signed (no key here)
    b"",
], ids=["three", "trimmed", "extended-plain", "extended",
        "bad-crc", "bad-crc-then-good", "truncated", "good-then-truncated", "junk-first",
        "junk-after", "unknown-id", "mavlink1", "signed", "empty"])
def test_awkward_datagrams_give_the_same_messages_and_counts(data: bytes) -> None:
    assert_parses_alike(data)


def test_setup_signing_is_dropped_on_the_lean_path_as_on_pymavlink_s() -> None:
    setup = mavlink.MAVLink_setup_signing_message(1, 1, bytes(32), 0)
    for data in (packet(setup), packet(setup) + b"\x00"):  # lean path; trailing junk -> pymavlink's
        codec = MavlinkCodec(1, 191, dialect="ardupilotmega")
        assert codec.parse(data, ("127.0.0.1", 9), datagram=True) == []
        assert codec.refused_setup_signing == 1


def test_a_parser_with_a_signing_key_keeps_pymavlink_checking_signatures() -> None:
    codec = MavlinkCodec(1, 191, dialect="ardupilotmega")
    source = ("127.0.0.1", 9)
    codec.parse(b"", source, datagram=True)  # creates the source's parser
    parser = codec._parsers[source]
    parser.signing.secret_key = bytes(32)  # a key the sender does not have; unsigned refused
    assert codec.parse(packet(ATTITUDE), source, datagram=True) == []
    # Signature refusals are counted by kind in mavio.signing.SigningGuard, not as bad packets.
    assert codec.bad_packets == 0


def test_whole_unsigned_packets_take_the_lean_path(monkeypatch: pytest.MonkeyPatch) -> None:
    codec = MavlinkCodec(1, 191, dialect="ardupilotmega")

    def pymavlink_parser(*args: object) -> list[mavlink.MAVLink_message]:
        raise AssertionError("handed to pymavlink's parser")

    monkeypatch.setattr(codec, "_parse_stream", pymavlink_parser)
    msgs = codec.parse(packet(ATTITUDE) + packet(COMMAND), ("127.0.0.1", 1), datagram=True)
    assert [m.get_type() for m in msgs] == ["ATTITUDE", "SET_ACTUATOR_CONTROL_TARGET"]
    assert msgs[0].rollspeed == pytest.approx(0.01, rel=1e-7)  # float32 on the wire


def zero_message(cls: type) -> mavlink.MAVLink_message:
    """Every field zero or empty: the payload trims to one byte."""
    rng = random.Random(0)
    msg = random_message(cls, rng)
    args = []
    for name, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        value = getattr(msg, name)
        args.append(b"" if kind == "char" else [0] * len(value) if isinstance(value, list) else 0)
    return cls(*args)


@pytest.mark.parametrize("msg_id", sorted(mavlink.mavlink_map))
def test_every_message_type_encodes_as_pymavlink_packs_it(msg_id: int) -> None:
    cls = mavlink.mavlink_map[msg_id]
    for trial in range(4):
        rng = random.Random(msg_id * 10 + trial)
        system, component, seq = rng.randint(1, 255), rng.randint(0, 255), rng.randint(0, 255)
        ours, theirs = ((zero_message(cls), zero_message(cls)) if trial == 0 else
                        (random_message(cls, random.Random(trial)), random_message(cls, random.Random(trial))))
        codec = MavlinkCodec(system, component, dialect="ardupilotmega")
        codec.mav.seq = seq
        reference = mavlink.MAVLink(None, system, component)
        reference.seq = seq
        expected = theirs.pack(reference)
        assert codec.encode(ours) == expected
        assert codec.mav.seq == (seq + 1) % 256
        assert vars(ours.get_header()) == vars(theirs.get_header())
        assert (ours.get_msgbuf(), ours.get_payload(), ours.get_crc()) == (
            theirs.get_msgbuf(), theirs.get_payload(), theirs.get_crc())


def test_unsigned_encoding_takes_the_lean_path(monkeypatch: pytest.MonkeyPatch) -> None:
    def pymavlink_pack(*args: object) -> bytes:
        raise AssertionError("packed by pymavlink")

    monkeypatch.setattr(mavlink.MAVLink_set_actuator_control_target_message, "pack", pymavlink_pack)
    codec = MavlinkCodec(1, 191, dialect="ardupilotmega")
    msg = mavlink.MAVLink_set_actuator_control_target_message(99, 0, 1, 1, [0.5] * 6 + [0.0] * 2)
    (decoded,) = MavlinkCodec(2, 1).parse(codec.encode(msg), "peer", datagram=True)
    assert decoded.controls == [0.5] * 6 + [0.0] * 2
