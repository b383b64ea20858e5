"""The service runtime: a session, a liveliness token, a 1 Hz status, error reports and a clean shutdown.

    with Service("planner", settings) as svc:
        svc.subscribe(topics.PIPE.key(settings.prefix), PipeCloud, on_pipe)
        svc.run_until_stopped()   # declares <prefix>/planner/alive, then waits for SIGINT/SIGTERM

The liveliness token is declared only once the service's subscribers and queryables exist, so a peer that
waits for it can publish at once.

Every entity the service declares is closed, newest first, when the ``with`` block ends; SIGINT and SIGTERM end
``run_until_stopped``.

The service owns its health: nodes change it through methods, from any thread, and the status reads one
consistent snapshot of it:

    svc.count("plans")                       # a running total
    svc.gauge("backlog", len(queue))         # a current value
    svc.degrade("no pipe") / svc.recover("no pipe")
    svc.set_detail("pipe: 4211 points from alpha in 0.016 s")
"""

from __future__ import annotations

import functools
import logging
import os
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Generic, Protocol, TypeVar

import zenoh

from schemas import codec, topics
from schemas.messages import ErrorReport, Message, ServiceState, ServiceStatus
from services import bus
from services.settings import BusSettings

log = logging.getLogger(__name__)

BUS_TEARDOWN_TIMEOUT = 10.0  # [s] the most a stopping service waits on the bus (a put, a session close)
FORCED_EXIT_CODE = 70  # the exit code of a service whose bus teardown did not finish in time


def _bounded(what: str, step: Callable[[], object]) -> None:
    """Run a teardown step that waits on the bus, at most BUS_TEARDOWN_TIMEOUT: a Zenoh put or session
    close can block (a peer that stopped reading, a link in trouble), and a service asked to stop must stop.
    Past the deadline the process exits at once with FORCED_EXIT_CODE and says why on stderr."""
    failed: list[BaseException] = []

    def run() -> None:
        try:
            step()
        except Exception as exc:  # logged below; the teardown goes on
            failed.append(exc)

    t = threading.Thread(target=run, name=what, daemon=True)
    t.start()
    t.join(BUS_TEARDOWN_TIMEOUT)
    if t.is_alive():
        msg = f"{what} did not finish within {BUS_TEARDOWN_TIMEOUT:g} s: exiting without waiting for it"
        log.error(msg)
        print(f"error: {msg}", file=sys.stderr, flush=True)
        os._exit(FORCED_EXIT_CODE)
    for exc in failed:
        log.error("%s failed: %s", what, exc)
M = TypeVar("M", bound=Message)
T = TypeVar("T")


class _Closable(Protocol):
    def close(self) -> None: ...


@dataclass(frozen=True)
class ServiceHealth:
    """One consistent reading of a service's counters and state (what its status reports)."""

    counters: Mapping[str, int]
    degraded: frozenset[str]  # the reasons the service is degraded; empty when it is up
    detail: str
    last_error: str


