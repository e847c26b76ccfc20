"""Data on faults (docs/robustness.md): `hasten recover` finishes a cut MCAP, and a recorder whose disk fills
stops writing, says so once, keeps what it wrote readable and counts every message it loses."""

import argparse
import json
import os
import resource
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import pytest
import zenoh
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from actors.runtime import REFUSED_EXIT, free_local_port, router_config, zenoh_config
from core.config import ZenohConfig
from core.io.mcap import read_recording
from core.io.mcap_recover import MAGIC, NotRecoverable, default_output, recover
from core.keys import RigKeys
from core.messages import ActorStatus, CameraFrame, Episode, Header, LeaderJoints, decode, encode
from core.recording import REJECTED_TOPIC
from tools.adversarial.chaos import log_events, wait_for_event
from tools.cli.recover import add_parser
from tools.cli.rig_configs import derive_config

pytestmark = pytest.mark.wallclock  # realtime rigs / emulators / namespaces: see conftest.py

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, MUJOCO_GL="egl")


# --- hasten recover --------------------------------------------------------------------------------


def write_recording(path: Path, n: int = 400, finish: bool = False) -> None:
    """A recorder-like file (zstd chunks, the recorder's index types), flushed every 50 messages,
    with a schema, metadata and an attachment; `finish=False`: the writer dies after a flush."""
    stream = open(path, "wb")  # noqa: SIM115
    w = Writer(
        stream,
        chunk_size=1024 * 1024,  # one chunk per flush: 50 joints
        compression=CompressionType.ZSTD,
        index_types=IndexType.CHUNK | IndexType.MESSAGE | IndexType.METADATA,
    )
    w.start(profile="", library="test-recorder")
    w.add_metadata("session", {"id": "s1", "launch": "L1", "part": "0"})
    schema = w.register_schema(name="hasten.Note", encoding="jsonschema", data=b'{"type": "object"}')
    notes = w.register_channel(topic="r/notes", message_encoding="json", schema_id=schema)
    joints = w.register_channel(topic="r/leader/joints", message_encoding="msgpack", schema_id=0, metadata={"k": "v"})
    eps = w.register_channel(topic="r/episodes", message_encoding="msgpack", schema_id=0)
    start = Episode(event="start", episode=0, kind="demo", task="peg-in-hole", header=Header(t_ns=0))
    w.add_message(eps, log_time=5, publish_time=0, data=encode(start))
    for k in range(n):
        t = k * 20_000_000
        q = [0.001 * k * (j + 1) for j in range(6)]
        w.add_message(
            joints,
            log_time=t + 7,
            publish_time=t,
            sequence=k,
            data=encode(LeaderJoints(q=q, header=Header(seq=k, t_ns=t, tick=k))),
        )
        if k % 50 == 49:
            w.flush()
        if k == 200:
            w.add_metadata("episode-0", {"kind": "demo", "end_ns": str(t)})
            w.add_attachment(create_time=1, log_time=t, name="calib.json", media_type="application/json", data=b'{"a": 1}')
            w.add_message(notes, log_time=t + 9, publish_time=t, sequence=1, data=b'{"note": "halfway"}')
    end = Episode(event="end", episode=0, kind="demo", task="peg-in-hole", header=Header(t_ns=n * 20_000_000))
    w.add_message(eps, log_time=n * 20_000_000, publish_time=n * 20_000_000, data=encode(end))
    if finish:
        w.finish()
    else:
        w.flush()  # then the process dies: no DataEnd, summary or footer
    stream.close()


def records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of each top-level record, parsed independently of mcap's readers."""
    out, pos = [], len(MAGIC)
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        end = pos + 9 + length
        if end > len(data):
            break
        out.append((opcode, pos, end))
        pos = end
        if opcode == Opcode.FOOTER:
            break
    return out


def messages_of(path: Path) -> list[tuple]:
    rec = read_recording(path, keep_messages=True)
    return sorted(
        (rec.channels[cid].topic, m.log_time, m.publish_time, m.sequence, m.data) for cid, ms in rec.messages.items() for m in ms
    )


def check_output(out: Path) -> None:
    """A finished, indexed MCAP: the seeking reader's summary and the streaming reader both read it."""
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    stored = sum(len(m) for m in (read_recording(out, keep_messages=True).messages or {}).values())
    assert summary is not None and summary.statistics.message_count == stored
    assert bool(summary.chunk_indexes) == (stored > 0)
    assert read_recording(out).truncated is False


