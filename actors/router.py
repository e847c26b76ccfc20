"""A host's Zenoh router as its own process (`hasten router --config CFG --host H`, started by the
host's supervisor when the config has [hosts]), with an audit log.

The router is Zenoh's: TLS links, mutual authentication and the access-control list are its own
(core/network.py writes their configuration). What this process adds is the account of who tried
what: Zenoh reports each refused message or declaration, each unknown identity and each refused TLS
handshake in its Rust log; the log goes into a pipe here, and the lines that matter become JSON
events on stderr like every actor's:
- `link` (opened / closed: the remote's address and certificate name),
- `denied` (an identity tried something the ACL does not allow: identity, what, key, flow; the first
  of each kind at once, repeats counted and logged once a second, so a flood cannot flood the log;
  with `[zenoh] audit = "messages"`, the default: it needs Zenoh's per-message trace, which costs
  the router a few % of a core; `audit = "connections"` keeps only the events below),
- `unknown_identity` (a certificate of the CA whose name is no subject of the ACL: it may do nothing),
- `tls_refused` (a handshake without a certificate, or with one from another CA).
At exit, a `stopped` line with every count.
"""

from __future__ import annotations

import collections
import json
import os
import re
import signal
import sys
import threading
import time
from typing import Any

import zenoh

from actors.runtime import write_log_line
from core.config import LaunchConfig
from core.network import router_zenoh_config

# Zenoh's ACL logs every decision at TRACE ("<zid> on <subject> is unauthorized to <what> (<flow>) on
# <key>"), also the permissions it computes for each new key (which are no attempt); a message or
# declaration it actually drops is followed, on the same thread, by the interceptor's "Msg intercepted!".
LOG_FILTER = {
    "messages": "warn,zenoh::net::routing::interceptor=trace,zenoh_link_tls=debug",
    # Without the per-message trace: unknown identities (INFO), refused and accepted handshakes.
    "connections": "warn,zenoh::net::routing::interceptor::access_control=info,zenoh_link_tls=debug",
}
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_DENIED = re.compile(
    r"(?:Using cached result: )?(?P<zid>[0-9a-f]+)(?: on (?P<subject>\S+))? is unauthorized to "
    r"(?P<what>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)"
)
_CN = re.compile(r"CertCommonName\(([^)]*)\)")
_IFACE = re.compile(r"Interface\(([^)]*)\)")
_UNKNOWN = re.compile(r"(?P<zid>[0-9a-f]+) did not match any configured ACL subject")
_TLS_ACCEPTED = re.compile(r"Accepted TLS connection on (?P<local>\S+): (?P<remote>\S+)\. Common Name: (?P<cn>.*)\.$")
_TLS_REFUSED = re.compile(r"zenoh_link_tls\S*: (?P<reason>invalid peer certificate: \w+|peer sent no certificates)")