class Service:
    """One twingrasp process on the bus."""

    def __init__(self, name: str, settings: BusSettings, *, status_period: float = 1.0) -> None:
        self.name = name
        self.settings = settings
        self.prefix = settings.prefix
        self._counters: Counter[str] = Counter()
        self._degraded: set[str] = set()
        self._detail = ""
        self._last_error = ""
        self.stop_event = threading.Event()
        self._status_period = status_period
        self._started = time.monotonic()
        self._entities: list[_Closable] = []
        self._subscriptions: list[bus.Subscription] = []
        self._lock = threading.Lock()  # guards the health above and the lists of entities
        self._session: zenoh.Session | None = None

    # ------------------------------------------------------------------------------------------ lifetime

    def __enter__(self) -> Service:
        self._session = bus.open_session(self.settings)
        try:
            self._token: zenoh.LivelinessToken | None = None
            self._status_pub = bus.Publisher(
                self._session, topics.STATUS.key(self.prefix, service=self.name), ServiceStatus
            )
            self._error_pub = bus.Publisher(
                self._session, topics.ERROR.key(self.prefix, service=self.name), ErrorReport
            )
            self._status_thread = threading.Thread(target=self._status_loop, name=f"{self.name}:status", daemon=True)
            self._status_thread.start()
        except BaseException:
            self._session.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_event.set()
        self._status_thread.join(5.0)
        _bounded(f"{self.name}: announcing STOPPING", lambda: self.publish_status(ServiceState.STOPPING))
        for entity in reversed(self._entities):  # not bounded: the recorder drains its backlog here
            try:
                entity.close()
            except Exception:  # keep closing the rest; the failure is logged
                log.exception("%s: closing %r failed", self.name, entity)
        _bounded(f"{self.name}: closing the bus session", self._close_bus)

    def _close_bus(self) -> None:
        self._error_pub.close()
        self._status_pub.close()
        if self._token is not None:
            self._token.undeclare()
        assert self._session is not None
        self._session.close()

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError(f"service {self.name} is not started: use it in a with block")
        return self._session

    def announce(self) -> None:
        """Declare the liveliness token: call it once every subscriber and queryable is declared."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(topics.alive_key(self.prefix, self.name))

    def run_until_stopped(self, *, install_signals: bool = True) -> None:
        """Announce the service, then block until SIGINT/SIGTERM (or ``stop()``)."""
        self.announce()
        if install_signals:
            install_stop_signals(self.stop_event)
        # In slices, not one wait: Linux hands SIGINT to any thread of the process, Python runs its handler in
        # the main thread only, and a main thread blocked on a lock with no timeout is woken only by a signal
        # that lands on it. One that lands on a Zenoh or worker thread is handled at the next slice's end.
        while not self.stop_event.wait(STOP_POLL):
            pass

    def stop(self) -> None:
        self.stop_event.set()

    # ------------------------------------------------------------------------------------------ entities

    def own(self, entity: _Closable) -> Any:
        """Take an entity whose lifetime is the service's."""
        with self._lock:
            self._entities.append(entity)
        return entity

    def publisher(
        self, key: str, model: type[M], *, droppable: bool = False, remote_only: bool = False
    ) -> bus.Publisher[M]:
        return self.own(bus.Publisher(
            self.session, key, model, droppable=droppable, remote_only=remote_only,
            shared_memory=model.WIRE == "packed" and self._shared_memory,
        ))  # fmt: skip

    @functools.cached_property
    def _shared_memory(self) -> bool:
        """The Zenoh config's shared-memory switch, read once (it builds the whole config, file included)."""
        return self.settings.shared_memory()

    def subscribe(
        self,
        key_expr: str,
        model: type[M] | None,
        handler: Callable[[str, Any], None],
        *,
        maxlen: int | None = None,
        per_key: bool = False,
        accept: Callable[[str], bool] | None = None,
    ) -> bus.Subscription:
        """Decoded subscription; inputs that do not decode are counted and reported, never passed on.
        ``accept(key)``: which of the matching keys to take (see ``bus.Subscription``)."""

        def guarded(key: str, message: Any) -> None:
            self.count("received")
            try:
                handler(key, message)
            except Exception as exc:  # the service keeps serving; the failure is in its status
                log.exception("%s: handling %s failed", self.name, key)
                self.report_error(key, exc)

        sub = self.own(
            bus.Subscription(
                self.session,
                key_expr,
                guarded,
                model=model,
                on_error=self.reject,
                maxlen=maxlen,
                per_key=per_key,
                accept=accept,
            )
        )
        with self._lock:
            self._subscriptions.append(sub)
        return sub

    def serve(self, key: str, request_model: type[M], handler: Callable[[M], Message]) -> bus.Queryable[M]:
        return self.own(bus.Queryable(self.session, key, request_model, handler, on_error=self.report_error))

    def liveliness(self, on_change: Callable[[str, bool], None] | None = None) -> bus.Liveliness:
        return self.own(bus.Liveliness(self.session, self.prefix, on_change))

    # ------------------------------------------------------------------------------------------ health

    def count(self, name: str, n: int = 1) -> None:
        """Add ``n`` to the running total ``name``."""
        with self._lock:
            self._counters[name] += n

    def gauge(self, name: str, value: int) -> None:
        """Set ``name`` to a current value (a backlog, a duration), replacing what it was."""
        with self._lock:
            self._counters[name] = value

    def gauges(self, values: Mapping[str, int]) -> None:
        """Set several current values at once: a status shows all of them or none."""
        with self._lock:
            for name, value in values.items():
                self._counters[name] = value

    def degrade(self, reason: str) -> None:
        """The service is degraded for ``reason`` until ``recover(reason)``; the status lists every reason."""
        with self._lock:
            self._degraded.add(reason)

    def recover(self, reason: str) -> None:
        """``reason`` no longer holds (nothing happens if it did not)."""
        with self._lock:
            self._degraded.discard(reason)

    def set_detail(self, detail: str) -> None:
        """What the service did last, in words: the status's detail while it is not degraded."""
        with self._lock:
            self._detail = detail

    def health(self) -> ServiceHealth:
        """A consistent snapshot of the counters and state."""
        with self._lock:
            subscriptions = list(self._subscriptions)
            counters = Counter(self._counters)  # a name never counted reads 0
            degraded, detail, last_error = frozenset(self._degraded), self._detail, self._last_error
        counters["dropped_stale"] = sum(s.inbox.dropped for s in subscriptions)
        return ServiceHealth(MappingProxyType(counters), degraded, detail, last_error)

    def reject(self, sample: bus.RawSample, exc: codec.DecodeError) -> None:
        """Count a received sample that does not decode as rejected, and report it. Subscriptions call it from
        the Zenoh callback thread (a sample screened out on arrival) or from their worker (one that fails to
        decode) while ``received`` is counted on the worker: both are counted under the lock."""
        with self._lock:
            self._counters["received"] += 1
            self._counters["rejected"] += 1
        self.report_error(sample.key, exc, count=False)

    def report_error(self, key: str, exc: Exception | str, *, kind: str | None = None, count: bool = True) -> None:
        """Count an error, remember it for the status, and publish an ErrorReport."""
        kind = kind or (exc.kind if isinstance(exc, codec.DecodeError) else type(exc).__name__)
        detail = str(exc)
        last_error = f"{kind} on {key}: {detail}"[:2000]
        with self._lock:
            if count:
                self._counters["errors"] += 1
            self._last_error = last_error
        log.warning("%s: %s", self.name, last_error)
        try:
            self._error_pub.put(ErrorReport(stamp=time.time_ns(), service=self.name, key=key, kind=kind, detail=detail))
        except zenoh.ZError:
            log.exception("%s: could not publish an error report", self.name)

    def publish_status(self, state: ServiceState | None = None) -> ServiceStatus:
        health = self.health()
        if state is None:
            state = ServiceState.DEGRADED if health.degraded else ServiceState.UP
        return self._status_pub.put(
            ServiceStatus(
                stamp=time.time_ns(),
                service=self.name,
                state=state,
                uptime=time.monotonic() - self._started,
                counters=dict(health.counters),
                last_error=health.last_error,
                detail="; ".join(sorted(health.degraded)) or health.detail,
            )
        )

    def _status_loop(self) -> None:
        while not self.stop_event.is_set():
            try:
                self.publish_status()
            except zenoh.ZError:
                log.exception("%s: status publish failed", self.name)
            self.stop_event.wait(self._status_period)


