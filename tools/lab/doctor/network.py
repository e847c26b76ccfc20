"""The Zenoh checks: each router the config names (a client session opened with the config's
security profile) and the hosts' clocks measured through their routers' timestamps. Zenoh calls run
in a thread that is left behind if it hangs."""

from __future__ import annotations

import errno
import re
import socket
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from tools.lab.doctor.check import CONNECT_TIMEOUT_S, FAIL, OK, SKIP, Check, _r, _why, tcp_connect
from tools.lab.doctor.identity import session_config, zenoh_identity

if TYPE_CHECKING:
    from core.config import LaunchConfig
    from core.network import Identity

ZENOH_TIMEOUT_S = 3.0
CLOCK_PROBES = 10
CLOCK_PROBE_WAIT_S = 0.5
# Recordings merge the hosts' wall-clock stamps (each message's header t_ns is taken where it is
# made) and datasets pair a leader reference with the follower state of its 20 ms tick: 5 ms is a
# quarter tick, so merged streams keep their order; it is far below the follower's 80 ms lab watchdog
# (which runs on its own monotonic clock) and far above what NTP or chrony holds on a lab network
# (well under 1 ms), so a synchronised lab passes with margin and an unsynchronised one does not.
CLOCK_BOUND_MS = 5.0


def _in_thread(fn, timeout_s: float, what: str):
    """fn() on a daemon thread, at most `timeout_s` (a hung Zenoh call is left behind, not waited for)."""
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["value"] = fn()
        except BaseException as exc:  # re-raised in the caller
            box["error"] = exc

    t = threading.Thread(target=run, daemon=True, name="doctor-zenoh")
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        raise TimeoutError(f"no answer within {timeout_s:g} s while {what}")
    if "error" in box:
        raise box["error"]
    return box["value"]


def parse_endpoint(endpoint: str) -> tuple[str, str, int] | None:
    """'tcp/127.0.0.1:7447' -> ('tcp', '127.0.0.1', 7447); None for what is no IP endpoint."""
    m = re.match(r"^(tcp|tls|quic|udp)/\[?([^\]]+?)\]?:(\d+)(?:[?#].*)?$", endpoint)
    return (m[1], m[2], int(m[3])) if m else None


@dataclass(frozen=True)
class RouterTarget:
    name: str  # a host of [hosts], or the [zenoh] key it comes from
    endpoint: str
    local: bool  # this machine runs it (when it does not answer: can it listen there?)
    listen: tuple[str, int] | None = None  # the address it listens on (local targets)


def router_targets(config: LaunchConfig, host: str | None, every_host: bool) -> list[RouterTarget]:
    """The routers to check: with [hosts], this host's (over loopback, as its actors connect) or, with
    `every_host`, every host's (this host's over loopback, the others at their addresses); without
    [hosts], the endpoints the actors use."""
    from core.network import _endpoint, _proto, local_router

    z = config.zenoh
    if config.hosts:
        out = []
        for name, h in config.hosts.items():
            if name == host:
                out.append(RouterTarget(name, local_router(config, name), True, (h.address, h.router_port)))
            elif every_host or host is None:
                out.append(RouterTarget(name, _endpoint(_proto(config), h.address, h.router_port), False))
        return out
    out = [RouterTarget("zenoh.connect", ep, False) for ep in z.connect]
    if z.embedded_router:
        local = not z.router_host or host is None or host == z.router_host
        parsed = parse_endpoint(z.embedded_router)
        name = f"embedded_router ({z.router_host})" if z.router_host else "embedded_router"
        out.append(RouterTarget(name, z.embedded_router, local, parsed[1:] if parsed else None))
    return out


def _open(cfg: dict):
    import json

    import zenoh

    return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))


def probe_router(cfg: dict, timeout_s: float = ZENOH_TIMEOUT_S) -> dict[str, Any]:
    """Open a client session with `cfg`: the router's (or peer's) id. Raises on failure."""

    def go() -> dict[str, Any]:
        session = _open(cfg)
        try:
            info = session.info
            return {"routers": [str(z) for z in info.routers_zid()], "peers": [str(z) for z in info.peers_zid()]}
        finally:
            session.close()

    return _in_thread(go, timeout_s, "opening a client session")


def listen_state(address: str, port: int) -> str | None:
    """None if this machine can listen on address:port now, else why not."""
    with socket.socket(socket.AF_INET6 if ":" in address else socket.AF_INET) as s:
        try:
            s.bind((address, port))
        except OSError as exc:
            if exc.errno == errno.EADDRNOTAVAIL:
                return f"this machine has no address {address}"
            if exc.errno == errno.EADDRINUSE:
                return f"port {port} of {address} is in use by another program"
            return f"cannot listen on {address}:{port}: {exc}"
    return None


