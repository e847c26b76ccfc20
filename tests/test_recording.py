"""MCAP inspection, including a file whose writer was killed before it could finish."""

import json
import subprocess
import sys
from pathlib import Path

from mcap.writer import CompressionType, Writer

from core.messages import Episode, Header, LeaderJoints, encode
from tools.cli.inspect_mcap import inspect_report

ROOT = Path(__file__).resolve().parents[1]


def write_session(path: Path, n: int, finish: bool) -> None:
    stream = open(path, "wb")  # noqa: SIM115
    w = Writer(stream, chunk_size=4096, compression=CompressionType.ZSTD)
    w.start()
    joints = w.register_channel(topic="r/leader/joints", message_encoding="msgpack", schema_id=0)
    eps = w.register_channel(topic="r/episodes", message_encoding="msgpack", schema_id=0)
    start = Episode(event="start", episode=0, kind="demo", task="peg-in-hole", header=Header(t_ns=0))
    w.add_message(eps, log_time=0, publish_time=0, data=encode(start))
    for k in range(n):
        t = k * 20_000_000
        w.add_message(
            joints,
            log_time=t,
            publish_time=t,
            sequence=k,
            data=encode(LeaderJoints(q=[0.0] * 6, header=Header(seq=k, t_ns=t, tick=k))),
        )
        if k % 100 == 99:
            w.flush()  # what the recorder does every second
    end = Episode(event="end", episode=0, kind="demo", task="peg-in-hole", header=Header(t_ns=n * 20_000_000))
    w.add_message(eps, log_time=n * 20_000_000, publish_time=n * 20_000_000, data=encode(end))
    if finish:
        w.finish()
    else:
        w.flush()  # a last flush, then the process dies: no summary, no footer
    stream.close()


def test_inspect_reports_channels_rates_and_episodes(tmp_path):
    path = tmp_path / "ok.mcap"
    write_session(path, 500, finish=True)
    report = inspect_report(path)
    assert report["truncated"] is False
    joints = next(c for c in report["channels"] if c["topic"] == "r/leader/joints")
    assert joints["count"] == 500 and abs(joints["rate_hz"] - 50.0) < 0.01
    assert report["episodes"] == [
        {
            "episode": 0,
            "kind": "demo",
            "task": "peg-in-hole",
            "speed": 1,
            "method": "",
            "iteration": 0,
            "start_ns": 0,
            "end_ns": 10_000_000_000,
            "start_tick": 0,
            "end_tick": 0,
        }
    ]


def test_a_file_without_footer_gives_back_every_complete_message(tmp_path):
    path = tmp_path / "killed.mcap"
    write_session(path, 500, finish=False)
    report = inspect_report(path)
    assert report["truncated"] is True
    assert next(c for c in report["channels"] if c["topic"] == "r/leader/joints")["count"] == 500
    # Cut into the last chunk as well: what is complete before the cut is still there.
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: int(len(data) * 0.6)])
    cut = inspect_report(tmp_path / "cut.mcap")
    assert cut["truncated"] is True
    assert 200 <= next(c for c in cut["channels"] if c["topic"] == "r/leader/joints")["count"] < 500


def test_inspect_cli_json(tmp_path):
    path = tmp_path / "ok.mcap"
    write_session(path, 50, finish=True)
    out = subprocess.run(
        [sys.executable, "-m", "tools.cli", "inspect", str(path), "--json"], cwd=ROOT, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert set(json.loads(out.stdout)) == {"channels", "episodes", "aborted", "truncated", "parts"}
    missing = subprocess.run(
        [sys.executable, "-m", "tools.cli", "inspect", str(tmp_path / "nope.mcap")], cwd=ROOT, capture_output=True, text=True
    )
    assert missing.returncode == 2 and "no such file" in missing.stderr