class AuditLog:
    """Turns the router's Rust log lines into counted JSON events (see the module docstring)."""

    def __init__(self, host: str, out: Any = None) -> None:
        self.host = host
        self.out = out or sys.stderr
        self.counts: collections.Counter[str] = collections.Counter()
        self.denied: collections.Counter[tuple[str, str, str, str]] = collections.Counter()
        self._pending: collections.Counter[tuple[str, str, str, str]] = collections.Counter()
        self._names: dict[str, str] = {}  # zid -> certificate name
        self._last: dict[str, tuple[str, str, str, str, str | None]] = {}  # per thread: the last refusal seen
        self._lock = threading.Lock()

    def log(self, event: str, **fields: object) -> None:
        line = {"t": round(time.time(), 6), "actor": f"router:{self.host}", "event": event, **fields}
        write_log_line(self.out, line)

    def feed(self, raw: str) -> None:
        line = _ANSI.sub("", raw).rstrip()
        thread_m = _THREAD.search(line)
        thread = thread_m.group(1) if thread_m else ""
        if " authorized to " in line or "caching permissions" in line:
            self._last.pop(thread, None)  # a later drop on this thread is not that decision's
        elif "is unauthorized to" in line:
            m = _DENIED.search(line)
            if m is None:
                return
            subject = m["subject"] or ""
            cn = _CN.search(subject)
            if cn:
                self._names[m["zid"]] = cn.group(1)
            iface = _IFACE.search(subject)
            self._last[thread] = (m["zid"], m["what"], m["flow"], m["key"], iface.group(1) if iface else None)
        elif line.endswith("Msg intercepted!"):
            last = self._last.pop(thread, None)
            if last is None:  # dropped for an identity the ACL does not know at all
                last = ("?", "a message", "ingress", "?", None)
            self._denied(*last)
        elif "did not match any configured ACL subject" in line:
            m = _UNKNOWN.search(line)
            with self._lock:
                self.counts["unknown_identity"] += 1
            zid = m["zid"] if m else "?"
            self.log("unknown_identity", zid=zid, identity=self._names.get(zid), action="every message refused")
        elif "Accepted TLS connection" in line:
            m = _TLS_ACCEPTED.search(line)
            if m:
                with self._lock:
                    self.counts["tls_accepted"] += 1
                self.log("tls_accepted", remote=m["remote"], identity=m["cn"])
        elif "zenoh_link_tls" in line and ("invalid peer certificate" in line or "no certificates" in line):
            m = _TLS_REFUSED.search(line)
            with self._lock:
                self.counts["tls_refused"] += 1
            self.log("tls_refused", reason=m["reason"] if m else line[-200:])

    def _denied(self, zid: str, what: str, flow: str, key: str, interface: str | None) -> None:
        who = self._names.get(zid, f"zid {zid}")
        entry = (who, what, flow, key)
        with self._lock:
            self.counts["denied"] += 1
            first = entry not in self.denied
            self.denied[entry] += 1
            if not first:
                self._pending[entry] += 1
        if first:
            self.log("denied", identity=who, what=what, flow=flow, key=key, interface=interface)

    def flush_repeats(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, collections.Counter()
        for (who, what, flow, key), n in pending.items():
            self.log("denied", identity=who, what=what, flow=flow, key=key, repeats=n, total=self.denied[(who, what, flow, key)])

    def summary(self) -> dict[str, object]:
        with self._lock:
            return {
                **self.counts,
                "denied_by": [
                    {"identity": w, "what": what, "flow": f, "key": k, "count": n} for (w, what, f, k), n in self.denied.items()
                ],
            }


def _capture_rust_log(audit: AuditLog) -> None:
    """Zenoh's log goes to stdout: point fd 1 at a pipe read by a thread (Python's own output here
    goes to stderr)."""
    read_fd, write_fd = os.pipe()
    os.dup2(write_fd, 1)
    os.close(write_fd)
    sys.stdout = sys.stderr

    def pump() -> None:
        with os.fdopen(read_fd, "r", errors="replace") as pipe:
            for raw in pipe:
                try:
                    audit.feed(raw)
                except Exception as exc:  # a line we failed to parse must not end the audit
                    audit.log("audit_failed", error=f"{exc.__class__.__name__}: {exc}")

    threading.Thread(target=pump, name="audit", daemon=True).start()


def run_router(config: LaunchConfig, host: str) -> int:
    """Run `host`'s router until SIGTERM/SIGINT."""
    audit = AuditLog(host)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    secure = config.zenoh.security == "mtls"
    if secure:
        os.environ["RUST_LOG"] = LOG_FILTER[config.zenoh.audit]
        _capture_rust_log(audit)
    zenoh.init_log_from_env_or("error")
    cfg = router_zenoh_config(config, host)
    try:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    except zenoh.ZError as exc:
        audit.log("refused", error=f"could not listen on {', '.join(cfg['listen']['endpoints'])}: {exc}")
        print(f"hasten: router {host}: could not listen on {cfg['listen']['endpoints']}: {exc}", file=sys.stderr)
        return 3

    def on_link(event: zenoh.LinkEvent) -> None:
        link = event.link
        opened = event.kind == zenoh.SampleKind.PUT
        audit.log("link", state="opened" if opened else "closed", remote=link.dst, local=link.src,
                  identity=link.auth_identifier, zid=str(link.zid))  # fmt: skip

    links = session.info.declare_link_events_listener(on_link, history=True)
    audit.log(
        "started",
        security=config.zenoh.security,
        listen=cfg["listen"]["endpoints"],
        connect=cfg.get("connect", {}).get("endpoints", []),
        acl_rules=len(cfg["access_control"]["rules"]) if secure else 0,
        audit=config.zenoh.audit if secure else None,
    )
    try:
        while not stop.wait(1.0):
            audit.flush_repeats()
    finally:
        audit.flush_repeats()
        links.undeclare()
        session.close()
        audit.log("stopped", **audit.summary())
    return 0
