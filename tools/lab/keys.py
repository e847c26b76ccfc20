"""`hasten keys`: the lab's certificate authority and one certificate per identity of a config.

    hasten keys init DIR --config deploy/lab.toml     # CA + every router, actor, operator, viewer
    hasten keys add NAME --config deploy/lab.toml [--role actor|operator|viewer|router]
    hasten keys acl --config deploy/lab.toml          # what each identity may do (the generated ACL)
    hasten keys bundle DIR --config deploy/lab.toml --host robot-pc --out OUT   # what one host needs

Certificates are X.509 (ECDSA P-256, SHA-256) made with `cryptography`; the common name is the
identity (`core.network.Identity.common_name`), which the routers' access-control list matches.
Routers' certificates carry their host's address and loopback as subject alternative names (the
TLS client checks the name it dialled). Private keys are written 0600, in a 0700 directory, and
never printed: the commands name files, not their content. The CA's key (`DIR/ca.key`) signs new
certificates; keep it off the rig's machines (only `ca.pem` travels).
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from core.config import LaunchConfig, load_config
from core.network import ROLES, Identity, ca_path, identities, role_table_md

CA_DAYS = 3650
LEAF_DAYS = 825  # the longest validity TLS clients commonly accept


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


def _write_private(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def make_ca(keys_dir: Path, name: str) -> None:
    """A self-signed CA: DIR/ca.pem (public) and DIR/ca.key (0600)."""
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    usage = x509.KeyUsage(
        digital_signature=True,
        key_cert_sign=True,
        crl_sign=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        encipher_only=False,
        decipher_only=False,
    )
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(_now() - datetime.timedelta(minutes=5))
        .not_valid_after(_now() + datetime.timedelta(days=CA_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(usage, critical=True)
        .sign(key, hashes.SHA256())
    )
    keys_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    _write_private(keys_dir / "ca.key", key)
    _write_cert(ca_path(keys_dir), cert)


def _load_ca(keys_dir: Path) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key_file, cert_file = keys_dir / "ca.key", ca_path(keys_dir)
    for f in (key_file, cert_file):
        if not f.exists():
            raise ValueError(f"{f}: no such file (create the lab's CA with `hasten keys init {keys_dir} --config CONFIG`)")
    key = serialization.load_pem_private_key(key_file.read_bytes(), password=None)
    return key, x509.load_pem_x509_certificate(cert_file.read_bytes())


def _alt_names(config: LaunchConfig, ident: Identity) -> list[x509.GeneralName]:
    names: list[str] = ["localhost", "127.0.0.1"]
    if ident.role == "router":
        names.append(config.hosts[ident.name].address)
    out: list[x509.GeneralName] = []
    for n in dict.fromkeys(names):
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            out.append(x509.DNSName(n))
    return out


def make_identity(config: LaunchConfig, keys_dir: Path, ident: Identity) -> Path:
    """DIR/<role>/<name>.pem and .key, signed by the lab's CA; returns the certificate's path."""
    ca_key, ca_cert = _load_ca(keys_dir)
    key = ec.generate_private_key(ec.SECP256R1())
    cn = ident.common_name(config.rig.namespace)
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(_now() - datetime.timedelta(minutes=5))
        .not_valid_after(_now() + datetime.timedelta(days=LEAF_DAYS))
        .add_extension(x509.SubjectAlternativeName(_alt_names(config, ident)), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    _write_private(ident.key_path(keys_dir), key)
    _write_cert(ident.cert_path(keys_dir), cert)
    return ident.cert_path(keys_dir)


def _manifest(config: LaunchConfig, keys_dir: Path) -> None:
    """DIR/identities.json: who has a certificate (names and files; no secrets)."""
    ns = config.rig.namespace
    have = [
        {"role": i.role, "name": i.name, "common_name": i.common_name(ns), "certificate": str(i.cert_path(keys_dir))}
        for role in ROLES
        for i in sorted((Identity(role, p.stem) for p in (keys_dir / role).glob("*.pem")), key=lambda i: i.name)
    ]
    (keys_dir / "identities.json").write_text(json.dumps({"namespace": ns, "identities": have}, indent=1) + "\n")


def init(config: LaunchConfig | list[LaunchConfig], keys_dir: Path, force: bool = False) -> list[Path]:
    """A new CA and a certificate for every identity of the config(s) (one lab: one namespace)."""
    configs = config if isinstance(config, list) else [config]
    namespaces = {c.rig.namespace for c in configs}
    if len(namespaces) != 1:
        raise ValueError(f"one CA per rig: the configs have several namespaces ({', '.join(sorted(namespaces))})")
    if ca_path(keys_dir).exists() and not force:
        raise ValueError(
            f"{keys_dir}: holds a CA already; `hasten keys add NAME` adds an identity to it "
            "(--force makes a new CA, and every certificate of the old one stops working)"
        )
    make_ca(keys_dir, f"hasten lab CA {configs[0].rig.namespace}")
    made: dict[Identity, Path] = {}
    for c in configs:
        for ident in identities(c):
            if ident not in made:
                made[ident] = make_identity(c, keys_dir, ident)
    _manifest(configs[0], keys_dir)
    return list(made.values())


def bundle(configs: list[LaunchConfig], keys_dir: Path, host: str, out: Path) -> list[Path]:
    """Copy what `host` needs into `out`, laid out as a keys directory: the CA certificate (never its
    key), the host's router, the actors every config runs there, and the lab's operators and viewers
    (their tools may run on any host)."""
    wanted = [ca_path(keys_dir)]
    for c in configs:
        if host not in c.hosts:
            raise ValueError(f"{c.path}: no host named {host!r} (have: {', '.join(c.hosts)})")
        idents = [Identity("router", host)] + [Identity("actor", a.name) for a in c.actors_on(host)]
        idents += [Identity("operator", n) for n in c.zenoh.operators] + [Identity("viewer", n) for n in c.zenoh.viewers]
        for ident in idents:
            wanted += [ident.cert_path(keys_dir), ident.key_path(keys_dir)]
    copied = []
    for src in dict.fromkeys(wanted):
        if not src.exists():
            raise ValueError(f"{src}: no such file (hasten keys init / add first)")
        dst = out / src.relative_to(keys_dir)
        dst.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd = os.open(dst, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if src.suffix == ".key" else 0o644)
        with os.fdopen(fd, "wb") as f:
            f.write(src.read_bytes())
        copied.append(dst)
    return copied


def cmd_keys(args: argparse.Namespace) -> int:
    configs = [load_config(c, paths=False) for c in (args.config if isinstance(args.config, list) else [args.config])]
    config = configs[0]
    if args.keys_command == "acl":
        print(role_table_md(config))
        return 0
    keys_dir = Path(args.dir or config.zenoh.keys or "")
    if args.keys_command == "bundle":
        files = bundle(configs, keys_dir, args.host, Path(args.out))
        print(f"{args.out}: {len(files)} files for host {args.host} (copy it to that host as {config.zenoh.keys})")
        return 0
    if not str(keys_dir) or str(keys_dir) == ".":
        raise ValueError(f"{config.path}: zenoh.keys is not set; give the directory (hasten keys {args.keys_command} DIR)")
    if args.keys_command == "init":
        made = init(configs, keys_dir, force=args.force)
        print(f"{keys_dir}: CA {ca_path(keys_dir)} and {len(made)} certificates ({', '.join(p.stem for p in made)})")
        print(f"copy to each host: {ca_path(keys_dir)}, router/<host>.*, and <role>/<name>.* of the actors it runs")
        print(f"keep {keys_dir / 'ca.key'} off the rig (it signs new identities)")
        return 0
    ident = Identity(args.role, args.name)
    if args.role == "actor" and args.name not in config.actors:
        raise ValueError(f"{config.path}: no actor named {args.name!r} (have: {', '.join(config.actors)})")
    if args.role == "router" and args.name not in config.hosts:
        raise ValueError(f"{config.path}: no host named {args.name!r} (have: {', '.join(config.hosts)})")
    listed = {"operator": config.zenoh.operators, "viewer": config.zenoh.viewers}.get(args.role)
    path = make_identity(config, keys_dir, ident)
    _manifest(config, keys_dir)
    print(f"{path} ({ident.common_name(config.rig.namespace)})")
    if listed is not None and args.name not in listed:
        print(f"note: add {args.name!r} to [zenoh] {args.role}s in {config.path}, or the routers give it no rights")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    keys = sub.add_parser("keys", help="the lab's CA and per-identity certificates for the mtls profile")
    ksub = keys.add_subparsers(dest="keys_command", required=True)
    init_p = ksub.add_parser("init", help="a new CA and a certificate for every router, actor, operator, viewer")
    init_p.add_argument("dir", nargs="?", help="keys directory (default: the config's zenoh.keys)")
    init_p.add_argument("--config", required=True, action="append", help="a config of the lab (repeat for several)")
    init_p.add_argument("--force", action="store_true", help="replace an existing CA")
    add_p = ksub.add_parser("add", help="a certificate for one more identity, signed by the lab's CA")
    add_p.add_argument("name")
    add_p.add_argument("--config", required=True)
    add_p.add_argument("--role", choices=ROLES, default="actor")
    add_p.add_argument("--dir", help="keys directory (default: the config's zenoh.keys)")
    acl_p = ksub.add_parser("acl", help="print what each identity may do under the config's access-control list")
    acl_p.add_argument("--config", required=True)
    bundle_p = ksub.add_parser("bundle", help="copy the files one host needs (CA certificate, its router, its actors)")
    bundle_p.add_argument("dir", nargs="?", help="keys directory (default: the config's zenoh.keys)")
    bundle_p.add_argument("--config", required=True, action="append", help="a config of the lab (repeat for several)")
    bundle_p.add_argument("--host", required=True)
    bundle_p.add_argument("--out", required=True)
    for p in (init_p, add_p, acl_p, bundle_p):
        p.set_defaults(func=cmd_keys)
    add_p.set_defaults(dir=None)