def test_a_killed_recording_is_recovered_whole_and_indexed(tmp_path):
    src = tmp_path / "killed.mcap"
    write_recording(src, finish=False)
    with open(src, "rb") as f, pytest.raises(Exception):  # noqa: B017 - what recover is for: the seeking reader refuses it
        make_reader(f).get_summary()
    out = default_output(src)
    assert out.name == "killed.recovered.mcap"
    report = recover(src, out)
    assert report.exit_code == 0 and report.status == "recovered" and not report.truncated_mid_record
    assert report.dropped_bytes == 0 and not report.footer
    assert report.messages_per_topic == {"r/notes": 1, "r/leader/joints": 400, "r/episodes": 2}
    assert (report.schemas, report.channels, report.metadata, report.attachments) == (1, 3, 2, 1)
    check_output(out)
    assert messages_of(out) == messages_of(src)  # same times, sequences and bytes
    rec = read_recording(out)
    assert rec.metadata["session"] == {"id": "s1", "launch": "L1", "part": "0"}
    assert rec.metadata["episode-0"]["end_ns"] == str(200 * 20_000_000)
    assert [e["end_ns"] for e in rec.episodes] == [400 * 20_000_000]
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.schemas[1].name == "hasten.Note"
        assert {c.topic: dict(c.metadata) for c in summary.channels.values()}["r/leader/joints"] == {"k": "v"}
        assert [(a.name, a.data) for a in reader.iter_attachments()] == [("calib.json", b'{"a": 1}')]
    assert json.loads(json.dumps(report.to_dict()))["messages"] == 403


def test_every_cut_point_gives_back_the_complete_records_before_it(tmp_path):
    full = tmp_path / "killed.mcap"
    write_recording(full, finish=False)
    data = full.read_bytes()
    recs = records(data)
    assert recs[-1][2] == len(data)  # a writer killed after a flush ends on a record boundary
    header_end = recs[0][2]
    boundaries = {end for _, _, end in recs}
    cuts = sorted({end for _, _, end in recs} | {(s + e) // 2 for _, s, e in recs} | {s + 1 for _, s, _ in recs})
    previous = -1
    for cut in cuts:
        src, out = tmp_path / "cut.mcap", tmp_path / "cut.recovered.mcap"
        src.write_bytes(data[:cut])
        out.unlink(missing_ok=True)
        if cut < header_end:
            with pytest.raises(NotRecoverable, match=str(src)):
                recover(src, out)
            assert not out.exists()
            continue
        report = recover(src, out)
        on_boundary = cut in boundaries
        assert report.truncated_mid_record is not on_boundary, cut
        assert report.exit_code == (0 if on_boundary else 3), cut
        last_end = max(e for e in boundaries if e <= cut)
        assert report.recovered_bytes == last_end and report.dropped_bytes == cut - last_end
        check_output(out)
        recovered = messages_of(out)
        assert recovered == messages_of(src), cut  # exactly what is complete before the cut
        assert len(recovered) >= previous
        previous = len(recovered)
    assert previous == 403
    assert src.read_bytes() == data[: cuts[-1]]  # the input is only read


def test_a_cut_inside_a_chunk_is_lossy_with_exit_3(tmp_path, capsys):
    full = tmp_path / "killed.mcap"
    write_recording(full, finish=False)
    data = full.read_bytes()
    chunk = [r for r in records(data) if r[0] == Opcode.CHUNK][3]
    src = tmp_path / "cut.mcap"
    src.write_bytes(data[: chunk[1] + 40])  # 40 bytes into the fourth chunk
    code = run_cli(str(src), "--json")
    report = json.loads(capsys.readouterr().out)
    assert code == 3 and report["exit_code"] == 3 and report["status"] == "lossy"
    assert report["truncated_mid_record"] is True and report["dropped_bytes"] == 40
    assert report["recovered_bytes"] == chunk[1]
    out = tmp_path / "cut.recovered.mcap"
    assert report["output"] == str(out)
    assert report["messages_per_topic"]["r/leader/joints"] == 150  # three chunks of 50 joints
    check_output(out)
    assert messages_of(out) == messages_of(src)


def test_a_cut_in_the_summary_and_a_complete_file_lose_nothing(tmp_path):
    src = tmp_path / "ok.mcap"
    write_recording(src, finish=True)
    data = src.read_bytes()
    report = recover(src, tmp_path / "copy.mcap")
    assert (report.exit_code, report.status, report.footer, report.dropped_bytes) == (0, "complete", True, 0)
    assert messages_of(tmp_path / "copy.mcap") == messages_of(src)
    data_end = next(e for op, _, e in records(data) if op == Opcode.DATA_END)
    for cut in (data_end + 30, len(data) - 3):  # inside the summary; inside the closing magic
        (tmp_path / "cut.mcap").write_bytes(data[:cut])
        report = recover(tmp_path / "cut.mcap", tmp_path / "cut.out.mcap", overwrite=True)
        assert report.exit_code == 0 and report.cut_in_summary and report.truncated_mid_record
        assert report.messages == 403
        check_output(tmp_path / "cut.out.mcap")


def test_a_corrupt_chunk_is_skipped_and_counted(tmp_path):
    src = tmp_path / "bad.mcap"
    write_recording(src, finish=False)
    data = bytearray(src.read_bytes())
    _, start, end = [r for r in records(bytes(data)) if r[0] == Opcode.CHUNK][2]
    data[end - 5] ^= 0xFF  # in the compressed data of the third chunk
    src.write_bytes(bytes(data))
    report = recover(src, tmp_path / "out.mcap")
    assert report.exit_code == 3 and report.corrupt_chunks == 1 and not report.truncated_mid_record
    assert report.messages_per_topic["r/leader/joints"] == 350  # the 50 of that chunk, no others
    check_output(tmp_path / "out.mcap")


def run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="hasten")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["recover", *argv])
    return args.func(args)


