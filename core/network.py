"""The rig's Zenoh network, as configuration: who connects where, over what, allowed to do what.

Two profiles (`[zenoh] security`):
- `open`: plain TCP, no credentials, no access control. The sim configs use it on loopback: any
  process on the machine may join, which is what a developer wants and nothing a lab should run.
- `mtls`: a router per host (`[hosts.<name>]`), routers linked by explicit endpoints, every link TLS
  with certificates from the lab's CA checked both ways (mutual TLS), actors clients of their own
  host's router, and a Zenoh access-control list on every router generated from the config: each
  identity may publish, subscribe, declare liveliness and send or answer queries only on what its
  role needs (`acl()`). All of it is Zenoh's own machinery (TLS links, `access_control`); this module
  only writes the configuration, so `core/` stays free of Zenoh.

Identities are certificate common names, `<role>:<name>@<namespace>` (`actor:follower@lab/rig1`,
`router:robot-pc@lab/rig1`, `operator:alice@lab/rig1`, `viewer:foxglove@lab/rig1`): the namespace in
the name keeps a certificate made for one rig from being any role on another rig of the same CA.
Keys live in one directory (`hasten keys init`): `ca.pem`, and `<role>/<name>.pem|.key`. Only paths
go into a Zenoh configuration, never key material, so nothing here can leak a secret into a log.
"""

from __future__ import annotations

import datetime
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from core.keys import RigKeys

if TYPE_CHECKING:
    from core.config import LaunchConfig

SECURITY_PROFILES = ("open", "mtls")
ROLES = ("actor", "router", "operator", "viewer")


@dataclass(frozen=True)
class Identity:
    role: str  # actor | router | operator | viewer
    name: str  # the actor's or host's or person's name

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"identity role {self.role!r} is not one of {', '.join(ROLES)}")

    def common_name(self, namespace: str) -> str:
        return f"{self.role}:{self.name}@{namespace}"

    def cert_path(self, keys_dir: str | Path) -> Path:
        return Path(keys_dir) / self.role / f"{self.name}.pem"

    def key_path(self, keys_dir: str | Path) -> Path:
        return Path(keys_dir) / self.role / f"{self.name}.key"


_ENDPOINT_PORT = re.compile(r"^(?P<head>[a-z]+/.+):(?P<port>\d+)(?P<tail>[?#].*)?$")


def endpoint_port(endpoint: str) -> int | None:
    """The port of a Zenoh endpoint ('tcp/127.0.0.1:7491' -> 7491; None: not of that form)."""
    m = _ENDPOINT_PORT.match(endpoint)
    return int(m["port"]) if m else None


def endpoint_with_port(endpoint: str, port: int) -> str:
    """The same endpoint on another port ('tcp/127.0.0.1:7491', 0 -> 'tcp/127.0.0.1:0')."""
    m = _ENDPOINT_PORT.match(endpoint)
    if m is None:
        raise ValueError(f"endpoint {endpoint!r}: expected PROTO/ADDRESS:PORT")
    return f"{m['head']}:{int(port)}{m['tail'] or ''}"


def ca_path(keys_dir: str | Path) -> Path:
    return Path(keys_dir) / "ca.pem"


def identities(config: LaunchConfig) -> list[Identity]:
    """Everyone the config names: its actors, each host's router, its operators and viewers."""
    z = config.zenoh
    out = [Identity("actor", name) for name in config.actors]
    out += [Identity("router", host) for host in config.hosts]
    out += [Identity("operator", name) for name in z.operators]
    out += [Identity("viewer", name) for name in z.viewers]
    return out


EXPIRY_WARNING_DAYS = 30  # `hasten doctor` warns of a certificate that expires sooner


@dataclass(frozen=True)
class CertificateInfo:
    """What the checks need of a certificate (core/io/certificates.py reads it)."""

    path: str
    common_name: str
    not_before: datetime.datetime
    not_after: datetime.datetime
    addresses: tuple[str, ...]  # subject alternative names: IP addresses and DNS names

    def days_left(self, now: datetime.datetime) -> float:
        return (self.not_after - now).total_seconds() / 86400.0


