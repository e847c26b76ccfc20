"""The lab profile as configuration (core/network.py, tools/lab/keys.py): who may do what, where each
session connects, what a bad [hosts] table is told, what the certificates say."""

from __future__ import annotations

import stat

import pytest
from cryptography import x509
from cryptography.x509.oid import NameOID

from core.config import ConfigError, load_config
from core.network import Identity, acl, identities, permissions, router_zenoh_config, session_zenoh_config
from tools.lab.keys import init

BASE = """
[rig]
namespace = "lab/rig1"
[zenoh]
security = "mtls"
keys = "{keys}"
operators = ["alice"]
viewers = ["viewer"]
[hosts.robot]
address = "10.0.0.2"
[hosts.gpu]
address = "10.0.0.4"
links = ["robot"]
[actors.recorder]
kind = "recorder"
host = "robot"
[actors.follower]
kind = "follower"
host = "robot"
backend = "{backend}"
robot_ip = "10.0.1.10"
source = "pose"
[actors.policy]
kind = "policy"
host = "gpu"
checkpoint = "x.pt"
[actors.leader]
kind = "leader"
host = "gpu"
"""


def config(tmp_path, backend: str = "ur_rtde", text: str = BASE):
    path = tmp_path / "lab.toml"
    path.write_text(text.format(keys=tmp_path / "keys", backend=backend))
    return load_config(path, paths=False)


def may(cfg, ident: Identity, message: str, key: str, flow: str = "ingress") -> bool:
    """Whether the generated ACL lets `ident` send (ingress) / receive (egress) `message` on exactly `key`."""
    return any((flow, message) in grants and k == key for grants, k in permissions(cfg, ident))


def test_only_the_configured_producer_commands_and_only_the_follower_states(tmp_path):
    cfg = config(tmp_path)
    cmd, state = "lab/rig1/follower/cmd/pose", "lab/rig1/follower/state"
    assert may(cfg, Identity("actor", "policy"), "put", cmd)
    assert not may(cfg, Identity("actor", "leader"), "put", cmd)  # source = pose: the leader is no producer
    assert not may(cfg, Identity("actor", "leader"), "put", "lab/rig1/leader/joints")  # nobody obeys it
    assert [i.name for i in (Identity("actor", n) for n in cfg.actors) if may(cfg, i, "put", state)] == ["follower"]
    assert may(cfg, Identity("actor", "follower"), "declare_queryable", "lab/rig1/follower/@rpc/*")
    assert not may(cfg, Identity("actor", "policy"), "declare_queryable", "lab/rig1/follower/@rpc/*")
    assert not may(cfg, Identity("actor", "policy"), "liveliness_token", "lab/rig1/@alive/scheduler")


def test_a_real_arm_is_reset_by_operators_only_a_simulated_one_by_its_producer_too(tmp_path):
    reset = "lab/rig1/follower/@rpc/reset"
    real = config(tmp_path, "ur_rtde")
    assert may(real, Identity("operator", "alice"), "query", reset)
    assert not may(real, Identity("actor", "policy"), "query", reset)
    assert not may(real, Identity("viewer", "viewer"), "query", reset)
    sim = config(tmp_path, "sim")
    assert may(sim, Identity("actor", "policy"), "query", reset)


def test_viewers_read_and_do_nothing_else(tmp_path):
    cfg = config(tmp_path)
    grants = permissions(cfg, Identity("viewer", "viewer"))
    ingress = {m for g, _ in grants for f, m in g if f == "ingress"}
    assert ingress == {"declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"}
    assert permissions(cfg, Identity("viewer", "nobody")) == permissions(cfg, Identity("viewer", "viewer"))
    subjects = {s["cert_common_names"][0] for s in acl(cfg)["subjects"]}
    assert "viewer:nobody@lab/rig1" not in subjects  # not configured: matches no subject, may do nothing
    assert acl(cfg)["default_permission"] == "deny"


