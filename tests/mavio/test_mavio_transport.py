"""Tests for mavio.transport: real loopback sockets, a pty, and the codec."""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Callable, Coroutine
from typing import Any

import pytest

from mavio.codec import MavlinkCodec
from mavio.errors import LinkClosedError, LinkConfigError
from mavio.transport import WRITE_BUFFER_LIMIT_BYTES, Link, open_link

# Per-test bound inside asyncio.run, tighter than the pytest-timeout backstop.
ASYNC_TIMEOUT_S = 10.0
SILENCE_WINDOW_S = 0.3


def run(coro: Coroutine[Any, Any, None]) -> None:
    asyncio.run(asyncio.wait_for(coro, ASYNC_TIMEOUT_S))


async def until(condition: Callable[[], bool], poll_s: float = 0.005) -> None:
    """Poll ``condition`` (bounded by the outer wait_for)."""
    while not condition():
        await asyncio.sleep(poll_s)


class Inbox:
    """Collect parsed messages per source from an ``on_bytes`` callback."""

    def __init__(self, codec: MavlinkCodec) -> None:
        self.codec = codec
        self.items: list[tuple[object, Any]] = []
        self.changed = asyncio.Event()

    def __call__(self, data: bytes, source: object) -> None:
        for msg in self.codec.parse(data):
            self.items.append((source, msg))
        self.changed.set()

    async def wait_for_count(self, count: int) -> None:
        while len(self.items) < count:
            self.changed.clear()
            await self.changed.wait()

    def types(self) -> list[str]:
        return [msg.get_type() for _, msg in self.items]


def heartbeat(codec: MavlinkCodec) -> bytes:
    return codec.encode(codec.mav.heartbeat_encode(6, 8, 0, 0, 0))


def attitude(codec: MavlinkCodec, roll_rad: float = 0.1) -> bytes:
    return codec.encode(codec.mav.attitude_encode(1234, roll_rad, -0.2, 0.3, 0.01, 0.02, 0.03))


def free_tcp_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def ipv6_loopback_available() -> bool:
    try:
        with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as sock:
            sock.bind(("::1", 0))
    except OSError:
        return False
    return True


# ---------------------------------------------------------------------- UDP


async def _udp_round_trip(host_url: str) -> None:
    autopilot, gcs = MavlinkCodec(1, 1), MavlinkCodec(255, 190)
    at_server, at_client = Inbox(autopilot), Inbox(gcs)
    async with await open_link(f"udpin://{host_url}:0") as server:

        def on_server_bytes(data: bytes, source: object) -> None:
            at_server(data, source)
            # Reply from inside datagram_received, as the control loop does.
            server.send(attitude(autopilot))

        server.set_receiver(on_server_bytes)
        _, port = server.local_address
        assert port != 0
        server.send(heartbeat(autopilot))
        assert (server.dropped_no_peer, server.peer, server.locked) == (1, None, False)

        async with await open_link(f"udpout://{host_url}:{port}", on_bytes=at_client) as client:
            assert client.locked
            client.send(heartbeat(gcs))
            client.send(heartbeat(gcs))
            await at_server.wait_for_count(2)
            await at_client.wait_for_count(2)

            assert at_server.types() == ["HEARTBEAT", "HEARTBEAT"]
            source, msg = at_server.items[0]
            assert (msg.type, msg.autopilot) == (6, 8)
            assert (msg.get_srcSystem(), msg.get_srcComponent()) == (255, 190)
            assert [m.get_seq() for _, m in at_server.items] == [0, 1]
            assert source[1] == client.local_address[1]
            assert server.peer == source

            assert at_client.types() == ["ATTITUDE", "ATTITUDE"]
            source, msg = at_client.items[0]
            assert source[1] == port
            assert msg.roll == pytest.approx(0.1)
            assert msg.time_boot_ms == 1234

            assert (client.packets_out, server.packets_out) == (2, 2)
            assert server.bytes_in == client.bytes_out > 0
            assert client.bytes_in == server.bytes_out > 0
            assert autopilot.bad_packets == gcs.bad_packets == 0