def certificate_problems(
    config: LaunchConfig, ident: Identity | None, cert: CertificateInfo, now: datetime.datetime
) -> list[str]:
    """Why `cert` (the CA's when `ident` is None, else `ident`'s) cannot serve the rig now: expired or
    not yet valid; a common name the routers' ACL has no subject for (every message it sent would be
    denied, silently); a router's certificate without the address the other routers dial."""
    problems = []
    if now >= cert.not_after:
        problems.append(f"expired on {cert.not_after:%Y-%m-%d %H:%M} UTC")
    if now < cert.not_before:
        problems.append(f"not valid before {cert.not_before:%Y-%m-%d %H:%M} UTC (is this machine's clock right?)")
    if ident is None:
        return problems
    expected = ident.common_name(config.rig.namespace)
    if cert.common_name != expected:
        problems.append(
            f"names {cert.common_name!r}, and the ACL's subject for {ident.role} {ident.name} is {expected!r}: every message"
            f" it sent would be denied (a certificate of another rig or namespace? `hasten keys add {ident.name}"
            f" --role {ident.role} --config {config.path}` makes the right one)"
        )
    if ident.role == "router" and ident.name in config.hosts:
        address = config.hosts[ident.name].address
        if address not in cert.addresses:
            carries = ", ".join(cert.addresses) or "none"
            problems.append(
                f"does not carry {address}, the address the other routers dial (it carries {carries}): TLS refuses their links"
            )
    return problems


def certificates_needed(config: LaunchConfig, host: str | None) -> list[tuple[Identity | None, Path]]:
    """(identity, certificate) the processes on `host` (None: every host) present: the CA's (None) first."""
    return [(None, ca_path(config.zenoh.keys))] + [
        (ident, ident.cert_path(config.zenoh.keys)) for ident in _identities_on(config, host)
    ]


def _identities_on(config: LaunchConfig, host: str | None) -> list[Identity]:
    hosts = list(config.hosts) if host is None else [host]
    routers = [Identity("router", h) for h in hosts if h in config.hosts]
    return routers + [Identity("actor", a.name) for a in config.actors_on(host)]


def files_needed(config: LaunchConfig, host: str | None) -> list[tuple[str, Path]]:
    """(what, path) of the key files the processes on `host` (None: every host) read."""
    z = config.zenoh
    if z.security != "mtls":
        return []
    out = [("the lab CA certificate", ca_path(z.keys))]
    for ident in _identities_on(config, host):
        out += [(f"{ident.role} {ident.name}'s certificate", ident.cert_path(z.keys))]
        out += [(f"{ident.role} {ident.name}'s private key", ident.key_path(z.keys))]
    return out


# --- endpoints ----------------------------------------------------------------------------------------
def _proto(config: LaunchConfig) -> str:
    return "tls" if config.zenoh.security == "mtls" else "tcp"


def _endpoint(proto: str, address: str, port: int) -> str:
    host = f"[{address}]" if ":" in address else address  # IPv6 literal
    return f"{proto}/{host}:{port}"


def router_listen(config: LaunchConfig, host: str) -> list[str]:
    """Where `host`'s router listens: its lab address (for the other routers) and loopback (for the
    actors on the host)."""
    h = config.hosts[host]
    proto = _proto(config)
    out = [_endpoint(proto, h.address, h.router_port)]
    if h.address not in ("127.0.0.1", "localhost", "::1"):
        out.append(_endpoint(proto, "127.0.0.1", h.router_port))
    return out


def router_connect(config: LaunchConfig, host: str) -> list[str]:
    """The routers `host`'s router dials (its `links`)."""
    proto = _proto(config)
    return [_endpoint(proto, config.hosts[o].address, config.hosts[o].router_port) for o in config.hosts[host].links]


def local_router(config: LaunchConfig, host: str) -> str:
    """The endpoint the processes on `host` connect to: their own router, over loopback."""
    return _endpoint(_proto(config), "127.0.0.1", config.hosts[host].router_port)


# --- Zenoh configurations (JSON-able dicts for zenoh.Config.from_json5) ------------------------------
def _tls(config: LaunchConfig, ident: Identity, listen: bool) -> dict[str, Any]:
    keys = config.zenoh.keys
    tls: dict[str, Any] = {
        "root_ca_certificate": str(ca_path(keys)),
        "enable_mtls": True,
        "connect_certificate": str(ident.cert_path(keys)),
        "connect_private_key": str(ident.key_path(keys)),
        "verify_name_on_connect": True,
        # A link whose certificate expires is closed then, not kept open until it drops.
        "close_link_on_expiration": True,
    }
    if listen:
        tls["listen_certificate"] = str(ident.cert_path(keys))
        tls["listen_private_key"] = str(ident.key_path(keys))
    return tls


def _common(config: LaunchConfig) -> dict[str, Any]:
    # No discovery of any kind: every link is one the config names.
    return {
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": config.zenoh.lease_ms}}},
    }


