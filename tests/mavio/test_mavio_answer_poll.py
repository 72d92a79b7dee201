"""Answer polling of UDP links (mavio.transport, "Answer polling"): a lockstep peer in another
process is polled, a 1 kHz stream is not, nothing is lost or reordered, the event loop runs
between datagrams (a task woken by the receiver runs before the next one), close is unchanged."""

from __future__ import annotations

import asyncio
import math
import subprocess
import sys
from collections.abc import Callable, Coroutine
from typing import Any

import pytest

from mavio import eventloop
from mavio.errors import LinkClosedError, LinkConfigError
from mavio.transport import ADAPTIVE_POLL, LOCKSTEP_POLL, AnswerPoll, Link, open_link

ASYNC_TIMEOUT_S = 20.0
EXCHANGES = 2000
STREAM_SAMPLES = 2000
#: A datagram the peer sends unasked before every 10th answer; the link does not answer it.
UNANSWERED = b"H"
END = b"E"
#: libuv reads up to 32 datagrams in a row per readiness event (uv__udp_recvmsg) before its loop runs.
UVLOOP_READ_BATCH = 32

# Answers each 8-byte counter x with x + 1 at once (blocking socket, its own process); before
# every 10th answer it also sends UNANSWERED. Stops after N answers or 10 s of silence.
LOCKSTEP_PEER = r"""
import socket, sys
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
sock.settimeout(10.0)
print(sock.getsockname()[1], flush=True)
for i in range(int(sys.argv[1])):
    data, addr = sock.recvfrom(64)
    value = int.from_bytes(data, "little")
    if value % 20 == 0:
        sock.sendto(b"H", addr)
    sock.sendto((value + 1).to_bytes(8, "little"), addr)
"""

# Sends N 8-byte counters to 127.0.0.1:PORT at 1 kHz on deadlines (a late send restarts the
# schedule instead of bursting, as a real-time autopilot), then END.
STREAM_PEER = r"""
import socket, sys, time
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
target = ("127.0.0.1", int(sys.argv[1]))
period_s = 1e-3
next_s = time.perf_counter()
for i in range(int(sys.argv[2])):
    now = time.perf_counter()
    if now - next_s > period_s:
        next_s = now
    elif next_s > now:
        time.sleep(next_s - now)
    sock.sendto(i.to_bytes(8, "little"), target)
    next_s += period_s
sock.sendto(b"E", target)
"""


def _asyncio_run(coro: Coroutine[Any, Any, None]) -> None:
    asyncio.run(coro)


LOOPS: list[Callable[[Coroutine[Any, Any, None]], None]] = [_asyncio_run, eventloop.run]


def run_bounded(runner: Callable[[Coroutine[Any, Any, None]], None], coro: Coroutine[Any, Any, None]) -> None:
    runner(asyncio.wait_for(coro, ASYNC_TIMEOUT_S))


def start_peer(script: str, *args: object) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", script, *map(str, args)], stdout=subprocess.PIPE, text=True)


def stop_peer(peer: subprocess.Popen[str]) -> None:
    if peer.poll() is None:
        peer.kill()
    peer.wait(timeout=10)
    assert peer.stdout is not None
    peer.stdout.close()


class Recorder:
    """Receiver that keeps every datagram in arrival order and answers through ``answer``;
    sets ``midway`` when the ``MIDWAY``-th datagram arrives."""

    MIDWAY = 1000

    def __init__(self, answer: Callable[[bytes], bytes | None]) -> None:
        self.link: Link | None = None
        self.received: list[bytes] = []
        self.done = asyncio.Event()
        self.midway = asyncio.Event()
        self._answer = answer

    def __call__(self, data: bytes, source: object) -> None:
        self.received.append(data)
        if len(self.received) == self.MIDWAY:
            self.midway.set()
        reply = self._answer(data)
        if reply is not None and self.link is not None:
            self.link.send(reply)


def lockstep_exchange(runner: Callable[[Coroutine[Any, Any, None]], None]) -> dict[str, Any]:
    peer = start_peer(LOCKSTEP_PEER, EXCHANGES)
    result: dict[str, Any] = {}
    try:
        assert peer.stdout is not None
        port = int(peer.stdout.readline())

        async def main() -> None:
            def answer(data: bytes) -> bytes | None:
                if data == UNANSWERED:
                    return None
                value = int.from_bytes(data, "little")
                if value >= 2 * EXCHANGES - 1:
                    recorder.done.set()
                    return None
                return (value + 1).to_bytes(8, "little")

            async def watch() -> None:
                await recorder.midway.wait()
                result["received_at_wake"] = len(recorder.received)

            recorder = Recorder(answer)
            async with await open_link(f"udpout://127.0.0.1:{port}", on_bytes=recorder) as link:
                recorder.link = link
                assert link.answer_poll == ADAPTIVE_POLL
                watcher = asyncio.create_task(watch())
                link.send((0).to_bytes(8, "little"))
                await recorder.done.wait()
                await watcher
                result["link"] = link
            result["received"] = recorder.received

        run_bounded(runner, main())
        peer.wait(timeout=10)
    finally:
        stop_peer(peer)
    return result