@pytest.mark.timeout(20)
def test_udp_round_trip_ipv4() -> None:
    run(_udp_round_trip("127.0.0.1"))


@pytest.mark.timeout(20)
@pytest.mark.skipif(not ipv6_loopback_available(), reason="no IPv6 loopback")
def test_udp_round_trip_ipv6() -> None:
    run(_udp_round_trip("[::1]"))


@pytest.mark.timeout(20)
def test_udp_peer_lock() -> None:
    async def main() -> None:
        codec = MavlinkCodec(1, 1)
        at_server = Inbox(MavlinkCodec(1, 1))
        at_a, at_b = Inbox(MavlinkCodec(2, 1)), Inbox(MavlinkCodec(3, 1))
        async with (
            await open_link("udpin://127.0.0.1:0", on_bytes=at_server) as server,
            await open_link(f"udpout://127.0.0.1:{server.local_address[1]}", on_bytes=at_a) as link_a,
            await open_link(f"udpout://127.0.0.1:{server.local_address[1]}", on_bytes=at_b) as link_b,
        ):
            link_a.send(heartbeat(MavlinkCodec(2, 1)))
            await at_server.wait_for_count(1)
            source_a = at_server.items[-1][0]
            link_b.send(heartbeat(MavlinkCodec(3, 1)))
            await at_server.wait_for_count(2)
            source_b = at_server.items[-1][0]
            assert source_a != source_b
            # Unlocked: the destination follows the latest sender.
            assert server.peer == source_b

            server.lock_peer(source_a)
            assert server.locked and server.peer == source_a
            link_b.send(heartbeat(MavlinkCodec(3, 1)))
            await at_server.wait_for_count(3)
            # B is still delivered (so the caller can count it) but cannot redirect.
            assert at_server.items[-1][0] == source_b
            assert server.peer == source_a

            server.send(attitude(codec))
            await at_a.wait_for_count(1)
            await asyncio.sleep(SILENCE_WINDOW_S)
            assert at_a.types() == ["ATTITUDE"]
            assert at_b.items == [] and link_b.bytes_in == 0

            with pytest.raises(LinkConfigError, match="udpout"):
                link_a.lock_peer(source_a)

    run(main())


@pytest.mark.timeout(20)
def test_send_after_close_raises() -> None:
    async def main() -> None:
        link = await open_link("udpin://127.0.0.1:0")
        await link.close()
        await link.close()  # idempotent
        assert link.closed
        with pytest.raises(LinkClosedError):
            link.send(b"\xfd")

    run(main())


# ---------------------------------------------------------------------- TCP


@pytest.mark.timeout(20)
def test_tcp_server_and_clients() -> None:
    async def main() -> None:
        autopilot = MavlinkCodec(1, 1)
        at_server = Inbox(MavlinkCodec(1, 1))
        at_one, at_two = Inbox(MavlinkCodec(255, 1)), Inbox(MavlinkCodec(255, 2))
        async with await open_link("tcpin://127.0.0.1:0", on_bytes=at_server) as server:
            port = server.local_address[1]
            assert port != 0 and server.peer is None
            server.send(heartbeat(autopilot))
            assert server.dropped_no_peer == 1

            one = await open_link(f"tcp://127.0.0.1:{port}", on_bytes=at_one)
            two = await open_link(f"tcp://127.0.0.1:{port}", on_bytes=at_two)
            await until(lambda: server.peer is not None and len(server.peer) == 2)
            assert one.peer == ("127.0.0.1", port)

            one.send(heartbeat(MavlinkCodec(255, 1)))
            two.send(heartbeat(MavlinkCodec(255, 2)))
            await at_server.wait_for_count(2)
            by_component = {msg.get_srcComponent(): source for source, msg in at_server.items}
            assert set(by_component.values()) == set(server.peer)

            packet = attitude(autopilot)
            server.send(packet)
            await at_one.wait_for_count(1)
            await at_two.wait_for_count(1)
            assert at_one.types() == at_two.types() == ["ATTITUDE"]
            assert server.packets_out == 1 and server.bytes_out == 2 * len(packet)

            # A client leaving does not disturb the others.
            await one.close()
            await until(lambda: server.peer is not None and len(server.peer) == 1)
            server.send(packet)
            await at_two.wait_for_count(2)

        # Server gone: the client link reports it and counts drops, no reconnect.
        await asyncio.wait_for(two.wait_closed(), ASYNC_TIMEOUT_S)
        assert two.closed and two.peer is None
        two.send(heartbeat(MavlinkCodec(255, 2)))
        assert two.dropped_no_peer == 1
        await two.close()

    run(main())


