"""Typed publish / subscribe / request-reply over Zenoh.

Samples are taken off Zenoh's threads by a cheap callback into a bounded inbox and decoded in a worker thread,
so a slow consumer never stalls the network; an inbox can keep only the newest sample per key. Every entity here
is closed explicitly (``close()`` or a ``with`` block), never from inside its own callback.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import zenoh

from schemas import codec, topics
from schemas.messages import Message
from services.errors import RequestFailed, RequestTimeout
from services.settings import BusSettings

log = logging.getLogger(__name__)
M = TypeVar("M", bound=Message)
T = TypeVar("T")


def open_session(settings: BusSettings) -> zenoh.Session:
    """A Zenoh session for these settings; the caller closes it."""
    return zenoh.open(settings.zenoh_config())


@dataclass(frozen=True)
class RawSample:
    """A sample as received: bytes, encoding, key and local receive time."""

    key: str
    payload: bytes
    encoding: str
    recv_ns: int  # time.time_ns() when the sample reached our callback
    stamp_ns: int | None  # the sample's Zenoh timestamp, when it has one


def raw_sample(sample: zenoh.Sample) -> RawSample:
    ts = sample.timestamp
    stamp = None
    if ts is not None:
        try:
            stamp = int(ts.get_time().timestamp() * 1e9)
        except (AttributeError, ValueError, OverflowError):
            stamp = None
    return RawSample(
        key=str(sample.key_expr),
        payload=sample.payload.to_bytes(),
        encoding=str(sample.encoding),
        recv_ns=time.time_ns(),
        stamp_ns=stamp,
    )


class Inbox(Generic[T]):
    """A thread-safe queue between a Zenoh callback and a worker.

    ``maxlen=None`` keeps everything (a recorder must not drop); ``maxlen=n`` keeps the newest n;
    ``per_key=True`` keeps only the newest item of each key (a camera stream per vehicle).
    """

    def __init__(self, maxlen: int | None = None, per_key: bool = False) -> None:
        self._cond = threading.Condition()
        self._per_key = per_key
        self._items: deque[tuple[str, T]] = deque(maxlen=maxlen)
        self._latest: OrderedDict[str, T] = OrderedDict()
        self._closed = False
        self.dropped = 0

    def put(self, key: str, item: T) -> None:
        with self._cond:
            if self._per_key:
                if key in self._latest:
                    self.dropped += 1
                    del self._latest[key]
                self._latest[key] = item
            else:
                if self._items.maxlen is not None and len(self._items) == self._items.maxlen:
                    self.dropped += 1
                self._items.append((key, item))
            self._cond.notify()

    def get(self, timeout: float | None = None) -> tuple[str, T] | None:
        """The oldest waiting item, or None on timeout or once closed and empty."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._closed or len(self) > 0, timeout):
                return None
            if self._per_key and self._latest:
                return self._latest.popitem(last=False)
            if self._items:
                return self._items.popleft()
            return None

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def __len__(self) -> int:
        return len(self._latest) if self._per_key else len(self._items)


class _Worker:
    """A daemon thread draining an inbox into a handler until closed."""

    def __init__(self, name: str, inbox: Inbox[Any], handle: Callable[[str, Any], None]) -> None:
        self._inbox = inbox
        self._handle = handle
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            got = self._inbox.get()
            if got is None:
                return
            try:
                self._handle(*got)
            except Exception:  # a handler bug must not kill the worker; it is logged with its traceback
                log.exception("handler of %s failed", self._thread.name)

    def join(self, timeout: float | None = 5.0) -> bool:
        """Wait for the worker to finish; True when it has."""
        self._thread.join(timeout)
        return not self._thread.is_alive()


