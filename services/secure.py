"""``twingrasp secure init DIR``: a mission's certificate authority, one identity per role, and Zenoh configs.

Writes, with the ``cryptography`` package (no openssl):

- ``ca.pem`` (the mission CA, ``basicConstraints CA:TRUE``) and ``ca.key``;
- ``<role>.pem`` / ``<role>.key`` for the router and every role (recorder, perception, planner, assignment,
  viz and each vehicle): the certificate's CN is the role, the router's carries the ``--host`` addresses as
  subjectAltNames (Zenoh checks the address, not the CN);
- ``router.json5``: mutual TLS on ``tls/<host>:<port>``, access control with default deny and rules by
  certificate CN (``acl_rules``);
- ``<role>.json5``: a client of the router over mutual TLS with the role's certificate.

Private keys are written mode 0600. Nothing is overwritten without ``force``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.errors import TwingraspError

SERVICES = ("recorder", "perception", "planner", "assignment", "viz")
DEFAULT_VEHICLES = ("alpha", "beta")
VALID_DAYS = 365
BUS_NAME = {"viz": "viz_bridge"}  # a role whose service announces itself under another name (services/viz_live.py)


class SecureInitError(TwingraspError):
    """The secure directory cannot be written (exists without --force, bad host, bad role name)."""


@dataclass(frozen=True)
class Rule:
    id: str
    flows: tuple[str, ...]
    messages: tuple[str, ...]
    keys: tuple[str, ...]

    def json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "permission": "allow",
            "flows": list(self.flows),
            "messages": list(self.messages),
            "key_exprs": list(self.keys),
        }


IN, OUT = ("ingress",), ("egress",)


def role_rules(role: str, prefix: str, vehicles: tuple[str, ...]) -> list[Rule]:
    """What one role may do through the router (everything else is denied)."""
    P = prefix
    me = BUS_NAME.get(role, role)
    r = [
        Rule(f"{role}-own-status", IN, ("put",), (f"{P}/{me}/status", f"{P}/{me}/error")),
        Rule(f"{role}-own-token", IN, ("liveliness_token",), (f"{P}/{me}/alive",)),
        Rule(f"{role}-watch-alive", IN, ("declare_liveliness_subscriber", "liveliness_query"), (f"{P}/*/alive",)),
        Rule(f"{role}-hear-alive", OUT, ("liveliness_token", "reply"), (f"{P}/*/alive",)),
        # Zenoh filters on the writer's side: a publisher (querier) that never hears of a matching subscriber
        # (queryable) sends nothing. Declarations carry key expressions only, so every role may hear them all.
        Rule(f"{role}-hear-declarations", OUT, ("declare_subscriber", "declare_queryable"), (f"{P}/**",)),
    ]

    def sub(name: str, *keys: str) -> list[Rule]:
        return [
            Rule(f"{role}-sub-{name}", IN, ("declare_subscriber",), keys),
            Rule(f"{role}-get-{name}", OUT, ("put", "delete"), keys),
        ]

    def serve(name: str, key: str) -> list[Rule]:
        return [
            Rule(f"{role}-serve-{name}", IN, ("declare_queryable", "reply"), (key,)),
            Rule(f"{role}-asked-{name}", OUT, ("query",), (key,)),
        ]

    if role in vehicles:
        r += [Rule(f"{role}-out", IN, ("put",), (f"{P}/{role}/state", f"{P}/{role}/camera/points"))]
        r += serve("reach", f"{P}/{role}/reach")
        r += sub("plan", f"{P}/assignment/plan")
    elif role == "perception":
        r += sub("camera", f"{P}/*/camera/points")
        r += [Rule(f"{role}-out", IN, ("put",), (f"{P}/perception/pipe",))]
    elif role == "planner":
        r += sub("pipe", f"{P}/perception/pipe")
        r += [Rule(f"{role}-out", IN, ("put",), (f"{P}/planner/candidates",))]
        r += serve("plan", f"{P}/planner/plan")
    elif role == "assignment":
        r += [
            Rule(f"{role}-plan", IN, ("put", "delete"), (f"{P}/assignment/plan",)),
            Rule(
                f"{role}-record-reach",
                IN,
                ("put",),
                (f"{P}/assignment/reach_query", f"{P}/assignment/reach_answer/*"),
            ),
            Rule(f"{role}-ask-reach", IN, ("query",), (f"{P}/*/reach",)),
            Rule(f"{role}-reach-answers", OUT, ("reply",), (f"{P}/*/reach",)),
        ]
        r += sub("inputs", f"{P}/planner/candidates", f"{P}/*/state")
        r += serve("solve", f"{P}/assignment/solve")
    elif role in ("recorder", "viz"):
        r += sub("everything", f"{P}/**")
    else:
        raise SecureInitError(f"no rules for role {role!r}")
    return r


def acl(prefix: str, vehicles: tuple[str, ...]) -> dict[str, Any]:
    """The router's access_control section: default deny, one subject per certificate CN."""
    roles = (*SERVICES, *vehicles)
    rules = [rule for role in roles for rule in role_rules(role, prefix, vehicles)]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [rule.json() for rule in rules],
        "subjects": [{"id": role, "cert_common_names": [role]} for role in roles],
        "policies": [
            {
                "id": f"{role}-policy",
                "rules": [rule.id for rule in role_rules(role, prefix, vehicles)],
                "subjects": [role],
            }
            for role in roles
        ],
    }