@pytest.mark.timeout(20)
def test_tcp_backpressure_drops_instead_of_buffering() -> None:
    async def main() -> None:
        packet = MavlinkCodec(1, 1).encode(
            MavlinkCodec(1, 1).mav.statustext_encode(6, b"x" * 50)
        )
        async with await open_link("tcpin://127.0.0.1:0") as server:
            loop = asyncio.get_running_loop()
            stalled = socket.socket()
            stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            stalled.setblocking(False)
            try:
                await loop.sock_connect(stalled, server.local_address)
                await until(lambda: server.peer is not None)
                transport = server._connections[server.peer[0]].transport  # type: ignore[attr-defined]
                sent = 0
                # The peer never reads: the link must stop buffering near the limit.
                while server.dropped_backpressure == 0:
                    server.send(packet)
                    sent += 1
                    assert sent < 100_000
                assert transport.get_write_buffer_size() <= WRITE_BUFFER_LIMIT_BYTES + len(packet)
                server.send(packet)
                assert server.dropped_backpressure == 2
                assert server.packets_out == sent - 1
            finally:
                await server.close()  # must not hang on the unread buffer
                stalled.close()

    run(main())


@pytest.mark.timeout(20)
def test_tcp_connect_refused() -> None:
    async def main() -> None:
        with pytest.raises(OSError):
            await open_link(f"tcp://127.0.0.1:{free_tcp_port()}")

    run(main())


# ------------------------------------------------------------------- serial


async def _read_fd(fd: int, count: int, codec: MavlinkCodec) -> list[Any]:
    """Read from a non-blocking fd until ``count`` messages parsed."""
    loop = asyncio.get_running_loop()
    msgs: list[Any] = []
    readable = asyncio.Event()
    loop.add_reader(fd, readable.set)
    try:
        while len(msgs) < count:
            await readable.wait()
            readable.clear()
            try:
                msgs.extend(codec.parse(os.read(fd, 4096)))
            except BlockingIOError:
                pass
    finally:
        loop.remove_reader(fd)
    return msgs


@pytest.mark.timeout(20)
def test_serial_over_pty_both_directions() -> None:
    async def main() -> None:
        master, slave = os.openpty()
        try:
            os.set_blocking(master, False)
            device = os.ttyname(slave)
            gcs, autopilot = MavlinkCodec(255, 190), MavlinkCodec(1, 1)
            at_link = Inbox(MavlinkCodec(1, 1))
            link: Link = await open_link(f"serial://{device}?baud=115200", on_bytes=at_link)
            async with link:
                assert link.peer == device and link.local_address is None
                os.write(master, heartbeat(gcs) + attitude(gcs, 0.5))
                await at_link.wait_for_count(2)
                assert at_link.types() == ["HEARTBEAT", "ATTITUDE"]
                assert {source for source, _ in at_link.items} == {device}
                assert at_link.items[1][1].roll == pytest.approx(0.5)

                for _ in range(3):
                    link.send(attitude(autopilot, 0.7))
                msgs = await _read_fd(master, 3, MavlinkCodec(255, 190))
                assert [m.get_type() for m in msgs] == ["ATTITUDE"] * 3
                assert [m.get_seq() for m in msgs] == [0, 1, 2]
                assert link.packets_out == 3 and link.dropped_backpressure == 0

                # Hang-up of the other side is reported, then sends count as drops.
                os.close(master)
                master = -1
                await link.wait_closed()
                link.send(attitude(autopilot))
                assert link.dropped_no_peer == 1 and link.peer is None
        finally:
            if master >= 0:
                os.close(master)
            os.close(slave)

    run(main())


