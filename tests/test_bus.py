"""The bus and the service runtime, on real Zenoh sessions over 127.0.0.1 (multicast scouting off)."""

from __future__ import annotations

import threading
import time

import pytest
from factories import agent_state, camera_cloud, service_status

from schemas import codec, topics
from schemas.messages import AgentState, CameraCloud, ErrorReport, ServiceState, ServiceStatus
from services import bus
from services.errors import RequestFailed, RequestTimeout
from services.runtime import Service
from services.settings import BusSettings

pytestmark = [pytest.mark.service]


def test_inbox_keeps_the_newest_per_key():
    box: bus.Inbox[int] = bus.Inbox(per_key=True)
    for i in range(5):
        box.put("a", i)
        box.put("b", 10 + i)
    assert len(box) == 2 and box.dropped == 8
    assert box.get(0) == ("a", 4)
    assert box.get(0) == ("b", 14)
    assert box.get(0.01) is None


def test_inbox_bounded_and_unbounded():
    ring: bus.Inbox[int] = bus.Inbox(maxlen=2)
    for i in range(5):
        ring.put("k", i)
    assert [ring.get(0), ring.get(0)] == [("k", 3), ("k", 4)] and ring.dropped == 3
    fifo: bus.Inbox[int] = bus.Inbox()
    for i in range(1000):
        fifo.put("k", i)
    fifo.close()
    drained = []
    while (got := fifo.get(0)) is not None:
        drained.append(got[1])
    assert drained == list(range(1000))  # closing drains, never drops


def test_settings_default_to_loopback_without_multicast():
    conf = BusSettings().zenoh_config()
    assert '"tcp/127.0.0.1:0"' in conf.get_json("listen/endpoints")
    assert BusSettings(connect=("tcp/127.0.0.1:7447",)).resolved_mode == "client"
    assert conf.get_json("scouting/multicast/enabled") == "false"
    with pytest.raises(ValueError, match="mode must be"):
        BusSettings(mode="satellite").zenoh_config()


@pytest.fixture
def pair(router, prefix):
    a = bus.open_session(BusSettings(connect=(router,), prefix=prefix))
    b = bus.open_session(BusSettings(connect=(router,), prefix=prefix))
    yield a, b
    a.close()
    b.close()


def _ready(session, prefix: str, name: str) -> object:
    """Declare a liveliness token for a test-side peer, so the other side can wait for it."""
    return session.liveliness().declare_token(topics.alive_key(prefix, name))


def test_typed_publish_subscribe_decodes_and_reports_bad_samples(pair, prefix):
    a, b = pair
    got: list[AgentState] = []
    errors: list[codec.DecodeError] = []
    done = threading.Event()
    key = topics.STATE.key(prefix, vehicle="alpha")

    def on_state(_k, m):
        got.append(m)
        if len(got) == 3:
            done.set()

    sub = bus.Subscription(b, key, on_state, model=AgentState, on_error=lambda s, e: errors.append(e))
    token = _ready(b, prefix, "listener")
    alive = bus.Liveliness(a, prefix)
    assert alive.wait_for({"listener"}, 10)
    pub = bus.Publisher(a, key, AgentState)
    pub.put(agent_state(0))
    pub.put_raw(b"not json at all")
    pub.put(agent_state(1))
    pub.put(agent_state(2))
    assert done.wait(10)
    assert [m.seq for m in got] == [0, 1, 2]
    assert len(errors) == 1 and isinstance(errors[0], codec.NotJson)
    with pytest.raises(TypeError, match="carries AgentState"):
        pub.put(service_status(0))  # type: ignore[arg-type]
    for e in (pub, sub, alive):
        e.close()
    token.undeclare()


def test_a_wildcard_subscription_takes_only_the_keys_it_accepts(pair, prefix):
    a, b = pair
    got: list[str] = []
    done = threading.Event()

    def on_state(k, m):
        got.append(m.vehicle)
        if m.vehicle == "beta" and m.seq == 1:
            done.set()

    wanted = topics.STATE.key(prefix, vehicle="beta")
    sub = bus.Subscription(b, topics.STATE.wildcard(prefix), on_state, model=AgentState, accept=lambda k: k == wanted)
    token = _ready(b, prefix, "listener")
    alive = bus.Liveliness(a, prefix)
    assert alive.wait_for({"listener"}, 10)
    pubs = {v: bus.Publisher(a, topics.STATE.key(prefix, vehicle=v), AgentState) for v in ("alpha", "beta")}
    for seq in range(2):
        for v, pub in pubs.items():
            pub.put(agent_state(seq, vehicle=v))
    assert done.wait(10)
    assert got == ["beta", "beta"] and sub.received == 2  # alpha's samples were never taken out of Zenoh
    for e in (*pubs.values(), sub, alive):
        e.close()
    token.undeclare()