class NewestWorker(Generic[T]):
    """A thread that works on the newest item handed to it, at most once per ``min_interval`` seconds.

    ``offer`` replaces any item not started yet (the replaced one is counted in ``superseded``), so a slow
    consumer never builds a backlog; ``kick`` runs again on the last item offered (e.g. when a vehicle returns).
    ``work`` exceptions are the caller's to handle inside ``work``. Close it before what ``work`` publishes on.
    """

    def __init__(self, name: str, work: Callable[[T], None], stop: threading.Event, min_interval: float = 0.0):
        self._work = work
        self._stop = stop
        self.min_interval = min_interval
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._item: T | None = None
        self._pending = False
        self.superseded = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def offer(self, item: T) -> None:
        with self._lock:
            if self._pending:
                self.superseded += 1
            self._item, self._pending = item, True
        self._wake.set()

    def kick(self) -> None:
        with self._lock:
            self._pending = self._item is not None
        self._wake.set()

    @property
    def pending(self) -> bool:
        """An item is waiting to be worked on."""
        with self._lock:
            return self._pending

    def close(self) -> None:
        """Stop (the stop event must be set) and wait for the item in hand."""
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(30.0)

    def _run(self) -> None:
        next_start = 0.0
        while not self._stop.is_set():
            if not self._wake.wait(0.5):
                continue
            wait = next_start - time.monotonic()
            if wait > 0 and self._stop.wait(wait):
                break
            self._wake.clear()
            with self._lock:
                item, pending, self._pending = self._item, self._pending, False
            if not pending or item is None:
                continue
            next_start = time.monotonic() + self.min_interval
            self._work(item)


STOP_POLL = 0.2  # [s] longest a stop signal that landed on another thread waits for the main thread


def install_stop_signals(event: threading.Event) -> None:
    """SIGINT and SIGTERM set ``event`` (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        return

    def _stop(_signum: int, _frame: object) -> None:
        event.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
