"""An asyncio DDS participant for PX4's uXRCE-DDS topics: :class:`DdsLink`.

In the style of aiomqtt: ``async with DdsLink(domain_id=0, release="1.16") as link:``; the
constructor only checks its arguments (no I/O), every wait takes a timeout, and losing the peer is
raised (:class:`~ddsio.errors.DdsPeerLostError`), never swallowed.

How samples reach asyncio
-------------------------
cyclonedds-python offers three ways to learn that data arrived: a listener (a callback on
Cyclone's receive thread), a WaitSet blocked in a thread, or polling. Its own ``take_aiter`` runs
``WaitSet.wait`` in a thread pool per call. Here each reader has a listener whose
``on_data_available`` does one thing: ``loop.call_soon_threadsafe(drain)``, at most once until that
drain has run (a flag, so a burst schedules one drain). The drain runs in the event loop: it takes
every waiting sample as raw bytes, decodes, records, and hands them on. No thread of ours, no
polling, no core spinning: the event loop sleeps in epoll until Cyclone's thread writes to its
self-pipe. The cost over a thread blocked on a WaitSet is measured by :mod:`ddsio.bench`
(docs/px4_dds.md section 6).

Matching is watched the same way (``on_subscription_matched``/``on_publication_matched``): once a
topic had a remote endpoint and the last one goes away, the reader's ``receive`` and the writer's
``write`` raise :class:`~ddsio.errors.DdsPeerLostError` until one matches again.

Topic names
-----------
``open_reader``/``open_writer`` discover the name the peer uses (:mod:`ddsio.topics`): the builtin
DCPSPublication/DCPSSubscription readers list every remote endpoint. ``reader``/``writer`` take a
name, by default the one PX4's rule gives the release's message version (what a PX4 stand-in
publishes).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Generic, TypeVar

from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication, BuiltinTopicDcpsSubscription
from cyclonedds.core import DDSException, InstanceState, Listener
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ddsio._cyclone import delete_entity, take_raw, write_raw
from ddsio.config import validate_domain_id
from ddsio.errors import (
    DdsConfigError,
    DdsLinkClosedError,
    DdsPeerLostError,
    DdsTimeoutError,
    TopicNotFoundError,
    TopicVersionMismatchError,
)
from ddsio.px4_msgs import TOPIC_DIRECTIONS, MessageTypes, dds_type_name, message_types
from ddsio.qos import COMPANION_READER, COMPANION_WRITER, EndpointQos
from ddsio.record import FLUSH_INTERVAL_S, DdsRecorder
from ddsio.topics import TopicMatch, choose_topic, match_topics, topic_name, topic_pattern, validate_namespace

__all__ = ["DdsLink", "DdsReader", "DdsWriter", "RemoteEndpoint"]

_log = logging.getLogger(__name__)

T = TypeVar("T", bound=IdlStruct)

_TAKE_BATCH = 64


@dataclass(frozen=True, slots=True)
class RemoteEndpoint:
    """A reader or writer of another participant, as discovery reported it.

    Attributes
    ----------
    topic : str
        DDS topic name.
    type_name : str
        DDS type name.
    publication : bool
        True for a writer (DCPSPublication), False for a reader (DCPSSubscription).
    """

    topic: str
    type_name: str
    publication: bool


class _Domains:
    """Explicitly configured Cyclone domains of this process, shared by the links that use them.

    Cyclone allows one configuration per domain id per process; links that pass the same
    ``config`` share it, and the last one to close deletes it.
    """

    def __init__(self) -> None:
        self._open: dict[int, tuple[str, Domain, int]] = {}

    def acquire(self, domain_id: int, config: str) -> None:
        if domain_id in self._open:
            known, domain, users = self._open[domain_id]
            if known != config:
                raise DdsConfigError(f"domain_id {domain_id} already runs in this process with another config")
            self._open[domain_id] = (known, domain, users + 1)
            return
        try:
            domain = Domain(domain_id, config)
        except DDSException as exc:
            raise DdsConfigError(f"domain_id {domain_id}: Cyclone refused the config ({exc})") from None
        self._open[domain_id] = (config, domain, 1)

    def release(self, domain_id: int) -> None:
        config, domain, users = self._open[domain_id]
        if users > 1:
            self._open[domain_id] = (config, domain, users - 1)
            return
        del self._open[domain_id]
        delete_entity(domain)


_DOMAINS = _Domains()


class _Matching:
    """Remote-endpoint count of one reader or writer; "lost" once it had some and dropped to none."""

    def __init__(self) -> None:
        self.count = 0
        self.ever = False

    def update(self, count: int) -> None:
        self.count = count
        self.ever = self.ever or count > 0

    @property
    def lost(self) -> bool:
        return self.ever and self.count == 0


class DdsWriter(Generic[T]):
    """Sends samples of one message type on one topic; made by :meth:`DdsLink.writer`.

    Attributes
    ----------
    base, topic : str
        Base topic (``actuator_motors``) and DDS topic name.
    message_type : type
        The ``IdlStruct`` class written.
    sent : int
        Samples written so far.
    """

    def __init__(self, link: DdsLink, base: str, topic: Topic, message_type: type[T], qos: EndpointQos) -> None:
        self._link = link
        self.base = base
        self.topic: str = topic.name
        self.message_type = message_type
        self.type_name = dds_type_name(message_type)
        self.sent = 0
        self._matching = _Matching()
        listener = Listener(on_publication_matched=self._on_matched)
        self._writer = DataWriter(link._check_open(), topic, qos=qos.writer_qos(), listener=listener)

    @property
    def matched(self) -> int:
        """Remote readers matched now."""
        return self._matching.count

    def write(self, sample: T) -> None:
        """Serialise ``sample`` as XCDR1 and send it (best effort: never blocks, never queues).

        Raises
        ------
        TypeError
            If ``sample`` is not of this writer's message type.
        DdsLinkClosedError
            After the link closed.
        DdsPeerLostError
            If every remote reader that had matched went away.
        """
        if type(sample) is not self.message_type:
            raise TypeError(f"{self.topic} takes {self.message_type.__name__}, not {type(sample).__name__}")
        self._link._check_open()
        if self._matching.lost:
            raise DdsPeerLostError(f"{self.topic}: every remote reader went away")
        payload = sample.serialize(use_version_2=False)
        write_raw(self._writer, payload)
        self.sent += 1
        recorder = self._link.recorder
        if recorder is not None:
            recorder.write("out", self.topic, self.type_name, payload)

    def _on_matched(self, _writer: object, status: Any) -> None:  # Cyclone's thread
        self._link._call_soon(self._matching.update, status.current_count)


class DdsReader(Generic[T]):
    """Receives samples of one message type on one topic; made by :meth:`DdsLink.reader`.

    Samples wait in a queue of the QoS depth (the oldest dropped first) for :meth:`receive`, and
    go to ``on_sample`` (if given) from inside the event loop as they are taken. An exception
    from ``on_sample`` closes the link: every later call on it raises
    :class:`~ddsio.errors.DdsLinkClosedError` naming it (chained), as a pending :meth:`receive` does.

    Attributes
    ----------
    base, topic : str
        Base topic (``vehicle_odometry``) and DDS topic name.
    message_type : type
        The ``IdlStruct`` class read.
    latest : IdlStruct or None
        The newest sample taken, None before the first.
    latest_monotonic_ns : int
        ``time.monotonic_ns()`` when ``latest`` was taken (0 before the first).
    received : int
        Samples taken so far.
    """

    def __init__(self, link: DdsLink, base: str, topic: Topic, message_type: type[T], qos: EndpointQos,
                 on_sample: Callable[[T], None] | None) -> None:
        self._link = link
        self.base = base
        self.topic: str = topic.name
        self.message_type = message_type
        self.type_name = dds_type_name(message_type)
        self.latest: T | None = None
        self.latest_monotonic_ns = 0
        self.received = 0
        self._on_sample = on_sample
        self._queue: deque[T] = deque(maxlen=qos.depth)
        self._waiter: asyncio.Future[None] | None = None
        link._readers.append(self)
        self._drain_scheduled = False
        self._matching = _Matching()
        listener = Listener(on_data_available=self._on_data_available, on_subscription_matched=self._on_matched)
        self._reader = DataReader(link._check_open(), topic, qos=qos.reader_qos(), listener=listener)

    @property
    def matched(self) -> int:
        """Remote writers matched now."""
        return self._matching.count

    async def receive(self, timeout_s: float) -> T:
        """The oldest queued sample, waiting at most ``timeout_s`` for one.

        Raises
        ------
        DdsTimeoutError
            If nothing arrived in ``timeout_s``.
        DdsPeerLostError
            If the queue is empty and every remote writer that had matched went away.
        DdsLinkClosedError
            If the link closed.
        """
        if self._waiter is not None:
            raise RuntimeError(f"{self.topic}: receive() is already being awaited")
        deadline = time.monotonic() + timeout_s
        while not self._queue:
            self._link._check_open()
            if self._matching.lost:
                raise DdsPeerLostError(f"{self.topic}: every remote writer went away")
            remaining_s = deadline - time.monotonic()
            if remaining_s <= 0:
                raise DdsTimeoutError(f"{self.topic}: no sample within {timeout_s:g} s")
            self._waiter = self._link._loop_or_fail().create_future()
            try:
                await asyncio.wait_for(self._waiter, remaining_s)
            except TimeoutError:
                raise DdsTimeoutError(f"{self.topic}: no sample within {timeout_s:g} s") from None
            finally:
                self._waiter = None
        return self._queue.popleft()

    def _on_data_available(self, _reader: object) -> None:  # Cyclone's thread
        if not self._drain_scheduled:
            self._drain_scheduled = True
            self._link._call_soon(self._drain)

    def _on_matched(self, _reader: object, status: Any) -> None:  # Cyclone's thread
        self._link._call_soon(self._matched, status.current_count)

    def _matched(self, count: int) -> None:
        self._matching.update(count)
        if self._matching.lost:
            self._wake()

    def _drain(self) -> None:
        # Cleared before taking: a sample arriving during the take schedules another drain.
        self._drain_scheduled = False
        if self._link.closed:
            return
        recorder = self._link.recorder
        taken = True
        while taken:
            batch = take_raw(self._reader, _TAKE_BATCH)
            taken = len(batch) == _TAKE_BATCH
            for payload, info in batch:
                if not info.valid_data:
                    continue  # a dispose or unregister notice, no data
                sample = self.message_type.deserialize(payload)
                self.latest, self.latest_monotonic_ns = sample, time.monotonic_ns()
                self.received += 1
                if recorder is not None:
                    recorder.write("in", self.topic, self.type_name, payload)
                self._queue.append(sample)
                if self._on_sample is not None:
                    try:
                        self._on_sample(sample)
                    except Exception as exc:  # raised again by every later call on the link
                        self._link._fail(f"on_sample of {self.topic} raised {type(exc).__name__}: {exc}", exc)
                        return
        if self._queue:
            self._wake()

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)


class DdsLink:
    """A DDS participant speaking PX4's uXRCE-DDS topics of one release.

    Parameters
    ----------
    domain_id : int
        DDS domain, PX4's ``UXRCE_DDS_DOM_ID`` (0..232).
    namespace : str
        PX4's topic namespace (``uxrce_dds_client -n``), "" for none.
    release : str
        PX4 release whose message layouts to use (:data:`ddsio.px4_msgs.RELEASES`).
    config : str or None
        Cyclone XML (or file URI) for this domain, e.g. :func:`ddsio.config.loopback_config`;
        None: Cyclone's own, from ``CYCLONEDDS_URI``.
    recorder : DdsRecorder or None
        Where to record every sample sent and taken (the caller closes it).

    Raises
    ------
    DdsConfigError
        For an invalid domain id, namespace or release (nothing is opened).

    Examples
    --------
    ::

        async with DdsLink(domain_id=0, release="1.16") as link:
            motors = await link.open_writer("actuator_motors", timeout_s=10.0)
            status = await link.open_reader("vehicle_status", timeout_s=10.0)
            motors.write(ActuatorMotors(control=[0.1] * 4 + [math.nan] * 8))
            sample = await status.receive(timeout_s=1.0)
    """

    def __init__(self, *, domain_id: int = 0, namespace: str = "", release: str = "1.16", config: str | None = None,
                 recorder: DdsRecorder | None = None) -> None:
        self.domain_id = validate_domain_id(domain_id)
        self.namespace = validate_namespace(namespace)
        self.release = release
        self.types: MessageTypes = message_types(release)
        self.config = config
        self.recorder = recorder
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closed = False
        self._failure: tuple[str, BaseException] | None = None
        self._domain_acquired = False
        self._readers: list[DdsReader[Any]] = []
        self._dp: DomainParticipant | None = None
        self._topics: dict[str, Topic] = {}
        self._endpoints: dict[object, RemoteEndpoint] = {}
        self._discovery_waiters: list[asyncio.Future[None]] = []
        self._endpoints_scheduled = False
        self._builtin: list[BuiltinDataReader] = []
        self._flush_timer: asyncio.TimerHandle | None = None

    # ------------------------------------------------------------------ lifetime

    async def __aenter__(self) -> DdsLink:
        self.open()
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        self.close()

    def open(self) -> None:
        """Create the participant and start discovery; must run inside the event loop."""
        if self._dp is not None or self._closed:
            raise DdsLinkClosedError(f"DDS link on domain {self.domain_id} was already opened")
        self._loop = asyncio.get_running_loop()
        if self.config is not None:
            _DOMAINS.acquire(self.domain_id, self.config)
            self._domain_acquired = True
        try:
            self._dp = DomainParticipant(self.domain_id)
        except DDSException as exc:
            self._release_domain()
            raise DdsConfigError(f"domain_id {self.domain_id}: Cyclone could not create a participant ({exc})") \
                from None
        listener = Listener(on_data_available=self._on_endpoints)
        self._builtin = [BuiltinDataReader(self._dp, topic, listener=listener)
                         for topic in (BuiltinTopicDcpsPublication, BuiltinTopicDcpsSubscription)]
        self._call_soon(self._refresh_endpoints)  # endpoints known before the listener was set
        if self.recorder is not None:
            self._flush_timer = self._loop.call_later(FLUSH_INTERVAL_S, self._flush_tick)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Delete the participant (and every reader and writer); pending waits raise. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._flush_timer is not None:
            self._flush_timer.cancel()
        if self.recorder is not None and not self.recorder.closed:
            self.recorder.flush()
        for waiter in self._discovery_waiters:
            if not waiter.done():
                waiter.set_result(None)  # the waiting discover() finds the link closed and raises
        for reader in self._readers:
            reader._wake()
        if self._dp is not None:
            delete_entity(self._dp)  # waits for listener calls in flight; ctypes releases the GIL meanwhile
            self._dp = None
        self._topics.clear()
        self._builtin.clear()
        self._readers.clear()
        self._release_domain()

    def _release_domain(self) -> None:
        if self._domain_acquired:
            self._domain_acquired = False
            _DOMAINS.release(self.domain_id)

    def _fail(self, reason: str, exc: BaseException) -> None:
        _log.error("DDS link on domain %d closes: %s", self.domain_id, reason)
        self._failure = (reason, exc)
        self.close()

    def _check_open(self) -> DomainParticipant:
        if self._failure is not None:
            reason, exc = self._failure
            raise DdsLinkClosedError(f"DDS link on domain {self.domain_id} closed: {reason}") from exc
        if self._closed or self._dp is None:
            raise DdsLinkClosedError(f"DDS link on domain {self.domain_id} is closed or was never opened")
        return self._dp

    def _loop_or_fail(self) -> asyncio.AbstractEventLoop:
        self._check_open()
        assert self._loop is not None
        return self._loop

    def _call_soon(self, callback: Callable[..., None], *args: object) -> None:
        """Run ``callback`` in the event loop; callable from Cyclone's threads."""
        loop = self._loop
        if loop is None or self._closed:
            return
        try:
            loop.call_soon_threadsafe(callback, *args)
        except RuntimeError:  # the loop closed under a late Cyclone callback: nothing left to tell
            pass

    def _flush_tick(self) -> None:
        if self._closed or self.recorder is None or self.recorder.closed:
            return
        self.recorder.flush()
        assert self._loop is not None
        self._flush_timer = self._loop.call_later(FLUSH_INTERVAL_S, self._flush_tick)

    # ------------------------------------------------------------------ endpoints

    def _topic(self, name: str, message_type: type[IdlStruct]) -> Topic:
        dp = self._check_open()
        known = self._topics.get(name)
        if known is not None:
            if known.data_type is not message_type:
                raise DdsConfigError(f"topic {name} is already open with {known.data_type.__name__}")
            return known
        topic = Topic(dp, name, message_type)
        self._topics[name] = topic
        return topic

    def _type_of(self, base: str) -> tuple[type[IdlStruct], int]:
        try:
            return self.types[base]
        except KeyError:
            raise DdsConfigError(f"topic base {base!r} has no layout in release {self.release}; known: "
                                 f"{', '.join(sorted(self.types))}") from None

    def writer(self, base: str, *, topic: str | None = None, qos: EndpointQos = COMPANION_WRITER) -> DdsWriter[Any]:
        """A writer of ``base`` on ``topic`` (default: PX4's name for the release's version)."""
        message_type, version = self._type_of(base)
        name = topic or topic_name(base, version, self.namespace)
        return DdsWriter(self, base, self._topic(name, message_type), message_type, qos)

    def reader(self, base: str, *, topic: str | None = None, qos: EndpointQos = COMPANION_READER,
               on_sample: Callable[[Any], None] | None = None) -> DdsReader[Any]:
        """A reader of ``base`` on ``topic`` (default: PX4's name for the release's version)."""
        message_type, version = self._type_of(base)
        name = topic or topic_name(base, version, self.namespace)
        return DdsReader(self, base, self._topic(name, message_type), message_type, qos, on_sample)

    async def open_writer(self, base: str, *, timeout_s: float, qos: EndpointQos = COMPANION_WRITER) -> DdsWriter[Any]:
        """Discover the peer's reader of ``base`` (at most ``timeout_s``) and write on its topic."""
        match = await self.discover(base, timeout_s=timeout_s)
        return self.writer(base, topic=match.name, qos=qos)

    async def open_reader(self, base: str, *, timeout_s: float, qos: EndpointQos = COMPANION_READER,
                          on_sample: Callable[[Any], None] | None = None) -> DdsReader[Any]:
        """Discover the peer's writer of ``base`` (at most ``timeout_s``) and read its topic."""
        match = await self.discover(base, timeout_s=timeout_s)
        return self.reader(base, topic=match.name, qos=qos, on_sample=on_sample)

    # ------------------------------------------------------------------ discovery

    def remote_endpoints(self) -> list[RemoteEndpoint]:
        """The readers and writers of other participants known now."""
        self._check_open()
        return sorted(set(self._endpoints.values()), key=lambda e: (e.topic, e.publication, e.type_name))

    async def discover(self, base: str, *, timeout_s: float) -> TopicMatch:
        """The topic name the peer uses for ``base``, waiting at most ``timeout_s`` for it.

        PX4 subscribes to ``fmu/in`` topics (so their remote endpoints are readers) and publishes
        ``fmu/out`` ones (writers).

        Raises
        ------
        TopicNotFoundError
            If no remote endpoint matched in time (naming the pattern and the release).
        TopicVersionMismatchError
            If the peer's topic carries another version, or another type, than the release's.
        """
        message_type, version = self._type_of(base)
        pattern = topic_pattern(base, self.namespace)
        publication = TOPIC_DIRECTIONS[base] == "out"
        loop = self._loop_or_fail()
        deadline = time.monotonic() + timeout_s
        while True:
            self._check_open()
            endpoints = [e for e in self._endpoints.values() if e.publication == publication]
            matches = match_topics((e.topic for e in endpoints), base, self.namespace)
            if matches:
                chosen = choose_topic(matches, base, version, self.release)
                _check_type(chosen, endpoints, dds_type_name(message_type))
                return chosen
            remaining_s = deadline - time.monotonic()
            if remaining_s <= 0:
                role = "publisher" if publication else "subscriber"
                raise TopicNotFoundError(
                    f"no remote {role} of {pattern.pattern} (PX4 {self.release}, domain {self.domain_id}) "
                    f"within {timeout_s:g} s")
            waiter = loop.create_future()
            self._discovery_waiters.append(waiter)
            try:
                await asyncio.wait_for(waiter, remaining_s)
            except TimeoutError:
                continue  # the deadline check above raises
            finally:
                self._discovery_waiters.remove(waiter)

    def _on_endpoints(self, _reader: object) -> None:  # Cyclone's thread
        if not self._endpoints_scheduled:
            self._endpoints_scheduled = True
            self._call_soon(self._refresh_endpoints)

    def _refresh_endpoints(self) -> None:
        self._endpoints_scheduled = False
        if self._closed or self._dp is None:
            return
        own = self._dp.guid
        for builtin, publication in zip(self._builtin, (True, False), strict=True):
            batch = builtin.take(_TAKE_BATCH)
            while batch:
                for sample in batch:
                    info = sample.sample_info
                    if info.instance_state != InstanceState.Alive:
                        self._endpoints.pop(sample.key, None)
                    elif info.valid_data and sample.participant_key != own:
                        self._endpoints[sample.key] = RemoteEndpoint(sample.topic_name, sample.type_name,
                                                                     publication)
                batch = builtin.take(_TAKE_BATCH) if len(batch) == _TAKE_BATCH else []
        for waiter in self._discovery_waiters:
            if not waiter.done():
                waiter.set_result(None)


def _check_type(chosen: TopicMatch, endpoints: list[RemoteEndpoint], expected: str) -> None:
    offered = {e.type_name for e in endpoints if e.topic == chosen.name}
    if expected not in offered:
        raise TopicVersionMismatchError(f"topic {chosen.name} carries {', '.join(sorted(offered))}, not {expected}")