# ---------------------------------------------------------------------------------------------- certificates


def _key() -> Any:
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _name(cn: str) -> Any:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name(
        [x509.NameAttribute(NameOID.ORGANIZATION_NAME, "twingrasp"), x509.NameAttribute(NameOID.COMMON_NAME, cn)]
    )


def _san(host: str) -> Any:
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def make_ca(cn: str = "twingrasp mission CA") -> tuple[Any, Any]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    key = _key()
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(_name(cn))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(True, False, False, False, False, True, True, False, False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return key, cert


def make_leaf(ca_key: Any, ca_cert: Any, cn: str, hosts: tuple[str, ...], server: bool) -> tuple[Any, Any]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = _key()
    now = dt.datetime.now(dt.UTC)
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if server else [])
    names = [_san(h) for h in hosts] if server else [x509.DNSName(cn)]
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.KeyUsage(True, False, False, False, False, False, False, False, False), critical=True)
        .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    return key, cert


def _write_key(path: Path, key: Any) -> None:
    from cryptography.hazmat.primitives import serialization

    data = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _write_cert(path: Path, cert: Any) -> None:
    from cryptography.hazmat.primitives import serialization

    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


# ---------------------------------------------------------------------------------------------- configs


def router_config(out: Path, host: str, port: int, prefix: str, vehicles: tuple[str, ...]) -> dict[str, Any]:
    return {
        "mode": "router",
        "listen": {"endpoints": [f"tls/{host}:{port}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "listen_certificate": str(out / "router.pem"),
                    "listen_private_key": str(out / "router.key"),
                    "root_ca_certificate": str(out / "ca.pem"),
                    "enable_mtls": True,
                }
            }
        },
        "access_control": acl(prefix, vehicles),
    }


def client_config(out: Path, role: str, host: str, port: int) -> dict[str, Any]:
    return {
        "mode": "client",
        "connect": {"endpoints": [f"tls/{host}:{port}"]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": str(out / "ca.pem"),
                    "enable_mtls": True,
                    "connect_certificate": str(out / f"{role}.pem"),
                    "connect_private_key": str(out / f"{role}.key"),
                }
            }
        },
    }


def init(
    out: Path,
    vehicles: tuple[str, ...] = DEFAULT_VEHICLES,
    hosts: tuple[str, ...] = ("127.0.0.1",),
    port: int = 7447,
    prefix: str = "twingrasp",
    force: bool = False,
    extra_roles: tuple[str, ...] = (),
) -> list[Path]:
    """Write the CA, the identities and the configs into ``out``; the files written."""
    roles = (*SERVICES, *vehicles)
    for name in (*roles, *extra_roles):
        if not name or any(c in name for c in "/*$?# ") or name in ("router", "ca"):
            raise SecureInitError(f"role name {name!r} must be one key chunk, not 'router' or 'ca'")
    if len(set(roles)) != len(roles):
        raise SecureInitError(f"a vehicle may not be named like a service: {sorted(vehicles)} vs {list(SERVICES)}")
    if not hosts:
        raise SecureInitError("the router needs at least one --host address")
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    planned = [out / f for f in ("ca.pem", "ca.key", "router.pem", "router.key", "router.json5")]
    planned += [out / f"{r}.{ext}" for r in (*roles, *extra_roles) for ext in ("pem", "key", "json5")]
    existing = [p for p in planned if p.exists()]
    if existing and not force:
        raise SecureInitError(
            f"{out} already holds {len(existing)} of these files (e.g. {existing[0].name}); use --force to replace them"
        )
    ca_key, ca_cert = make_ca()
    _write_cert(out / "ca.pem", ca_cert)
    _write_key(out / "ca.key", ca_key)
    key, cert = make_leaf(ca_key, ca_cert, "router", hosts, server=True)
    _write_cert(out / "router.pem", cert)
    _write_key(out / "router.key", key)
    conf = router_config(out, hosts[0], port, prefix, vehicles)
    (out / "router.json5").write_text(json.dumps(conf, indent=2) + "\n")
    for role in (*roles, *extra_roles):
        key, cert = make_leaf(ca_key, ca_cert, role, (), server=False)
        _write_cert(out / f"{role}.pem", cert)
        _write_key(out / f"{role}.key", key)
        (out / f"{role}.json5").write_text(json.dumps(client_config(out, role, hosts[0], port), indent=2) + "\n")
    return planned


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=("init",), help="init: write a CA, identities and configs")
    p.add_argument("dir", type=Path, help="directory to write into")
    p.add_argument("--vehicles", nargs="+", default=list(DEFAULT_VEHICLES), metavar="NAME", help="vehicle identities")
    p.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="ADDR",
        help="address the router is reached at (repeatable; the first one is in the configs; default 127.0.0.1)",
    )
    p.add_argument("--port", type=int, default=7447, help="the router's TLS port (default %(default)s)")
    p.add_argument("--prefix", default="twingrasp", help="key prefix of the mission the rules are for")
    p.add_argument("--force", action="store_true", help="replace files that exist")


def run(args: argparse.Namespace) -> int:
    try:
        written = init(
            args.dir, tuple(args.vehicles), tuple(args.host) or ("127.0.0.1",), args.port, args.prefix, args.force
        )
    except SecureInitError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {len(written)} files to {args.dir}: router.json5 for the router, <role>.json5 for each role")
    return 0