def router_zenoh_config(config: LaunchConfig, host: str) -> dict[str, Any]:
    """The Zenoh configuration of `host`'s router."""
    cfg = _common(config)
    cfg["mode"] = "router"
    cfg["listen"] = {"endpoints": router_listen(config, host)}
    connect = router_connect(config, host)
    if connect:
        # Dial forever: a router whose link was cut dials again when the link returns.
        cfg["connect"] = {"endpoints": connect, "timeout_ms": -1, "exit_on_failure": False}
    if config.zenoh.security == "mtls":
        cfg["transport"]["link"]["protocols"] = ["tls"]  # nothing but TLS is accepted
        cfg["transport"]["link"]["tls"] = _tls(config, Identity("router", host), listen=True)
        cfg["access_control"] = acl(config)
    return cfg


def session_zenoh_config(config: LaunchConfig, ident: Identity, host: str) -> dict[str, Any]:
    """The Zenoh configuration of a session on `host` acting as `ident` (an actor, an operator's or
    a viewer's tool): a client of the host's router."""
    cfg = _common(config)
    cfg["mode"] = "client"
    cfg["connect"] = {"endpoints": [local_router(config, host)]}
    if config.zenoh.security == "mtls":
        cfg["transport"]["link"]["tls"] = _tls(config, ident, listen=False)
    return cfg


# --- access control ------------------------------------------------------------------------------------
# Zenoh's ACL decides per message and declaration, at the router, in the direction seen from it:
# `ingress` = from the session to the router, `egress` = from the router to the session. Under
# default "deny", something passes only if an allow rule's key expression includes it, so each
# declaration below uses exactly the key the actor declares.
PUBLISH = (("ingress", "put"),)
SUBSCRIBE = (("ingress", "declare_subscriber"), ("egress", "put"))
CALL = (("ingress", "query"), ("egress", "reply"))
SERVE = (("ingress", "declare_queryable"), ("ingress", "reply"), ("egress", "query"))
TOKEN = (("ingress", "liveliness_token"),)
LEARN_SUBSCRIBERS = (("egress", "declare_subscriber"),)
LEARN_QUERYABLES = (("egress", "declare_queryable"),)
WATCH = (
    ("ingress", "liveliness_query"),
    ("ingress", "declare_liveliness_subscriber"),
    ("egress", "liveliness_token"),
    ("egress", "reply"),
)
EVERYTHING = tuple(
    (flow, m)
    for flow in ("ingress", "egress")
    for m in (
        "put",
        "delete",
        "declare_subscriber",
        "query",
        "reply",
        "declare_queryable",
        "liveliness_token",
        "liveliness_query",
        "declare_liveliness_subscriber",
    )
)


