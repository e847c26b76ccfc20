"""The lab's keys are checked before anything starts: a process whose certificate has expired, names
an identity the routers' ACL has no subject for (it would start and be denied everything, silently),
or, for a router, lacks the address the other routers dial (TLS would refuse every link) refuses to
start and names the file and the problem; links close when a certificate expires
(`close_link_on_expiration`); `hasten doctor` reports each certificate's expiry date and warns
within 30 days. The lab config is deploy/lab.toml with its keys made by `hasten keys init`."""

from __future__ import annotations

import datetime
import json
import subprocess
import sys
from pathlib import Path

import pytest

from core.config import ConfigError, load_config
from core.network import Identity, session_zenoh_config
from tools.cli.rig_configs import derive_config
from tools.lab.keys import _load_ca, init, make_identity

ROOT = Path(__file__).resolve().parents[1]
HOST = "robot-pc"


def lab(tmp_path: Path, **changes) -> Path:
    return derive_config("lab", tmp_path / "lab.toml", changes={"zenoh.keys": str(tmp_path / "keys"), **changes})


@pytest.fixture
def keyed(tmp_path) -> Path:
    cfg = lab(tmp_path)
    init(load_config(cfg, paths=False), tmp_path / "keys")
    return cfg


def reissue(cfg: Path, ident: Identity, days_from: float, days_to: float) -> None:
    """`ident`'s certificate again, signed by the lab's CA, valid from/to these days from now."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization

    config = load_config(cfg, paths=False)
    keys = Path(config.zenoh.keys)
    ca_key, ca_cert = _load_ca(keys)
    old = x509.load_pem_x509_certificate(ident.cert_path(keys).read_bytes())
    key = serialization.load_pem_private_key(ident.key_path(keys).read_bytes(), password=None)
    now = datetime.datetime.now(datetime.UTC)
    builder = (
        x509.CertificateBuilder()
        .subject_name(old.subject)
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now + datetime.timedelta(days=days_from))
        .not_valid_after(now + datetime.timedelta(days=days_to))
    )
    for ext in old.extensions:
        builder = builder.add_extension(ext.value, ext.critical)
    ident.cert_path(keys).write_bytes(builder.sign(ca_key, hashes.SHA256()).public_bytes(serialization.Encoding.PEM))


def test_the_lab_s_own_keys_pass_and_links_close_on_expiry(keyed):
    config = load_config(keyed, host=HOST)  # the start check of every process on the robot's host
    tls = session_zenoh_config(config, Identity("actor", "follower"), HOST)["transport"]["link"]["tls"]
    assert tls["close_link_on_expiration"] is True


def test_an_expired_certificate_refuses_the_start_naming_it(keyed):
    reissue(keyed, Identity("actor", "follower"), -900, -1)
    with pytest.raises(ConfigError, match=r"actor/follower\.pem: expired on \d{4}-\d\d-\d\d"):
        load_config(keyed, host=HOST)
    load_config(keyed, host="gpu-box")  # the other hosts' processes do not present it


def test_a_certificate_of_another_namespace_matches_no_acl_subject(keyed, tmp_path):
    other = load_config(lab(tmp_path / "other", **{"rig.namespace": "lab/rig2"}), paths=False)
    make_identity(other, tmp_path / "keys", Identity("actor", "recorder"))  # the lab's CA, another rig's name
    with pytest.raises(
        ConfigError, match=r"recorder\.pem: names 'actor:recorder@lab/rig2'.*ACL's subject.*'actor:recorder@lab/rig1'"
    ):
        load_config(keyed, host=HOST)


def test_a_router_certificate_without_the_address_it_is_dialled_at_refuses(keyed, tmp_path):
    moved = lab(tmp_path, **{"hosts.robot-pc.address": "192.168.10.20"})  # the robot PC got another address
    with pytest.raises(ConfigError, match=r"router/robot-pc\.pem: does not carry 192\.168\.10\.20"):
        load_config(moved, host=HOST)


def test_the_doctor_reports_expiry_dates_and_warns_within_30_days(keyed):
    reissue(keyed, Identity("router", HOST), -1, 12)
    run = subprocess.run(
        [sys.executable, "-m", "tools.cli", "doctor", "--config", str(keyed), "--host", HOST, "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    rep = json.loads(run.stdout)
    certs = {c["target"]: c for c in rep["checks"] if c["name"] == "certificate"}
    assert set(certs) >= {"the lab CA", f"router {HOST}", "actor follower", "actor recorder"}
    soon = certs[f"router {HOST}"]
    assert soon["status"] == "warn" and "renew it soon" in soon["detail"] and 11 < soon["days_left"] <= 12
    assert certs["actor follower"]["status"] == "ok" and certs["actor follower"]["days_left"] > 800
    assert datetime.datetime.fromisoformat(certs["actor follower"]["expires"]) > datetime.datetime.now(datetime.UTC)