class SharedMemoryWriter:
    """Packed payloads written straight into a Zenoh shared-memory pool of the publisher's own.

    A put of bytes costs two copies of a 4.9 MB camera cloud on one host: joining the payload, then Zenoh's copy
    into its own pool (its transport optimisation, on by default). Writing the payload's two parts into a buffer
    of this pool makes it one. The pool has room for twice ``POOL_MESSAGES`` of the largest payload seen (a
    pipe's cloud varies in size) and is made anew for a payload more than twice the one it was sized for; the
    pools outgrown are kept while their buffers may still be in flight. A buffer is free again once every
    receiver has dropped it.
    When none is free, or shared memory cannot be had at all (no /dev/shm, a pool too large), the payload is
    sent as bytes instead and counted in ``fallbacks``: a put never waits on another process's memory. Receivers
    on other hosts, or with shared memory off, get the same bytes (Zenoh copies them out).
    """

    POOL_MESSAGES = 2  # a receiver drops its buffer as it copies it out: a few are in flight at once
    MIN_BYTES = 64 * 1024  # below this the join is cheaper than a buffer from the pool

    def __init__(self) -> None:
        self._provider: Any = None
        self._retired: deque[Any] = deque(maxlen=self.POOL_MESSAGES)  # outgrown pools, whose buffers may be in flight
        self._pool = 0
        self._broken = ""  # why shared memory is not used any more (the pool could not be made)
        self.puts = 0
        self.fallbacks = 0

    def put(self, pub: zenoh.Publisher, lead: bytes, array: bytes | memoryview) -> bool:
        """Send ``lead`` + ``array`` from a pooled buffer; False when it was not sent (the caller sends bytes)."""
        n = len(lead) + len(array)
        if self._broken or n < self.MIN_BYTES or not isinstance(array, bytes):
            return False
        try:
            if n > self._pool // self.POOL_MESSAGES:
                size = 2 * self.POOL_MESSAGES * n
                provider = zenoh.shm.ShmProvider.default_backend(size)
                if self._provider is not None:
                    self._retired.append(self._provider)
                self._provider, self._pool = provider, size
            buf = self._provider.alloc(n, zenoh.shm.GarbageCollect())
        except zenoh.ZError as exc:
            if self._provider is None:
                self._broken = str(exc)
                log.warning("no shared memory for packed payloads (%s): sent as bytes", exc)
            self.fallbacks += 1
            return False
        buf[0 : len(lead)] = lead
        buf[len(lead) : n] = array
        pub.put(buf)
        del buf  # the pool reclaims it once the receivers drop theirs
        self.puts += 1
        return True


class Publisher(Generic[M]):
    """Publishes one model on one key with its typed encoding, and numbers the stream.

    ``put`` stamps each message with the stream's next ``seq`` (a copy: messages are frozen) and sends it under
    the publisher's lock, so threads sharing a stream never send one number twice and the wire order is the
    numbering order. A reply that belongs to the stream (a queryable answering the same work) takes its number
    from the same counter with ``number``. ``forward`` sends a message with the seq its source gave it.
    """

    def __init__(
        self, session: zenoh.Session, key: str, model: type[M], *, droppable: bool = False, remote_only: bool = False,
        shared_memory: bool = True,
    ) -> None:  # fmt: skip
        """``remote_only``: subscribers of this very session do not get the messages (a process that hands a
        message to its own consumer directly and puts it on the bus for the others). ``shared_memory``: packed
        payloads are written into a pool of shared memory (see SharedMemoryWriter); off where the session's
        Zenoh config turns shared memory off."""
        self.key = key
        self.model = model
        self.encoding = codec.wire_encoding_of(model)  # packed for the camera clouds, else JSON
        packed_wire = model.WIRE == "packed"
        self.shared_memory = SharedMemoryWriter() if shared_memory and packed_wire else None
        # BLOCK by default: a message that cannot be sent now waits instead of being silently dropped
        # (measured through a router, DROP lost up to 23% of 4 MB messages). Only views may opt out.
        cc = zenoh.CongestionControl.DROP if droppable else zenoh.CongestionControl.BLOCK
        where = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        self._pub = session.declare_publisher(
            key, encoding=self.encoding, congestion_control=cc, allowed_destination=where
        )
        self._lock = threading.Lock()
        self._next_seq = 0
        self.sent = 0

    def _check(self, message: M) -> None:
        if not isinstance(message, self.model):
            raise TypeError(f"{self.key} carries {self.model.SCHEMA}, not {type(message).__name__}")

    def _numbered(self, message: M) -> M:
        """``message`` with the next seq (the lock is held)."""
        numbered = message.model_copy(update={"seq": self._next_seq})
        self._next_seq += 1
        return numbered

    def number(self, message: M) -> M:
        """``message`` with the stream's next seq, not sent (a queryable's reply that shares the numbering)."""
        self._check(message)
        with self._lock:
            return self._numbered(message)

    def put(self, message: M) -> M:
        """Number ``message`` and send it; what was sent."""
        self._check(message)
        with self._lock:
            numbered = self._numbered(message)
            self._send(numbered)
        return numbered

    def forward(self, message: M) -> None:
        """Send ``message`` with the seq it has: a relay of another stream's message (its source numbered it)."""
        self._check(message)
        with self._lock:
            self._send(message)

    def _send(self, message: M) -> None:
        """Put ``message`` in its wire format (the lock is held): a packed one through shared memory when it can."""
        if self.shared_memory is None:
            self._pub.put(codec.encode_wire(message))
        else:
            lead, array = codec.pack_parts(message)
            if not self.shared_memory.put(self._pub, lead, array):
                self._pub.put(b"".join((lead, array)))  # codec.pack's bytes
        self.sent += 1

    def put_raw(self, payload: bytes, encoding: str | None = None) -> None:
        """Publish bytes as they are (replay, fault injection)."""
        with self._lock:
            self._pub.put(payload, encoding=encoding or self.encoding)
            self.sent += 1

    def close(self) -> None:
        self._pub.undeclare()