def check_router(config: LaunchConfig, ident: Identity, t: RouterTarget) -> tuple[Check, bool]:
    """One router target: (the check, whether a session to it opened)."""
    values: dict[str, Any] = {"endpoint": t.endpoint, "security": config.zenoh.security}
    parsed = parse_endpoint(t.endpoint)
    if parsed is not None and parsed[0] in ("tcp", "tls"):
        try:
            tcp_connect(parsed[1], parsed[2], CONNECT_TIMEOUT_S).close()
        except ConnectionRefusedError:
            runs = "the supervisor starts it (hasten launch" + (f" ... --host {t.name})" if config.hosts else ")")
            if t.local and t.listen is not None:
                why = listen_state(*t.listen)
                if why is not None:
                    return Check("zenoh_router", FAIL, f"nothing listens at {t.endpoint}, and {why}", t.name, values), False
                return Check(
                    "zenoh_router",
                    SKIP,
                    f"no router runs at {t.endpoint} yet: {runs}; {t.listen[0]}:{t.listen[1]} is free",
                    t.name,
                    values,
                ), False
            return Check("zenoh_router", SKIP, f"no router runs at {t.endpoint} yet: {runs}", t.name, values), False
        except OSError as exc:
            return Check("zenoh_router", FAIL, f"{t.endpoint}: {_why(exc)} (network, firewall, address?)", t.name, values), False
    try:
        ids = probe_router(session_config(config, ident, t.endpoint))
    except Exception as exc:  # zenoh.ZError, TimeoutError
        hint = " (is the certificate signed by the lab's CA, named in its ACL?)" if config.zenoh.security == "mtls" else ""
        return Check("zenoh_router", FAIL, f"{t.endpoint}: a client session did not open: {exc}{hint}", t.name, values), False
    values.update(ids)
    if ids["routers"]:
        as_who = f" as {ident.role} {ident.name}" if config.zenoh.security == "mtls" else ""
        return Check("zenoh_router", OK, f"{t.endpoint}: router {ids['routers'][0]} answers{as_who}", t.name, values), True
    if ids["peers"]:
        return Check("zenoh_router", OK, f"{t.endpoint}: a peer answers (no router)", t.name, values), False
    return Check("zenoh_router", FAIL, f"{t.endpoint}: the session opened but sees no router", t.name, values), False


def clock_key(config: LaunchConfig) -> str:
    """Where the clock probe publishes: a verbatim `@` chunk, which no data subscription (the
    recorder's `<ns>/**`) matches, inside what the router role's ACL allows (`<ns>/*/@rpc/**`)."""
    return f"{config.rig.namespace}/doctor/@rpc/clock"


def probe_clock(
    cfg: dict, key: str, probes: int = CLOCK_PROBES, timeout_s: float = ZENOH_TIMEOUT_S
) -> list[tuple[int, int, int]]:
    """(sent, stamped, received) in ns per probe: a Zenoh router stamps a sample that arrives without
    a timestamp with its own clock (HLC, `timestamping.enabled.router`, on by default), so a put from
    one client session seen by a second client session of the same router carries the router's time,
    taken between this machine's send and receive times (one session does not do: its own
    subscriber gets the sample locally, unstamped)."""

    def go() -> list[tuple[int, int, int]]:
        import zenoh

        pub_session, sub_session = _open(cfg), _open(cfg)
        got: list[tuple[bytes, int, int | None]] = []
        cond = threading.Condition()

        def on_sample(sample: zenoh.Sample) -> None:
            now = time.time_ns()
            ts = sample.timestamp
            with cond:
                got.append((sample.payload.to_bytes(), now, None if ts is None else ts.get_time_as_ntp64().as_nanos()))
                cond.notify_all()

        try:
            sub = sub_session.declare_subscriber(key, on_sample)
            pub = pub_session.declare_publisher(key)
            deadline = time.monotonic() + 1.0
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            out = []
            for n in range(probes):
                nonce = f"{n}:{time.monotonic_ns()}".encode()
                sent = time.time_ns()
                pub.put(nonce)
                with cond:
                    cond.wait_for(lambda nonce=nonce: any(g[0] == nonce for g in got), CLOCK_PROBE_WAIT_S)
                    hit = next((g for g in got if g[0] == nonce), None)
                if hit is not None and hit[2] is not None:
                    out.append((sent, hit[2], hit[1]))
            sub.undeclare()
            pub.undeclare()
            return out
        finally:
            pub_session.close()
            sub_session.close()

    return _in_thread(go, timeout_s + probes * CLOCK_PROBE_WAIT_S, "probing the router's clock")