def test_sessions_dial_their_own_router_and_routers_their_links(tmp_path):
    cfg = config(tmp_path)
    gpu = router_zenoh_config(cfg, "gpu")
    assert gpu["listen"]["endpoints"] == ["tls/10.0.0.4:7447", "tls/127.0.0.1:7447"]
    assert gpu["connect"]["endpoints"] == ["tls/10.0.0.2:7447"]
    assert gpu["transport"]["link"]["protocols"] == ["tls"] and gpu["transport"]["link"]["tls"]["enable_mtls"]
    assert "connect" not in router_zenoh_config(cfg, "robot")
    s = session_zenoh_config(cfg, Identity("actor", "policy"), "gpu")
    assert s["mode"] == "client" and s["connect"]["endpoints"] == ["tls/127.0.0.1:7447"]
    assert s["transport"]["link"]["tls"]["connect_certificate"].endswith("actor/policy.pem")
    assert s["scouting"]["multicast"]["enabled"] is False


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.replace('host = "gpu"\ncheckpoint', 'host = "nas"\ncheckpoint'), "actors.policy.host: 'nas'"),
        (lambda t: t.replace('links = ["robot"]', 'links = ["tape"]'), "hosts.gpu.links: 'tape'"),
        (lambda t: t.replace('address = "10.0.0.4"\n', ""), "hosts.gpu.address: missing"),
        (lambda t: t.replace('keys = "{keys}"\n', ""), "zenoh.keys: missing"),
        (lambda t: t.split("[hosts.robot]")[0] + '[actors.x]\nkind = "recorder"\n', "needs [hosts.<name>]"),
        (lambda t: t.replace("[zenoh]\n", '[zenoh]\nembedded_router = "tcp/127.0.0.1:7"\n'), "leave zenoh.embedded_router"),
        (lambda t: t.replace('security = "mtls"', 'security = "tls"'), "zenoh.security: 'tls' is not one of"),
    ],
)
def test_a_bad_lab_config_names_the_key(tmp_path, edit, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace(".", r"\.")):
        config(tmp_path, text=edit(BASE))


def test_keys_init_signs_every_identity_with_its_name_and_hides_the_keys(tmp_path):
    cfg = config(tmp_path)
    made = init(cfg, tmp_path / "keys")
    assert len(made) == 4 + 2 + 2  # actors, routers, the operator and the viewer
    ca = x509.load_pem_x509_certificate((tmp_path / "keys/ca.pem").read_bytes())
    router = x509.load_pem_x509_certificate((tmp_path / "keys/router/gpu.pem").read_bytes())
    assert router.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "router:gpu@lab/rig1"
    router.verify_directly_issued_by(ca)
    sans = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "10.0.0.4" in {str(ip) for ip in sans.get_values_for_type(x509.IPAddress)}
    for key in (tmp_path / "keys").rglob("*.key"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
    with pytest.raises(ValueError, match="holds a CA already"):
        init(cfg, tmp_path / "keys")
    with pytest.raises(ConfigError, match="zenoh.keys: .*actor/follower.pem: no such file"):
        (tmp_path / "keys/actor/follower.pem").unlink()
        load_config(tmp_path / "lab.toml", host="robot")


@pytest.mark.parametrize("name", ["lab.toml", "lab-policy.toml"])
def test_the_shipped_lab_configs_are_secure_and_a_real_arm_is_reset_by_operators_only(name):
    from pathlib import Path

    cfg = load_config(Path(__file__).resolve().parents[1] / "deploy" / name, paths=False)
    assert cfg.zenoh.security == "mtls" and len(cfg.hosts) == 3
    assert all(router_zenoh_config(cfg, h)["access_control"]["default_permission"] == "deny" for h in cfg.hosts)
    reset = "lab/rig1/follower/@rpc/reset"
    allowed = [i for i in identities(cfg) if may(cfg, i, "query", reset)]
    assert [i.role for i in allowed] == ["operator"]
    producer = {"lab.toml": "leader", "lab-policy.toml": "policy"}[name]
    obeyed = "lab/rig1/leader/joints" if producer == "leader" else "lab/rig1/follower/cmd/pose"
    assert [i.name for i in identities(cfg) if i.role == "actor" and may(cfg, i, "put", obeyed)] == [producer]