def test_the_command_refuses_what_is_not_mcap_and_never_overwrites(tmp_path, capsys):
    text = tmp_path / "notes.mcap"
    text.write_text("these are not the bytes you are looking for\n" * 10)
    assert run_cli(str(text)) == 1
    err = capsys.readouterr().err
    assert "not an MCAP file" in err and str(text) in err
    assert not default_output(text).exists()
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert run_cli(str(empty), "--json") == 1
    assert json.loads(capsys.readouterr().out)["exit_code"] == 1
    src = tmp_path / "killed.mcap"
    write_recording(src, finish=False)
    (tmp_path / "header-cut.mcap").write_bytes(src.read_bytes()[:20])
    assert run_cli(str(tmp_path / "header-cut.mcap")) == 1
    assert "cut before the end of its MCAP header" in capsys.readouterr().err
    assert run_cli(str(tmp_path / "nope.mcap")) == 2
    assert "no such file" in capsys.readouterr().err
    before = src.read_bytes()
    assert run_cli(str(src), "-o", str(src), "--force") == 2  # never the input, even forced
    assert "is the input" in capsys.readouterr().err and src.read_bytes() == before
    out = tmp_path / "out.mcap"
    out.write_bytes(b"keep me")
    assert run_cli(str(src), "-o", str(out)) == 2
    assert "already exists" in capsys.readouterr().err and out.read_bytes() == b"keep me"
    assert run_cli(str(src), "-o", str(out), "--force") == 0
    assert "nothing lost" in capsys.readouterr().out
    check_output(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(  # no temporary file left behind
        ["notes.mcap", "empty.mcap", "killed.mcap", "header-cut.mcap", "out.mcap"]
    )


# --- a recorder whose disk fills -------------------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path):
    """A 512 KiB tmpfs (tests run as root here); skipped where it cannot be mounted."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    try:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mnt)], capture_output=True, text=True)
    except OSError as exc:
        pytest.skip(f"cannot run mount ({exc}): the disk-full test needs a small tmpfs")
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a 512 KiB tmpfs (needs root): {mounted.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def recorder_config(tmp_path: Path, ns: str, port: int, mcap: Path) -> Path:
    """sim-refine's recorder alone, writing `mcap`."""
    return derive_config(
        "sim-refine",
        tmp_path / "rig.toml",
        namespace=ns,
        port=port,
        clock="realtime",
        out_dir=tmp_path / "runs",
        actors=["recorder"],
        changes={"rig.task": "peg-in-hole", "actors.recorder.path": str(mcap)},
    )


def start_recorder(cfg: Path, log: Path, max_file_bytes: int | None = None) -> subprocess.Popen:
    def limit() -> None:  # RLIMIT_FSIZE: a write beyond it fails with EFBIG (Python ignores SIGXFSZ)
        resource.setrlimit(resource.RLIMIT_FSIZE, (max_file_bytes, max_file_bytes))

    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "actor", "recorder", "--config", str(cfg), "--session", "s1"],
        cwd=ROOT,
        env=ENV,
        stderr=open(log, "w"),  # noqa: SIM115 - the child owns it
        preexec_fn=limit if max_file_bytes else None,
    )