class Subscription:
    """A subscriber whose samples are handled in a worker thread, raw or decoded.

    ``handler(key, message)`` gets decoded messages of ``model`` (or of the model the encoding names when
    ``model`` is None); a sample that does not decode goes to ``on_error(sample, error)`` instead.
    With ``raw=True`` the handler gets the RawSample itself. ``accept(key)``, when given, picks the samples
    wanted among those the key expression matches before their payload is copied out of Zenoh (a wildcard
    cannot leave keys out).
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        handler: Callable[[str, Any], None],
        *,
        model: type[Message] | None = None,
        raw: bool = False,
        on_error: Callable[[RawSample, codec.DecodeError], None] | None = None,
        maxlen: int | None = None,
        per_key: bool = False,
        accept: Callable[[str], bool] | None = None,
    ) -> None:
        self.key_expr = key_expr
        self._accept = accept
        self._handler = handler
        self._model = model
        self._raw = raw
        self._on_error = on_error
        self.inbox: Inbox[RawSample] = Inbox(maxlen, per_key)
        self.received = 0
        self._worker = _Worker(f"sub:{key_expr}", self.inbox, self._handle)
        self._sub = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        if self._accept is not None and not self._accept(str(sample.key_expr)):
            return
        self.received += 1
        s = raw_sample(sample)
        if not self._raw:
            problem = codec.screen(s.payload, s.encoding, self._model)
            if problem is not None:  # reported now: in a keep-newest inbox a newer sample could replace it unread
                self._reject(s, problem)
                return
        self.inbox.put(s.key, s)

    def _reject(self, sample: RawSample, exc: codec.DecodeError) -> None:
        if self._on_error is not None:
            self._on_error(sample, exc)
        else:
            log.warning("dropped a sample on %s: %s", sample.key, exc)

    def _handle(self, key: str, sample: RawSample) -> None:
        if self._raw:
            self._handler(key, sample)
            return
        try:
            message = codec.decode(sample.payload, self._model or sample.encoding, encoding=sample.encoding)
        except codec.DecodeError as exc:
            self._reject(sample, exc)
            return
        self._handler(key, message)

    def close(self, drain_timeout: float | None = 5.0) -> None:
        """Stop receiving, then let the worker handle what is queued (``None``: however long that takes)."""
        self._sub.undeclare()
        self.inbox.close()
        if not self._worker.join(drain_timeout):
            log.warning(
                "%s: %d samples still queued after %s s; not waiting", self.key_expr, len(self.inbox), drain_timeout
            )


class Queryable(Generic[M]):
    """Answers requests of ``request_model`` on ``key`` with ``handler(request) -> Message``.

    Queries are queued and answered by a worker thread; a request that does not decode, or a handler that
    raises, gets an error reply naming the problem.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        request_model: type[M],
        handler: Callable[[M], Message],
        *,
        on_error: Callable[[str, Exception], None] | None = None,
    ) -> None:
        self.key = key
        self._request_model = request_model
        self._handler = handler
        self._on_error = on_error
        self._inbox: Inbox[zenoh.Query] = Inbox()
        self.answered = 0
        self._worker = _Worker(f"qbl:{key}", self._inbox, self._handle)
        self._qbl = session.declare_queryable(key, lambda q: self._inbox.put(key, q))

    def _handle(self, _key: str, query: zenoh.Query) -> None:
        with query:
            try:
                payload = query.payload
                if payload is None:
                    raise codec.ValidationFailed(f"{self.key}: the request has no payload")
                request = codec.decode(payload.to_bytes(), self._request_model, encoding=str(query.encoding))
                reply = self._handler(request)
            except Exception as exc:  # every failure becomes an error reply; the queryable keeps serving
                if self._on_error is not None:
                    self._on_error(self.key, exc)
                query.reply_err(f"{type(exc).__name__}: {exc}".encode(), encoding="text/plain")
                return
            query.reply(self.key, codec.encode_wire(reply), encoding=codec.wire_encoding_of(reply))
            self.answered += 1

    def close(self) -> None:
        self._qbl.undeclare()
        self._inbox.close()
        self._worker.join()


