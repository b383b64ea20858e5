"""The secured bus: ``twingrasp secure init``, a router process on mutual TLS with default-deny access control,
intruders who cannot get a plan or a reach answer through, and the whole mission on it (``demo --secure``).

Intruders: a certificate from another CA, no certificate, a plain tcp client on the TLS port (none of them
connects), and a valid identity that is not the assignment's (``planner``): its plan, its reach query and its
spoofed reach queryable are all dropped by the router, while the same actions by the right identities pass.
"""

from __future__ import annotations

import json
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from benchrun import quick
from procs import ROOT, Process, free_port, wait_alive, wait_port

from schemas import codec, topics
from schemas.geometry import Pose
from schemas.messages import AgentState, AssignmentStatus, GraspAssignment, ReachQuery, ReachReport
from services import bus
from services.secure import SecureInitError, init
from services.settings import BusSettings

P = "sec"


def test_init_writes_identities_configs_and_private_keys(tmp_path: Path) -> None:
    written = init(tmp_path / "s", ("alpha", "beta"), ("127.0.0.1", "auv.local"), 7448, P)
    names = {p.name for p in written}
    for role in ("router", "recorder", "perception", "planner", "assignment", "viz", "alpha", "beta"):
        assert {f"{role}.pem", f"{role}.key", f"{role}.json5"} <= names | {"router.json5"}
    for p in written:
        assert p.exists()
        if p.suffix == ".key":
            assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    router = json.loads((tmp_path / "s" / "router.json5").read_text())
    assert router["access_control"]["default_permission"] == "deny"
    assert router["transport"]["link"]["tls"]["enable_mtls"] is True
    assert router["listen"]["endpoints"] == ["tls/127.0.0.1:7448"]
    plan_rules = [
        r
        for r in router["access_control"]["rules"]
        if f"{P}/assignment/plan" in r["key_exprs"] and "put" in r["messages"] and r["flows"] == ["ingress"]
    ]
    assert [r["id"] for r in plan_rules] == ["assignment-plan"]
    with pytest.raises(SecureInitError, match="--force"):
        init(tmp_path / "s", ("alpha", "beta"))
    assert init(tmp_path / "s", ("alpha", "beta"), force=True)


def test_certificates_name_the_role_and_the_router_address(tmp_path: Path) -> None:
    from cryptography import x509

    init(tmp_path, ("alpha",), ("127.0.0.1",), 7449, P)
    router = x509.load_pem_x509_certificate((tmp_path / "router.pem").read_bytes())
    san = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    alpha = x509.load_pem_x509_certificate((tmp_path / "alpha.pem").read_bytes())
    cn = alpha.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value
    assert cn == "alpha"
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is True


# ---------------------------------------------------------------------------------------------- intruders


class Secured:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.port = free_port()
        self.dir = tmp / "secure"
        init(self.dir, ("alpha", "beta"), ("127.0.0.1",), self.port, P)
        self.endpoint = f"tls/127.0.0.1:{self.port}"
        self.router = Process(["router", "--config", str(self.dir / "router.json5")], tmp, "router")
        wait_port(self.port, timeout=90)
        self.sessions: list[zenoh.Session] = []
        self.viz = self.client("viz")
        self.seen: list[tuple[str, bytes]] = []
        self.cond = threading.Condition()
        self.states: list[AgentState] = []
        self.sub = bus.Subscription(self.viz, f"{P}/**", self._on, raw=True)
        self.alpha = Process(["agent", "--name", "alpha", "--camera-rate", "0", "--prefix", P, "--config",
                           str(self.dir / "alpha.json5")], tmp, "alpha")  # fmt: skip
        wait_alive(self.viz, P, "alpha", timeout=120)

    def client(self, role: str, config: Path | None = None) -> zenoh.Session:
        s = bus.open_session(BusSettings(config_file=config or self.dir / f"{role}.json5", prefix=P))
        self.sessions.append(s)
        return s

    def _on(self, key: str, s: bus.RawSample) -> None:
        with self.cond:
            self.seen.append((key, s.payload))
            if key.endswith("/state"):
                self.states.append(codec.decode(s.payload, AgentState))  # type: ignore[arg-type]
            self.cond.notify_all()

    def wait(self, pred, timeout: float) -> bool:  # type: ignore[no-untyped-def]
        with self.cond:
            return self.cond.wait_for(pred, timeout)

    def close(self) -> None:
        self.alpha.stop()
        self.sub.close()
        for s in self.sessions:
            s.close()
        self.router.stop()


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory):
    s = Secured(tmp_path_factory.mktemp("secured"))
    try:
        yield s
    finally:
        s.close()


def _plan(seq: int) -> GraspAssignment:
    return GraspAssignment(stamp=time.time_ns(), seq=seq, status=AssignmentStatus.WITHDRAWN, reasons=(f"test {seq}",))


