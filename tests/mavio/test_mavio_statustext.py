"""STATUSTEXT chunking (mavio.statustext)."""

from pymavlink.dialects.v20 import common as mavlink

from mavio.codec import MavlinkCodec
from mavio.statustext import CHUNK_BYTES, StatustextEncoder


def test_short_text_is_one_message_with_id_0():
    (msg,) = StatustextEncoder(mavlink).messages(mavlink.MAV_SEVERITY_INFO, "hello")
    assert (msg.text, msg.id, msg.chunk_seq) == ("hello", 0, 0)  # pymavlink keeps text as str


def test_long_text_is_chunked_and_reassembles():
    encoder = StatustextEncoder(mavlink)
    text = "x" * 120
    messages = encoder.messages(mavlink.MAV_SEVERITY_WARNING, text)
    assert [m.chunk_seq for m in messages] == [0, 1, 2]
    assert {m.id for m in messages} == {1}
    sender, receiver = MavlinkCodec(1, 1), MavlinkCodec(2, 2)
    received = [receiver.parse(sender.encode(m), datagram=True)[0] for m in messages]
    assert "".join(m.text for m in received) == text
    assert encoder.messages(mavlink.MAV_SEVERITY_WARNING, text)[0].id == 2, "a new id per long text"


def test_exact_multiple_of_50_ends_with_an_empty_chunk():
    messages = StatustextEncoder(mavlink).messages(mavlink.MAV_SEVERITY_INFO, "y" * (2 * CHUNK_BYTES))
    assert [len(m.text) for m in messages] == [50, 50, 0]