def test_keep_newest_subscriber_bounds_latency_for_a_slow_consumer(pair, prefix):
    """A consumer 10x slower than the stream sees recent frames, not a growing backlog."""
    a, b = pair
    key = topics.CAMERA.key(prefix, vehicle="alpha")
    lags: list[float] = []
    seqs: list[int] = []

    def slow(_k, m):
        lags.append(time.time() - m.stamp / 1e9)
        seqs.append(m.seq)
        time.sleep(0.1)  # a slow consumer (the work), not synchronisation

    sub = bus.Subscription(b, key, slow, model=type(camera_cloud(0, 2, 2)), per_key=True)
    token = _ready(b, prefix, "slow")
    alive = bus.Liveliness(a, prefix)
    assert alive.wait_for({"slow"}, 10)
    pub = bus.Publisher(a, key, type(camera_cloud(0, 2, 2)))
    base = camera_cloud(0, 64, 48)
    for i in range(60):
        pub.put(base.model_copy(update={"seq": i, "stamp": time.time_ns()}))
        time.sleep(0.01)  # a 100 Hz stream
    deadline = time.monotonic() + 5
    while (not seqs or seqs[-1] != 59) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert seqs[-1] == 59  # the newest frame always arrives
    assert len(seqs) < 30  # frames in between were dropped, not queued
    assert max(lags) < 0.5  # no backlog: the 60 frames at 0.1 s each would take 6 s
    for e in (pub, sub, alive):
        e.close()
    token.undeclare()


def test_keep_newest_subscriber_reports_a_malformed_sample_even_when_a_newer_one_supersedes_it(pair, prefix):
    """A sample that is certainly not the subscribed schema (not a JSON object, or an encoding naming another
    schema) is reported on arrival: a newer good sample replacing it in the keep-newest slot must not hide it."""
    a, b = pair
    key = topics.STATE.key(prefix, vehicle="alpha")
    errors: list[codec.DecodeError] = []
    seqs: list[int] = []
    busy = threading.Event()

    def slow(_k, m):
        seqs.append(m.seq)
        busy.set()
        time.sleep(0.5)  # the consumer is at work while the bad samples and their successors arrive

    sub = bus.Subscription(b, key, slow, model=AgentState, on_error=lambda s, e: errors.append(e), maxlen=1)
    token = _ready(b, prefix, "slow")
    alive = bus.Liveliness(a, prefix)
    assert alive.wait_for({"slow"}, 10)
    pub = bus.Publisher(a, key, AgentState)
    pub.put(agent_state(0))
    assert busy.wait(10)
    pub.put_raw(b"\x00not json{")
    pub.put(agent_state(1))
    a.put(key, codec.encode(service_status(0)), encoding=codec.encoding_of(ServiceStatus))
    pub.put(agent_state(2))
    deadline = time.monotonic() + 10
    while (not seqs or seqs[-1] != 2) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert seqs[0] == 0 and seqs[-1] == 2 and 1 not in seqs  # 1 was superseded unread, as designed
    assert [type(e) for e in errors] == [codec.NotJson, codec.UnknownSchema], errors
    assert "ServiceStatus" in str(errors[1]) and "AgentState" in str(errors[1])
    for e in (pub, sub, alive):
        e.close()
    token.undeclare()


def test_request_reply_with_errors_and_deadline(pair, prefix):
    a, b = pair
    key = topics.PLAN_QUERY.key(prefix)

    def handler(req: ErrorReport) -> ServiceStatus:
        if req.kind == "boom":
            raise ValueError("the handler refused")
        return service_status(7, service=req.service)

    qbl = bus.Queryable(b, key, ErrorReport, handler)
    token = _ready(b, prefix, "answerer")
    alive = bus.Liveliness(a, prefix)
    assert alive.wait_for({"answerer"}, 10)
    ok = bus.request(a, key, ErrorReport(service="x", key="k", kind="fine", detail=""), ServiceStatus, timeout=5)
    assert ok.service == "x" and ok.seq == 7
    with pytest.raises(RequestFailed, match="the handler refused"):
        bus.request(a, key, ErrorReport(service="x", key="k", kind="boom", detail=""), ServiceStatus, timeout=5)
    with pytest.raises(RequestFailed, match="ValidationFailed"):
        bus.request(a, key, service_status(1), ServiceStatus, timeout=5)  # wrong request model
    with pytest.raises(RequestTimeout, match="no reply"):
        bus.request(a, topics.SOLVE_QUERY.key(prefix), service_status(1), ServiceStatus, timeout=0.5)
    for e in (qbl, alive):
        e.close()
    token.undeclare()