@pytest.mark.timeout(60)
@pytest.mark.parametrize("runner", LOOPS, ids=["asyncio", "eventloop"])
def test_lockstep_peer_is_polled_and_nothing_is_lost_or_reordered(runner) -> None:
    result = lockstep_exchange(runner)
    received, link = result["received"], result["link"]
    # The event loop runs between datagrams as without polling: a task the receiver woke runs
    # before the next datagram is handed over (asyncio), or within libuv's batch of at most 32
    # datagrams read per readiness event, as for datagrams that queued up without polling (uvloop).
    batch = 1 if runner is _asyncio_run else UVLOOP_READ_BATCH
    assert Recorder.MIDWAY <= result["received_at_wake"] <= Recorder.MIDWAY + batch - 1
    expected: list[bytes] = []
    for value in range(0, 2 * EXCHANGES, 2):  # what the link sent; the peer answers value + 1
        if value % 20 == 0:
            expected.append(UNANSWERED)
        expected.append((value + 1).to_bytes(8, "little"))
    assert received == expected
    assert link.bytes_in == sum(map(len, expected))
    # A peer process that answers within 250 us is polled from the link's second quick answer on:
    # a spin after every answer after that, and the peer's next datagram arrives during it. On a
    # loaded machine a spin may wait in vain (the peer was not scheduled in time), so ask for
    # half the exchanges, not all; without polling both counters stay 0.
    # At most one spin per answer from the third on, and one after each unasked datagram that
    # comes inside the exchange (the answered one is still to come).
    assert EXCHANGES // 2 < link.spins <= EXCHANGES - 3 + EXCHANGES // 10
    assert link.spin_hits > EXCHANGES // 2


@pytest.mark.timeout(60)
@pytest.mark.parametrize("runner", LOOPS, ids=["asyncio", "eventloop"])
def test_a_1_khz_stream_is_not_polled(runner) -> None:
    result: dict[str, Any] = {}

    async def main() -> None:
        def answer(data: bytes) -> bytes | None:
            if data == END:
                recorder.done.set()
                return None
            return b"answer"

        recorder = Recorder(answer)
        async with await open_link("udpin://127.0.0.1:0", on_bytes=recorder) as link:
            recorder.link = link
            peer = start_peer(STREAM_PEER, link.local_address[1], STREAM_SAMPLES)  # type: ignore[index]
            try:
                await recorder.done.wait()
            finally:
                await asyncio.to_thread(stop_peer, peer)
            result["link"] = link
        result["received"] = recorder.received

    run_bounded(runner, main())
    link = result["link"]
    assert result["received"] == [i.to_bytes(8, "little") for i in range(STREAM_SAMPLES)] + [END]
    assert link.packets_out == STREAM_SAMPLES
    # Every sample arrives about 1 ms - latency after our answer, far outside 250 us: no spin.
    # A spin needs two samples in a row that arrive within 250 us of our answer, which a steady
    # stream gives only right after the receiver itself stalled for two periods (a loaded machine);
    # an always-polling link would spin STREAM_SAMPLES times. The bound keeps a factor of 10 from that: a
    # clean-clone CI run on the two-core machine measured 46 spins (2 %), over the earlier bound of 40.
    assert link.spins < STREAM_SAMPLES // 10


@pytest.mark.timeout(30)
def test_close_and_send_after_close_unchanged_after_polling() -> None:
    async def main() -> None:
        link = await open_link("udpin://127.0.0.1:0")
        link.answer_poll = LOCKSTEP_POLL
        assert link.answer_poll is LOCKSTEP_POLL
        poll_socket = link._poll_socket  # type: ignore[attr-defined]
        assert poll_socket is not None and poll_socket.fileno() >= 0
        await link.close()
        assert link.closed
        assert poll_socket.fileno() == -1  # the duplicate socket is released with the link
        with pytest.raises(LinkClosedError):
            link.send(b"\xfd")
        link.answer_poll = None  # allowed on a closed UDP link: it only stops polling

    run_bounded(_asyncio_run, main())


@pytest.mark.timeout(30)
def test_answer_poll_needs_a_udp_link_and_bounded_spins() -> None:
    async def main() -> None:
        async with await open_link("tcpin://127.0.0.1:0") as link:
            assert link.answer_poll is None
            link.answer_poll = None
            with pytest.raises(LinkConfigError, match="answer polling needs a UDP link, not 'tcpin'"):
                link.answer_poll = ADAPTIVE_POLL

    run_bounded(_asyncio_run, main())
    for bad, match in (({"spin_s": math.inf}, "spin_s: a spin must be bounded"),
                       ({"spin_s": math.nan}, "spin_s: expected a number >= 0, found nan"),
                       ({"peer_gap_s": -1e-6}, "peer_gap_s: expected a number >= 0"),
                       ({"quick_answers": 0}, "quick_answers: expected an integer >= 1, found 0")):
        fields = {"peer_gap_s": 250e-6, "quick_answers": 2, "spin_s": 250e-6, **bad}
        with pytest.raises(LinkConfigError, match=match):
            AnswerPoll(**fields)  # type: ignore[arg-type]
