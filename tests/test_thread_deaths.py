"""No thread of an actor dies silently: an exception that ends one (a bounded writer's encode, the
status publisher) is logged with its traceback, counted, and ends the actor with exit code 1 for its
supervisor; a clean stop logs nothing of the kind. Real actors (actors/runtime.Actor) with real Zenoh
sessions on 127.0.0.1, in this process."""

import json

import pytest
import zenoh

from actors.runtime import Actor, free_local_port, router_config
from core.config import load_config
from core.messages import Header, LeaderJoints
from tools.cli.rig_configs import derive_config

NS = "test/threads"


@pytest.fixture
def rig(tmp_path):
    port = free_local_port()
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    cfg = derive_config("sim-teleop", tmp_path / "rig.toml", namespace=NS, port=port, clock="lockstep", out_dir=tmp_path)
    yield load_config(cfg)
    router.close()


class WritesForever(Actor):
    """Publishes leader joints through a bounded writer until stopped; `bad` queues one that cannot be encoded."""

    def __init__(self, *args, bad: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.bad = bad

    def run(self) -> int:
        writer = self.writer(self.keys.leader_joints, capacity=8)
        k = 0
        while not self.stopping.wait(0.01):
            msg = LeaderJoints(q=[0.0] * 6, header=Header(seq=k, tick=k))
            writer.put(object() if self.bad and k == 5 else msg)  # an object() is no message: encode raises
            k += 1
            if k > 300:
                self.stopping.set()
        return 0


class StatusFails(WritesForever):
    def input_counts(self) -> dict:
        if not self._closing:
            raise RuntimeError("counts are broken")
        return {}


def log_lines(err: str) -> list[dict]:
    return [json.loads(line) for line in err.splitlines() if line.startswith("{")]


def test_a_writer_that_cannot_encode_ends_the_actor_with_a_traceback(rig, capfd):
    code = WritesForever("probe", rig, bad=True).main()
    events = log_lines(capfd.readouterr().err)
    died = [e for e in events if e["event"] == "thread_died"]
    assert code == 1
    assert len(died) == 1 and died[0]["thread"] == f"writer:{NS}/leader/joints"
    assert "Traceback" in died[0]["traceback"] and "encode" in died[0]["traceback"]
    crashed = [e for e in events if e["event"] == "crashed"]
    assert crashed and crashed[0]["error"].startswith(f"thread writer:{NS}/leader/joints died:")
    stopped = next(e for e in events if e["event"] == "stopped")
    assert stopped["thread_deaths"] == {f"writer:{NS}/leader/joints": 1}
    sent, dropped = stopped["outputs"][f"{NS}/leader/joints"]
    assert sent == 5  # what went before the bad one; the actor stopped soon after it


def test_a_status_publisher_that_fails_ends_the_actor(rig, capfd, monkeypatch):
    monkeypatch.setattr("actors.runtime.STATUS_PERIOD_S", 0.05)
    code = StatusFails("probe", rig).main()
    events = log_lines(capfd.readouterr().err)
    died = [e for e in events if e["event"] == "thread_died"]
    assert code == 1
    assert [e["thread"] for e in died] == ["status"] and "counts are broken" in died[0]["error"]
    assert "Traceback" in died[0]["traceback"]


def test_a_clean_stop_reports_no_thread_death(rig, capfd):
    code = WritesForever("probe", rig).main()
    events = log_lines(capfd.readouterr().err)
    assert code == 0
    assert not [e for e in events if e["event"] in ("thread_died", "crashed")]
    stopped = next(e for e in events if e["event"] == "stopped")
    assert "thread_deaths" not in stopped and stopped["outputs"][f"{NS}/leader/joints"] == [301, 0]