def _put(session: zenoh.Session, key: str, message: GraspAssignment) -> None:
    pub = session.declare_publisher(key)
    pub.put(codec.encode(message), encoding=codec.encoding_of(message))
    pub.undeclare()


def _cannot_connect(settings: BusSettings) -> str:
    try:
        s = zenoh.open(settings.zenoh_config())
    except zenoh.ZError as exc:
        return str(exc)
    s.close()
    raise AssertionError("the session opened")


@pytest.mark.service
@pytest.mark.slow
def test_intruders_without_a_mission_certificate_cannot_connect(secured: Secured, tmp_path: Path) -> None:
    other = tmp_path / "other"
    init(other, ("alpha", "beta"), ("127.0.0.1",), secured.port, P)  # another CA, same names
    assert _cannot_connect(BusSettings(config_file=other / "assignment.json5", connect=(secured.endpoint,)))
    no_cert = json.loads((secured.dir / "assignment.json5").read_text())
    tls = no_cert["transport"]["link"]["tls"]
    del tls["connect_certificate"], tls["connect_private_key"]
    tls["enable_mtls"] = False
    (tmp_path / "nocert.json5").write_text(json.dumps(no_cert))
    assert _cannot_connect(BusSettings(config_file=tmp_path / "nocert.json5"))
    assert _cannot_connect(BusSettings(connect=(f"tcp/127.0.0.1:{secured.port}",)))


@pytest.mark.service
@pytest.mark.slow
def test_only_the_assignment_gets_a_plan_through(secured: Secured) -> None:
    planner = secured.client("planner")
    assignment = secured.client("assignment")
    key = topics.PLAN.key(P)
    _put(planner, key, _plan(101))  # a valid identity, but not the assignment's
    _put(assignment, key, _plan(102))
    assert secured.wait(lambda: any(k == key and b"test 102" in d for k, d in secured.seen), 20)
    with secured.cond:
        assert not any(k == key and b"test 101" in d for k, d in secured.seen)
    deletes: list[str] = []
    deleted = threading.Event()

    def on_delete(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            deletes.append(str(sample.key_expr))
            deleted.set()

    watcher = secured.viz.declare_subscriber(key, on_delete)
    try:
        secured.client("recorder").delete(key)  # deleting the plan is the assignment's alone too
        assignment.delete(key)
        assert deleted.wait(20)
        _put(assignment, key, _plan(103))  # sent after both deletes by the same router: seen after them
        assert secured.wait(lambda: any(k == key and b"test 103" in d for k, d in secured.seen), 20)
        assert deletes == [key]
    finally:
        watcher.undeclare()


@pytest.mark.service
@pytest.mark.slow
def test_only_the_vehicle_answers_reach_and_only_the_assignment_asks(secured: Secured) -> None:
    from helpers_candidates import pipe_candidates

    q = ReachQuery.of(pipe_candidates(n_axial=3, end_margin=0.5, angles=(0.0,)))
    planner = secured.client("planner")
    fake = ReachReport(vehicle="alpha", candidates_seq=0, T_world_vehicle=Pose.identity(), hull=(), arms=())
    spoof = bus.Queryable(planner, topics.REACH.key(P, vehicle="alpha"), ReachQuery, lambda _q: fake)
    try:
        assignment = secured.client("assignment")
        answers = bus.ask_each(assignment, [topics.REACH.key(P, vehicle="alpha")], q, ReachReport, timeout=60)
        good = [a for a in answers if a.message is not None]
        assert len(good) == 1 and good[0].message is not None and good[0].message.arms  # alpha's, not the spoof
        asked = bus.ask_each(planner, [topics.REACH.key(P, vehicle="alpha")], q, ReachReport, timeout=5)
        assert not [a for a in asked if a.message is not None and a.message.arms]  # no answer from alpha
    finally:
        spoof.close()


@pytest.mark.service
@pytest.mark.slow
def test_real_mission_completes_secured(tmp_path: Path) -> None:
    out = tmp_path / "secure.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "services", "demo", "--secure", "--out", str(out), "--quiet", "--timeout", "240"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "mission clean: grasped" in proc.stdout
    assert "alpha: grasped" in proc.stdout and "beta: grasped" in proc.stdout
    from services import mcapfile

    channels = {c["topic"] for c in mcapfile.info(out)["channels"]}
    assert {"twingrasp/assignment/plan", "twingrasp/alpha/state", "twingrasp/assignment/reach_query"} <= channels


@pytest.mark.service
@pytest.mark.slow
def test_bench_secure_vs_plain_smoke() -> None:
    out = quick("mission", "--secure", timeout=600)
    line = next(x for x in out.splitlines() if x.startswith("frame -> plan"))
    assert "plain 2 frames" in line and "secured (mutual TLS + ACL) 2 frames" in line and "ratio of medians" in line