def test_service_status_errors_and_liveliness(router, prefix, pair):
    a, _ = pair
    statuses: list[ServiceStatus] = []
    reports: list[ErrorReport] = []
    sub_s = bus.Subscription(
        a, topics.STATUS.key(prefix, service="echo"), lambda k, m: statuses.append(m), model=ServiceStatus
    )
    sub_e = bus.Subscription(
        a, topics.ERROR.key(prefix, service="echo"), lambda k, m: reports.append(m), model=ErrorReport
    )
    alive = bus.Liveliness(a, prefix)
    key = topics.STATE.key(prefix, vehicle="alpha")
    handled = threading.Event()
    settings = BusSettings(connect=(router,), prefix=prefix)
    with Service("echo", settings, status_period=0.2) as svc:
        svc.subscribe(key, AgentState, lambda k, m: handled.set())
        svc.announce()
        assert alive.wait_for({"echo"}, 10)
        pub = bus.Publisher(a, key, AgentState)
        pub.put_raw(b'{"schema_version": 1, "vehicle": 3}')
        pub.put(agent_state(0))
        assert handled.wait(10)  # a bad message does not stop the service from serving the next
        deadline = time.monotonic() + 5
        while not (reports and statuses and statuses[-1].counters.get("rejected")) and time.monotonic() < deadline:
            time.sleep(0.05)
        pub.close()
    assert alive.wait_for({"echo"}, 10, present=False)
    # The subscription hands statuses over from its worker thread: the last one may still be on its way.
    deadline = time.monotonic() + 5
    while not (statuses and statuses[-1].state == ServiceState.STOPPING) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert reports[0].kind == "ValidationFailed" and "vehicle" in reports[0].detail
    assert statuses[-1].state == ServiceState.STOPPING
    up = [s for s in statuses if s.state != ServiceState.STOPPING]
    assert up[-1].counters["rejected"] == 1 and up[-1].counters["received"] == 2
    assert "ValidationFailed" in up[-1].last_error
    for e in (sub_s, sub_e, alive):
        e.close()