def clock_offset(probes: list[tuple[int, int, int]]) -> dict[str, float] | None:
    """The router's clock minus this machine's, from the probe with the shortest round trip:
    offset = stamped - (sent + received) / 2, uncertain by half that round trip."""
    if not probes:
        return None
    sent, stamped, received = min(probes, key=lambda p: p[2] - p[0])
    rtt = received - sent
    return {
        "offset_ms": _r((stamped - (sent + received) / 2) / 1e6, 3),
        "uncertainty_ms": _r(rtt / 2e6, 3),
        "round_trip_ms": _r(rtt / 1e6, 3),
        "probes": len(probes),
    }


def judge_clocks(
    measured: dict[str, dict], unmeasured: dict[str, str], this_host: str | None = None, bound_ms: float = CLOCK_BOUND_MS
) -> Check:
    """The hosts' clocks within `bound_ms` of each other. Each was measured against this machine's;
    `this_host` (the doctor runs on it) counts at offset 0 if its router was not measured. A host
    that could not be measured is named: with the others in time, the check is a skip."""
    values: dict[str, Any] = {"bound_ms": bound_ms, "hosts": measured, "unmeasured": unmeasured}
    parts = [f"{h} {m['offset_ms']:+.2f} ms ± {m['uncertainty_ms']:.2f}" for h, m in measured.items()]
    missing = "; ".join(f"{h} not measured: {w}" for h, w in unmeasured.items())
    if not measured:
        return Check("clocks", SKIP, f"not measured: {missing or 'no router to measure'}", "", values)
    offsets = {h: m["offset_ms"] for h, m in measured.items()}
    if this_host is not None and this_host not in offsets:
        offsets[this_host] = 0.0
    spread = max(offsets.values()) - min(offsets.values())
    values["spread_ms"] = _r(spread, 3)
    problems = []
    coarse = [h for h, m in measured.items() if m["uncertainty_ms"] > bound_ms]
    if coarse:
        problems.append(f"round trip to {', '.join(coarse)} too long to measure to {bound_ms:g} ms")
    if spread > bound_ms:
        hi, lo = max(offsets, key=offsets.get), min(offsets, key=offsets.get)
        problems.append(
            f"{hi} and {lo} are {spread:.2f} ms apart (bound {bound_ms:g} ms): synchronise the hosts' clocks (chrony / NTP)"
        )
    text = ", ".join(parts) + " (against this machine)" + (f"; {missing}" if missing else "")
    if problems:
        return Check("clocks", FAIL, "; ".join(problems) + ": " + text, "", values)
    if unmeasured:
        return Check("clocks", SKIP, f"measured within {bound_ms:g} ms: " + text, "", values)
    return Check("clocks", OK, f"within {bound_ms:g} ms: " + text, "", values)


def zenoh_checks(config: LaunchConfig, host: str | None) -> list[Check]:

    z = config.zenoh
    if not config.hosts and not z.connect and not z.embedded_router:
        why = "no router in this config" + (" (peer mode, multicast scouting)" if z.multicast_scouting else " (peer mode)")
        return [Check("zenoh_router", SKIP, why), Check("clocks", SKIP, "no router in this config")]
    ident, who = zenoh_identity(config, host)
    if ident is None:
        return [
            Check("zenoh_router", FAIL, f"zenoh.keys: {who}", host or "", {"security": z.security}),
            Check("clocks", SKIP, who),
        ]
    checks, reachable = [], {}
    for t in router_targets(config, host, every_host=False):
        check, opened = check_router(config, ident, t)
        checks.append(check)
        if opened:
            reachable[t.name] = t
    # the clocks: every host's router (others at their addresses); without [hosts], the routers above
    clock_targets = router_targets(config, host, every_host=True) if config.hosts else list(reachable.values())
    hosts_run = {a.common.host for a in config.actors.values()}
    if not config.hosts and len(hosts_run) < 2:
        checks.append(Check("clocks", SKIP, f"every actor runs on one host ({next(iter(hosts_run))}): one clock"))
        return checks
    if z.security == "mtls" and ident.role != "router":
        checks.append(
            Check(
                "clocks",
                SKIP,
                f"mtls: {ident.role} {ident.name} may not publish (the ACL); the clock probe needs this host's router"
                " identity: run the doctor with --host H on a host holding router/H.pem",
            )
        )
        return checks
    measured, unmeasured = {}, {}
    key = clock_key(config)
    for t in clock_targets:
        if t.name not in reachable:
            check, opened = check_router(config, ident, t)
            if not opened:
                unmeasured[t.name] = check.detail
                continue
        try:
            result = clock_offset(probe_clock(session_config(config, ident, t.endpoint), key))
        except Exception as exc:  # zenoh.ZError, TimeoutError
            unmeasured[t.name] = f"{t.endpoint}: {exc}"
            continue
        if result is None:
            unmeasured[t.name] = f"{t.endpoint}: no timestamped sample came back (router timestamping off?)"
        else:
            measured[t.name] = result
    checks.append(judge_clocks(measured, unmeasured, host))
    return checks