class Client:
    def __init__(self, port: int, ns: str) -> None:
        self.keys = RigKeys(ns)
        self.session = zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))
        self.status: dict = {}

        def on_status(sample: zenoh.Sample) -> None:
            try:
                msg = decode(sample.payload.to_bytes())
            except ValueError:
                return
            if isinstance(msg, ActorStatus):
                self.status = msg.inputs

        self.session.declare_subscriber(self.keys.status("recorder"), on_status)

    def publisher(self, key: str):
        return self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)

    def sync(self, episode: int, first: int, end: int) -> tuple[bool, dict]:
        payload = msgpack.packb({"episode": episode, "first_tick": first, "end_tick": end})
        replies = list(self.session.get(self.keys.rpc("recorder", "sync"), payload=payload, timeout=15.0))
        assert replies, "no reply from the recorder's sync"
        r = replies[0]
        return r.ok is not None, msgpack.unpackb((r.ok or r.err).payload.to_bytes())

    def wait_received(self, key: str, n: int, timeout: float = 60.0) -> None:
        """Until the recorder's status says it has received `n` messages on `key`."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.status.get(key, [0])[0] >= n:
                return
            time.sleep(0.05)
        raise AssertionError(f"the recorder received {self.status.get(key)} of {n} on {key}")


def frame(k: int) -> bytes:
    rgb = os.urandom(32 * 32 * 3)  # incompressible: 3 KiB of the disk per frame
    return encode(CameraFrame(width=32, height=32, rgb=rgb, header=Header(seq=k, t_ns=time.time_ns(), tick=k)))


def test_a_full_disk_stops_the_recording_not_the_recorder(tmp_path, small_disk):
    fill_the_disk(tmp_path, small_disk / "session.mcap", "No space left on device", "ENOSPC")


def test_a_file_size_limit_is_handled_as_a_full_disk(tmp_path):
    """EFBIG (RLIMIT_FSIZE, or a file system's largest file): the same, and needs no mount."""
    fill_the_disk(tmp_path, tmp_path / "session.mcap", "File too large", "EFBIG", max_file_bytes=512 * 1024)


def fill_the_disk(tmp_path: Path, mcap: Path, error: str, errno_name: str, max_file_bytes: int | None = None) -> None:
    port, ns = free_local_port(), "test/full"
    cfg = recorder_config(tmp_path, ns, port, mcap)
    log = tmp_path / "recorder.log"
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    proc = start_recorder(cfg, log, max_file_bytes)
    c = None
    try:
        wait_for_event(log, lambda e: e.get("event") == "recording")
        c = Client(port, ns)
        keys = c.keys
        camera, episodes = c.publisher(keys.follower_camera()), c.publisher(keys.episodes)
        deadline = time.monotonic() + 30
        while not c.status:  # the recorder's status reaches the client: the two are connected
            assert time.monotonic() < deadline, "no status from the recorder"
            time.sleep(0.05)
        time.sleep(0.5)  # and the client's publications are routed to the recorder's subscriber
        episodes.put(encode(Episode(event="start", episode=1, kind="demo", task="peg-in-hole", header=Header(tick=0))))
        sent = [frame(k) for k in range(30)]
        for payload in sent:
            camera.put(payload)
        deadline = time.monotonic() + 30
        while True:  # episode 1 recorded (flushed and fsynced before the answer)
            ok, reply = c.sync(1, 0, 30)
            assert ok, reply
            if reply["counts"].get(keys.follower_camera(), 0) == 30:
                break
            assert time.monotonic() < deadline, reply
            time.sleep(0.1)
        # Episode 2 fills the disk.
        episodes.put(encode(Episode(event="start", episode=2, kind="demo", task="peg-in-hole", header=Header(tick=30))))
        k = 30
        while not [e for e in log_events(log) if e.get("event") == "disk_full"]:
            assert k < 2000, "the disk never filled"
            batch = [frame(j) for j in range(k, k + 20)]
            for payload in batch:
                camera.put(payload)
            sent += batch
            k += 20
            time.sleep(0.05)
        after = [frame(j) for j in range(k, k + 25)]  # once it is full: counted as dropped
        for payload in after:
            camera.put(payload)
        sent += after
        episodes.put(encode(Episode(event="end", episode=2, kind="demo", task="peg-in-hole", header=Header(tick=k + 25))))
        ok, reply = c.sync(2, 30, k + 25)
        assert not ok and "disk full" in reply["error"] and str(mcap) in reply["error"]
        assert error in reply["error"] and "episode 2 is not recorded" in reply["error"]
        c.wait_received(keys.follower_camera(), len(sent))
        c.wait_received(keys.episodes, 3)
        assert proc.poll() is None  # still running: draining and counting, not crash-looping
    finally:
        if c is not None:
            c.session.close()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=30)
        router.close()
    assert code == 1  # an incomplete recording
    events = log_events(log)
    full = [e for e in events if e.get("event") == "disk_full"]
    assert len(full) == 1  # one clear event, however many messages came after
    event = full[0]
    assert event["path"] == str(mcap) and event["error"] == error and event["errno"] == errno_name
    text = log.read_text()
    assert f"hasten: recorder: {mcap}: {error}: recording stopped" in text
    assert "hasten recover" in text
    inputs = next(e for e in reversed(events) if e.get("event") == "stopped")["inputs"]
    finished = next(e for e in events if e.get("event") == "finished")
    assert "disk full" in finished["stopped"]

    # What was written before stays readable, and is exactly what the counts call accepted.
    rec = read_recording(mcap, keep_messages=True)
    assert rec.truncated
    frames = [m.data for m in rec.topic(keys.follower_camera())]
    assert frames[:30] == sent[:30]  # episode 1, synced before the fill, is all there
    assert frames == sent[: len(frames)] and 30 < len(frames) < len(sent)
    on_disk = sum(s.messages for s in rec.channels.values() if s.topic != REJECTED_TOPIC)
    assert event["written"] == on_disk == finished["messages"]
    cam = inputs[keys.follower_camera()]
    assert cam[0] == len(sent) and cam[0] == cam[1] + cam[2] + cam[3]
    assert cam[1] == len(frames) and cam[2] == 0 and cam[3] >= len(after)
    ep = inputs[keys.episodes]  # the end of episode 2 came after the fill
    assert ep[0] == 3 and ep[1] == len(rec.topic(keys.episodes)) >= 1 and ep[3] >= 1
    for key, (received, accepted, rejected, dropped) in inputs.items():
        assert received == accepted + rejected + dropped, key
    sync = inputs[keys.rpc("recorder", "sync")]
    assert sync[2] == 1  # the one sync after the fill: an error reply

    # `hasten recover` finishes it: the same messages, indexed.
    out = tmp_path / "recovered.mcap"
    report = recover(mcap, out)
    assert report.exit_code in (0, 3) and report.messages_per_topic[keys.follower_camera()] == len(frames)
    check_output(out)
    assert messages_of(out) == messages_of(mcap)
    print(
        f"disk full: {len(sent)} frames sent, {len(frames)} on disk ({mcap.stat().st_size} bytes),"
        f" {cam[3]} dropped ({event['lost']} of them accepted before the fill); recover: {report.status},"
        f" {report.dropped_bytes} bytes dropped"
    )


def test_a_recorder_started_on_a_full_disk_refuses_and_leaves_no_file(tmp_path, small_disk):
    with open(small_disk / "filler", "wb", buffering=0) as f:  # the disk, full
        try:
            while f.write(b"\0" * 65536):
                pass
        except OSError:
            pass
    port, ns = free_local_port(), "test/fullstart"
    mcap = small_disk / "session.mcap"
    cfg = recorder_config(tmp_path, ns, port, mcap)
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    try:
        run = subprocess.run(
            [sys.executable, "-m", "tools.cli", "actor", "recorder", "--config", str(cfg), "--session", "s1"],
            cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    finally:
        router.close()
    assert run.returncode == REFUSED_EXIT  # the supervisor stops the rig instead of restarting it
    assert str(mcap) in run.stderr and "No space left on device" in run.stderr
    assert not mcap.exists()  # nothing a restart would take for another launch's recording
