"""What mavio relies on inside pymavlink beyond its public API, checked on the installed version.

mavio/codec.py drops a half-parsed frame between datagrams by resetting three private fields of
pymavlink's ``MAVLink`` parser: ``buf`` (bytes received), ``buf_index`` (bytes consumed) and
``expected_length`` (bytes the current frame needs). pyproject.toml admits only the pymavlink
line these were checked on; this file fails first if a release renames or repurposes them.
"""

from __future__ import annotations

from importlib import metadata

from packaging.requirements import Requirement
from pymavlink.dialects.v20 import ardupilotmega, common

from mavio.codec import MavlinkCodec


def _pinned_range() -> Requirement:
    import tomllib
    from pathlib import Path

    pyproject = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())
    (text,) = [r for r in pyproject["project"]["dependencies"] if Requirement(r).name == "pymavlink"]
    return Requirement(text)


def test_installed_pymavlink_is_in_the_pinned_range():
    required = _pinned_range()
    installed = metadata.version("pymavlink")
    assert required.specifier.contains(installed), f"pymavlink {installed} is outside {required}"


def test_parser_fields_exist_with_the_meaning_the_codec_assumes():
    for dialect in (common, ardupilotmega):
        sender = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
        packet = sender.heartbeat_encode(2, 3, 0, 0, 4).pack(sender)
        parser = dialect.MAVLink(None)
        # Fresh: nothing buffered, waiting for a v1-sized header (what the codec resets to).
        assert (bytes(parser.buf), parser.buf_index, parser.expected_length) == (b"", 0,
                                                                                dialect.HEADER_LEN_V1 + 2)
        assert parser.parse_buffer(packet[:5]) in (None, [])
        assert len(parser.buf) - parser.buf_index == 5, "a partial frame is kept in buf past buf_index"
        assert parser.expected_length > 5


def test_the_reset_drops_a_truncated_datagram():
    """Behaviour that needs the fields: a truncated datagram must not swallow the next one."""
    sender = ardupilotmega.MAVLink(None, srcSystem=1, srcComponent=1)
    first = sender.attitude_encode(1, 0, 0, 0, 0.1, 0.2, 0.3).pack(sender)
    second = sender.attitude_encode(2, 0, 0, 0, 0.1, 0.2, 0.3).pack(sender)
    codec = MavlinkCodec(1, 191, dialect="ardupilotmega")
    assert codec.parse(first[:-4], "peer", datagram=True) == []
    (msg,) = codec.parse(second, "peer", datagram=True)
    assert msg.time_boot_ms == 2