def permissions(config: LaunchConfig, ident: Identity) -> list[tuple[tuple[tuple[str, str], ...], str]]:
    """What `ident` may do: (flows and messages, key expression) pairs. The roles:
    - follower: obeys its configured source only; alone publishes follower state and camera and
      answers the follower's RPCs;
    - leader: publishes joints, feedback and episodes, reads follower state;
    - scheduler / rollouts / policy: command the pose key, publish episodes, read state (the policy: camera),
      call the follower's scene reset (a real arm: it moves to the start pose), its outcome
      RPC (sim) and the scheduler and the rollouts the recorder's sync; a protective-stop reset only with a
      simulated follower (a real arm: operators only);
    - recorder: reads every data key, answers its sync RPC;
    - dataset_writer: reads the command, state, its camera and the episodes; serves nothing;
    - operator: resets a protective stop, confirms a waiting scheduler (`hasten confirm`), reads
      everything (sim: the outcome too); viewer: reads
      everything, nothing else;
    - router: everything (each router enforces the ACL on its own sessions).
    Every actor publishes its status and its liveliness token, and watches the others'."""
    k = RigKeys(config.rig.namespace)
    ns = config.rig.namespace
    sim_follower = any(a.kind == "follower" and a.params.backend == "sim" for a in config.actors.values())
    follower = next((a for a in config.actors.values() if a.kind == "follower"), None)
    if ident.role == "router":
        return [(EVERYTHING, f"{ns}/**"), (EVERYTHING, f"{ns}/@alive/**"), (EVERYTHING, f"{ns}/*/@rpc/**")]
    if ident.role == "viewer":
        return [(SUBSCRIBE, k.all_data), (WATCH, k.alive_all)]
    if ident.role == "operator":
        out = [(SUBSCRIBE, k.all_data), (WATCH, k.alive_all), (CALL, k.rpc("follower", "reset"))]
        out += [(CALL, k.rpc(a.name, "confirm")) for a in config.actors.values() if a.kind == "scheduler"]
        out += [(CALL, k.rpc("follower", "outcome"))] if sim_follower else []
        # and learns that those RPCs exist (which grants nothing): its tools wait for the route before asking
        return out + [(LEARN_QUERYABLES, key) for grants, key in list(out) if grants == CALL]
    actor = config.actors.get(ident.name)
    if actor is None:
        return []
    out = [(PUBLISH, k.status(actor.name)), (TOKEN, k.alive(actor.name)), (WATCH, k.alive_all)]
    # A client publishes a key only once it knows someone subscribes (the router tells it): every
    # actor learns the data subscriptions and the RPCs that exist, which grants nothing.
    out += [(LEARN_SUBSCRIBERS, k.all_data), (LEARN_QUERYABLES, f"{ns}/*/@rpc/*")]
    p = actor.params
    # The scene reset starts every playback (a real arm: the move to the start pose); the outcome
    # and a producer's own protective-stop reset exist only in simulation.
    producer_rpcs = [k.rpc("follower", "reset_scene")]
    if sim_follower:
        producer_rpcs += [k.rpc("follower", "outcome"), k.rpc("follower", "reset")]
    obeyed = None
    if follower is not None:
        obeyed = k.leader_joints if follower.params.source == "leader" else k.follower_cmd_pose
    if actor.kind == "follower":
        source = k.leader_joints if p.source == "leader" else k.follower_cmd_pose
        out += [(SUBSCRIBE, source), (PUBLISH, k.follower_state), (PUBLISH, k.follower_camera(p.camera))]
        out += [(SERVE, k.rpc(actor.name, "*"))]
    elif actor.kind == "leader":
        out += [(SUBSCRIBE, k.follower_state), (PUBLISH, k.leader_feedback), (PUBLISH, k.episodes)]
        if obeyed == k.leader_joints:
            out.append((PUBLISH, k.leader_joints))
    elif actor.kind == "recorder":
        out += [(SUBSCRIBE, k.all_data), (SERVE, k.rpc(actor.name, "*"))]
    elif actor.kind == "dataset_writer":  # reads like the recorder, serves nothing
        out += [(SUBSCRIBE, key) for key in (k.follower_cmd_pose, k.follower_state, k.follower_camera(p.camera), k.episodes)]
    elif actor.kind in ("scheduler", "rollouts", "policy"):
        out += [(SUBSCRIBE, k.follower_state), (PUBLISH, k.episodes)]
        out += [(CALL, key) for key in producer_rpcs]
        if obeyed == k.follower_cmd_pose:
            out.append((PUBLISH, k.follower_cmd_pose))
        if actor.kind == "policy":
            out.append((SUBSCRIBE, k.follower_camera(p.camera)))
        else:
            out += [(CALL, k.rpc(r.name, "sync")) for r in config.actors.values() if r.kind == "recorder"]
        if actor.kind == "scheduler":
            out.append((SERVE, k.rpc(actor.name, "confirm")))  # the operator's word (only operators may call it)
    if actor.kind in ("leader", "policy"):  # before it exits (and ends the rig): is its episode recorded whole?
        out += [(CALL, k.rpc(r.name, "sync")) for r in config.actors.values() if r.kind == "recorder"]
    return out


def acl(config: LaunchConfig) -> dict[str, Any]:
    """The `access_control` section every router of the rig carries: default deny, one subject per
    identity (its certificate's common name), one allow rule per (flow, messages, key) group."""
    ns = config.rig.namespace
    rules, subjects, policies = [], [], []
    for ident in identities(config):
        subject = f"{ident.role}-{ident.name}"
        subjects.append({"id": subject, "cert_common_names": [ident.common_name(ns)]})
        ids = []
        for n, (grants, key) in enumerate(permissions(config, ident)):
            by_flow: dict[str, list[str]] = {}
            for flow, message in grants:
                by_flow.setdefault(flow, []).append(message)
            for flow, messages in by_flow.items():
                rule = f"{subject}-{n}-{flow}"
                rules.append({"id": rule, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": [key]})
                ids.append(rule)
        if ids:
            policies.append({"id": subject, "rules": ids, "subjects": [subject]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def role_table_md(config: LaunchConfig) -> str:
    """The ACL as a readable table (`hasten keys acl`): identity, what it may do, on which key."""
    lines = ["| identity | may | key |", "|---|---|---|"]
    for ident in identities(config):
        for grants, key in permissions(config, ident):
            may = "everything" if grants == EVERYTHING else ", ".join(f"{m} ({f})" for f, m in grants)
            lines.append(f"| `{ident.common_name(config.rig.namespace)}` | {may} | `{key}` |")
    return "\n".join(lines)