# -------------------------------------------------------------------- codec


def test_codec_survives_garbage_and_bad_crc() -> None:
    sender, receiver = MavlinkCodec(1, 1), MavlinkCodec(255, 190)
    assert receiver.parse(b"") == []
    assert receiver.parse(b"\x00\x01garbage\x02") == []
    assert receiver.bad_packets == 1

    corrupted = bytearray(heartbeat(sender))
    corrupted[-1] ^= 0xFF  # CRC byte
    assert receiver.parse(bytes(corrupted)) == []
    assert receiver.bad_packets == 2

    msgs = receiver.parse(b"junk" + heartbeat(sender) + attitude(sender))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "ATTITUDE"]
    assert receiver.bad_packets == 3


def test_codec_reassembles_split_packets_and_counts_seq() -> None:
    sender, receiver = MavlinkCodec(1, 1), MavlinkCodec(255, 190)
    packets = [heartbeat(sender) for _ in range(3)]
    stream = b"".join(packets)
    first = receiver.parse(stream[:30])
    second = receiver.parse(stream[30:])
    assert [m.get_seq() for m in first + second] == [0, 1, 2]
    assert receiver.bad_packets == 0
    assert sender.mav.seq == 3


def test_codec_truncated_datagram_does_not_swallow_the_next() -> None:
    sender, receiver = MavlinkCodec(1, 1), MavlinkCodec(2, 2)
    good = sender.encode(sender.mav.heartbeat_encode(2, 3, 0, 0, 4))
    assert receiver.parse(good[:7], ("h", 1), datagram=True) == []
    assert [m.get_type() for m in receiver.parse(good, ("h", 1), datagram=True)] == ["HEARTBEAT"]
    # Without the datagram reset the same sequence loses the valid packet: the reason for the flag.
    stream = MavlinkCodec(2, 2)
    stream.parse(good[:7], ("h", 1))
    assert [m.get_type() for m in stream.parse(good, ("h", 1))] != ["HEARTBEAT"]


def test_codec_keeps_one_parser_per_source() -> None:
    a, b, receiver = MavlinkCodec(1, 1), MavlinkCodec(5, 1), MavlinkCodec(2, 2)
    pa = a.encode(a.mav.heartbeat_encode(2, 3, 0, 0, 4))
    pb = b.encode(b.mav.attitude_encode(10, 0, 0, 0, 0.1, 0.2, 0.3))
    # Two TCP clients whose packets arrive split and interleaved.
    assert receiver.parse(pa[:9], 1) == [] and receiver.parse(pb[:5], 2) == []
    assert [m.get_srcSystem() for m in receiver.parse(pb[5:], 2)] == [5]
    assert [m.get_type() for m in receiver.parse(pa[9:], 1)] == ["HEARTBEAT"]
    assert receiver.bad_packets == 0


def test_codec_counts_unknown_message_ids() -> None:
    from pymavlink.dialects.v20 import ardupilotmega

    apm = ardupilotmega.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = apm.ahrs2_encode(0.1, 0.2, 0.3, 10.0, 1, 2).pack(apm)  # ArduPilot-only message
    receiver = MavlinkCodec(2, 2, dialect="common")
    assert receiver.parse(packet, datagram=True) == []
    assert (receiver.unknown_messages, receiver.bad_packets) == (1, 0)


def test_codec_rejects_bad_settings() -> None:
    with pytest.raises(LinkConfigError, match="'nosuchdialect'"):
        MavlinkCodec(1, 1, dialect="nosuchdialect")
    with pytest.raises(LinkConfigError, match="system_id 256"):
        MavlinkCodec(256, 1)
    assert MavlinkCodec(1, 1, dialect="ardupilotmega").mav.srcSystem == 1