def test_a_publisher_numbers_its_stream_even_when_two_threads_share_it(pair, prefix):
    """The publisher stamps ``seq``: two threads putting on one stream at once send distinct numbers, in the
    order they are sent; a reply numbered from the same stream takes its number from the same counter."""
    a, b = pair
    key = topics.STATE.key(prefix, vehicle="alpha")
    got: list[int] = []
    done = threading.Event()
    n = 200

    def on_state(_k, m):
        got.append(m.seq)
        if len(got) == 2 * n:
            done.set()

    sub = bus.Subscription(b, key, on_state, model=AgentState)
    token = _ready(b, prefix, "listener")
    alive = bus.Liveliness(a, prefix)
    assert alive.wait_for({"listener"}, 10)
    pub = bus.Publisher(a, key, AgentState)
    start = threading.Barrier(2)

    def put_many() -> None:
        start.wait()
        for _ in range(n):
            pub.put(agent_state(0))

    threads = [threading.Thread(target=put_many) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert done.wait(10), f"{len(got)} of {2 * n} states arrived"
    assert got == list(range(2 * n))  # every number once, and the wire order is the numbering order
    reply = pub.number(agent_state(0))
    assert reply.seq == 2 * n and pub.put(agent_state(0)).seq == 2 * n + 1
    for e in (pub, sub, alive):
        e.close()
    token.undeclare()


def test_camera_clouds_travel_packed_and_a_malformed_packed_sample_is_named_and_survived(pair, prefix):
    """Packed on the wire, the same model on arrival (bit-exact records, a read-only view of the payload); each
    malformed packed sample reaches on_error with its typed error, old JSON clouds still decode, and the
    subscription keeps serving."""
    a, b = pair
    key = topics.CAMERA.key(prefix, vehicle="alpha")
    got: list[tuple[str, object]] = []
    errors: list[codec.DecodeError] = []
    cond = threading.Condition()

    def on_cloud(_k, m):
        with cond:
            got.append(("cloud", m))
            cond.notify_all()

    def on_error(_s, e):
        with cond:
            errors.append(e)
            cond.notify_all()

    sub = bus.Subscription(b, key, on_cloud, model=CameraCloud, on_error=on_error)
    token = _ready(b, prefix, "listener")
    alive = bus.Liveliness(a, prefix)
    assert alive.wait_for({"listener"}, 10)
    pub = bus.Publisher(a, key, CameraCloud)
    assert pub.encoding == codec.packed_encoding_of(CameraCloud)
    cloud = camera_cloud(3, 32, 24)
    sent = pub.put(cloud)
    good = codec.pack(sent)
    bad_magic = b"\x89TGX" + good[4:]
    mismatch = good[:8] + (len(good)).to_bytes(8, "little") + good[16:]  # array length is the payload's
    for payload in (good[:-1], bad_magic, mismatch, codec.encode(sent)):
        pub.put_raw(payload)  # with the packed encoding: the JSON one is not packed either
    pub.put_raw(codec.encode(sent), codec.encoding_of(CameraCloud))  # an old JSON cloud, named as such
    pub.put(cloud)
    with cond:
        assert cond.wait_for(lambda: len(got) == 3 and len(errors) == 4, 15), (got, errors)
    assert [type(e) for e in errors] == [codec.TruncatedPayload, codec.BadMagic, codec.TruncatedPayload,
                                         codec.BadMagic]  # fmt: skip
    assert all("CameraCloud" in str(e) for e in errors)
    first, old, last = (m for _, m in got)
    assert first == sent and old == sent and last.seq == sent.seq + 1  # type: ignore[attr-defined]
    assert bytes(first.points.data) == bytes(cloud.points.data)  # type: ignore[attr-defined]
    assert isinstance(first.points.data, memoryview) and first.points.data.readonly  # type: ignore[attr-defined]
    for e in (pub, sub, alive):
        e.close()
    token.undeclare()


def test_packed_clouds_go_through_shared_memory_and_arrive_whole_everywhere(router, prefix, pair):
    """A 1.2 MB cloud is written into the publisher's shared-memory pool: a receiver with shared memory gets
    it as a shared buffer, one with shared memory off gets the same bytes; when receivers hold every buffer of
    the pool, the publisher sends bytes instead of waiting, and takes buffers again once they are dropped."""
    a, b = pair
    no_shm = {"transport/shared_memory/enabled": False}
    c = bus.open_session(BusSettings(connect=(router,), prefix=prefix, extra=no_shm))
    key = topics.CAMERA.key(prefix, vehicle="alpha")
    cond = threading.Condition()
    got: dict[str, list[tuple[bytes, bool]]] = {"shm": [], "no shm": []}
    held: list[object] = []  # payloads the shared-memory receiver keeps: their buffers stay taken

    def on(name: str, keep: list[bool]):
        def f(sample):
            with cond:
                got[name].append((sample.payload.to_bytes(), sample.payload.as_shm() is not None))
                if keep[0]:
                    held.append(sample.payload)
                cond.notify_all()

        return f

    hold = [True]
    subs = [b.declare_subscriber(key, on("shm", hold)), c.declare_subscriber(key, on("no shm", [False]))]
    tokens = [_ready(b, prefix, "shm"), _ready(c, prefix, "no-shm")]
    alive = bus.Liveliness(a, prefix)
    assert alive.wait_for({"shm", "no-shm"}, 10)
    pub = bus.Publisher(a, key, CameraCloud)
    assert BusSettings().shared_memory() and pub.shared_memory is not None
    assert not BusSettings(extra=no_shm).shared_memory()
    assert bus.Publisher(a, key, CameraCloud, shared_memory=False).shared_memory is None
    assert bus.Publisher(a, topics.STATE.key(prefix, vehicle="alpha"), AgentState).shared_memory is None  # JSON
    cloud = camera_cloud(1, 320, 240)
    sent = [codec.pack(pub.put(cloud)) for _ in range(3 * bus.SharedMemoryWriter.POOL_MESSAGES)]  # the pool holds 2x
    with cond:
        arrived_all = cond.wait_for(lambda: all(len(v) == len(sent) for v in got.values()), 15)
        assert arrived_all, {k: len(v) for k, v in got.items()}
    for name, arrived in got.items():
        assert [p for p, _ in arrived] == sent, name  # every byte, in order
    writer = pub.shared_memory
    assert writer.puts >= 1 and writer.fallbacks >= 1 and writer.puts + writer.fallbacks == len(sent)
    assert all(s for _, s in got["shm"][: writer.puts])  # (a fallback's bytes may go into Zenoh's own pool)
    assert not any(s for _, s in got["no shm"])  # shared memory off: Zenoh copied the bytes out
    hold[0] = False
    with cond:
        held.clear()  # the buffers are free again
    before, deadline = writer.puts, time.monotonic() + 10
    while writer.puts == before and time.monotonic() < deadline:
        pub.put(cloud)  # a buffer may be released a moment after the receiver drops it
        time.sleep(0.05)
    assert writer.puts > before, "no buffer was taken again after the receiver let go"
    for s in subs:
        s.undeclare()
    for t in tokens:
        t.undeclare()
    for e in (pub, alive):
        e.close()
    c.close()