def _replies(
    session: zenoh.Session, key_expr: str, message: Message, reply_model: type[M], timeout: float, **get: Any
) -> Iterator[tuple[M | None, str]]:
    """Send ``message`` as a query; yield (decoded reply, "") or (None, why) for each reply as it comes."""
    replies = session.get(
        key_expr,
        payload=codec.encode_wire(message),
        encoding=codec.wire_encoding_of(message),
        timeout=timeout,
        congestion_control=zenoh.CongestionControl.BLOCK,
        **get,
    )
    for reply in replies:
        if reply.ok is not None:
            try:
                yield codec.decode(reply.ok.payload.to_bytes(), reply_model, encoding=str(reply.ok.encoding)), ""
            except codec.DecodeError as exc:
                yield None, f"{reply.ok.key_expr}: {exc}"
        elif reply.err is not None:
            yield None, reply.err.payload.to_bytes().decode("utf-8", "replace")


def request(session: zenoh.Session, key: str, message: Message, reply_model: type[M], *, timeout: float = 5.0) -> M:
    """Ask the queryable on ``key``; the first good reply, or RequestTimeout / RequestFailed."""
    errors: list[str] = []
    for reply, why in _replies(session, key, message, reply_model, timeout):
        if reply is not None:
            return reply
        errors.append(why)
    if errors:
        raise RequestFailed(f"{key}: {'; '.join(errors)}")
    raise RequestTimeout(f"{key}: no reply within {timeout:.1f} s (is the service running?)")


def gather(
    session: zenoh.Session, key_expr: str, message: Message, reply_model: type[M], *, timeout: float = 5.0
) -> tuple[list[M], list[str]]:
    """Ask every queryable matching ``key_expr``; (good replies, error texts) once all answered or time ran out."""
    good: list[M] = []
    errors: list[str] = []
    for reply, why in _replies(
        session, key_expr, message, reply_model, timeout, consolidation=zenoh.ConsolidationMode.NONE
    ):
        if reply is not None:
            good.append(reply)
        else:
            errors.append(why)
    return good, errors


@dataclass(frozen=True)
class Answer(Generic[M]):
    """One reply to ``ask_each``: the key asked, the key the reply came on, and the message or why there is none."""

    asked: str
    key: str
    message: M | None
    error: str = ""


def ask_each(
    session: zenoh.Session, keys: list[str], message: Message, reply_model: type[M], *, timeout: float = 5.0
) -> list[Answer[M]]:
    """Send ``message`` to each key in turn without waiting, then collect every reply of each (all of them: a
    second replier on one key shows as a second answer) until each query is done or ``timeout`` ran out."""
    payload = codec.encode_wire(message)
    encoding = codec.wire_encoding_of(message)
    pending = [
        (
            key,
            session.get(
                key,
                payload=payload,
                encoding=encoding,
                timeout=timeout,
                congestion_control=zenoh.CongestionControl.BLOCK,
                consolidation=zenoh.ConsolidationMode.NONE,
            ),
        )
        for key in keys
    ]
    out: list[Answer[M]] = []
    for key, replies in pending:
        for reply in replies:
            if reply.ok is not None:
                where = str(reply.ok.key_expr)
                try:
                    got = codec.decode(reply.ok.payload.to_bytes(), reply_model, encoding=str(reply.ok.encoding))
                    out.append(Answer(key, where, got))
                except codec.DecodeError as exc:
                    out.append(Answer(key, where, None, f"{where}: {exc}"))
            elif reply.err is not None:
                out.append(Answer(key, key, None, reply.err.payload.to_bytes().decode("utf-8", "replace")))
    return out


class Liveliness:
    """Tracks which names hold a liveliness token under ``<prefix>/*/alive``."""

    def __init__(self, session: zenoh.Session, prefix: str, on_change: Callable[[str, bool], None] | None = None):
        self._prefix = prefix
        self._alive: set[str] = set()
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._on_change = on_change
        self._sub = session.liveliness().declare_subscriber(
            topics.alive_wildcard(prefix), self._on_sample, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        name = topics.alive_name(str(sample.key_expr), self._prefix)
        if name is None:
            return
        up = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            if up:
                self._alive.add(name)
            else:
                self._alive.discard(name)
            self._cond.notify_all()
        if self._on_change is not None:
            self._on_change(name, up)

    @property
    def alive(self) -> frozenset[str]:
        with self._lock:
            return frozenset(self._alive)

    def wait_for(self, names: set[str] | frozenset[str], timeout: float, *, present: bool = True) -> bool:
        """Wait until all ``names`` are alive (or all gone, with present=False)."""
        with self._cond:
            return self._cond.wait_for(
                lambda: (names <= self._alive) if present else not (names & self._alive), timeout
            )

    def close(self) -> None:
        self._sub.undeclare()
