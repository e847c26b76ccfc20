"""Unit tests of what keeps data intact and input safe: the inbox's accounting, the leader's feedback
guard, the run journal, and recordings in several parts."""

import msgpack
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from actors.journal import RunJournal
from core.inbox import Inbox
from core.io.mcap import next_part_path, part_paths, read_recording, session_metadata
from core.messages import Episode, FollowerState, Header, PoseCommand, encode
from core.safety import FeedbackGuard, FeedbackLimits
from tools.adversarial.fuzz import FAR_TICK, Fuzzer


def pose(tick: int) -> bytes:
    return encode(PoseCommand(position=[-0.4, 0.0, 0.2], rotvec=[3.1, 0.0, 0.0], header=Header(seq=tick, tick=tick)))


# --- the inbox -------------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), capacity=st.integers(1, 8), good=st.lists(st.booleans(), max_size=60))
def test_every_message_is_accepted_rejected_dropped_or_pending(seed, capacity, good):
    fuzz = Fuzzer(seed)
    box = Inbox("ns/follower/cmd/pose", PoseCommand, capacity=capacity)
    for k, is_good in enumerate(good):
        if is_good:
            box.offer(pose(k))
        else:
            box.offer(fuzz.payload("pose_command")[1])
        if k % 5 == 4:  # the consumer takes some and rules on them
            for i, msg in enumerate(box.take_all()):
                # What reaches the consumer is valid; the fuzzer's valid ones have far-away ticks.
                assert msg.header.tick < 60 or msg.header.tick >= FAR_TICK
                box.accept() if i % 2 else box.reject("refused by the gate")
    c = box.counts
    assert c.received == len(good)
    assert c.received == c.accepted + c.rejected + c.dropped + box.pending
    assert box.pending <= capacity
    final = box.close()
    assert final.received == final.accepted + final.rejected + final.dropped


def test_a_full_queue_drops_the_oldest_and_counts_it():
    box = Inbox("k", PoseCommand, capacity=2)
    for k in range(5):
        box.offer(pose(k))
    assert [m.header.tick for m in box.take_all()] == [3, 4]
    assert box.counts.dropped == 3


def test_an_oversized_payload_is_refused_by_its_length_alone():
    reasons = []
    box = Inbox("k", PoseCommand, on_reject=lambda key, why: reasons.append(why))
    assert box.oversized(10_000_000)
    assert box.counts.rejected == 1 and "exceeds the limit" in reasons[0]
    box.offer(msgpack.packb({"pad": b"\0" * 5000}))
    assert box.counts.rejected == 2 and box.pending == 0


def test_a_message_of_another_type_is_refused_with_the_key():
    reasons = []
    box = Inbox("ns/follower/cmd/pose", PoseCommand, on_reject=lambda key, why: reasons.append(why))
    state = FollowerState(
        step=0, q=[0.0] * 6, position=[0.0] * 3, rotvec=[0.0] * 3, wrench=[0.0] * 6,
        ref_position=[0.0] * 3, ref_rotvec=[0.0] * 3, status="ok", rejected=0,
    )  # fmt: skip
    box.offer(encode(state))
    assert box.counts.rejected == 1 and "ns/follower/cmd/pose carries pose_command" in reasons[0]


def test_keep_skips_valid_messages_as_accepted():
    box = Inbox("k", PoseCommand, keep=lambda m: m.header.tick % 10 == 9)
    for k in range(30):
        box.offer(pose(k))
    assert box.pending == 3 and box.counts.accepted == 27


# --- the leader's feedback guard --------------------------------------------------------------------


def test_feedback_guard_refuses_implausible_wrenches_and_clips_torques():
    guard = FeedbackGuard(FeedbackLimits())
    assert guard.offer(np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.1]), 0.0) is None
    forged = np.array([1e4, 0.0, 0.0, 0.0, 0.0, 0.0])  # a forged follower_state of 10 kN
    assert "implausible" in guard.offer(forged, 0.01)
    assert np.allclose(guard.wrench(0.02), [0.0, 0.0, 5.0, 0.0, 0.0, 0.1])  # the last plausible one stays
    assert np.allclose(guard.wrench(0.5), 0.0)  # and goes once stale
    clipped = guard.clip(np.array([5.0, -5.0, 0.5, 2.0, -2.0, 0.1]))
    assert np.allclose(clipped, [1.0, -1.0, 0.5, 0.25, -0.25, 0.1])


# --- the run journal --------------------------------------------------------------------------------


def test_journal_continues_the_clock_within_a_launch_only(tmp_path):
    j = RunJournal(tmp_path / "j.json", "launch-a")
    first = j.begin(100, "ref-1")
    j.finish()
    second = j.begin(50, "ref-2")
    assert (first.first_tick, second.first_tick, second.episode) == (0, 100, 1)
    again = RunJournal(tmp_path / "j.json", "launch-a")  # the restarted producer
    assert again.resumed and again.open == second and again.next_tick == 150 and again.next_episode == 2
    other = RunJournal(tmp_path / "j.json", "launch-b")  # a new launch starts afresh
    assert not other.resumed and other.next_tick == 0 and other.open is None


# --- recordings in parts ----------------------------------------------------------------------------


def write_part(path, launch, episodes, states, finish=True):
    stream = open(path, "xb")  # noqa: SIM115
    w = Writer(stream)
    w.start()
    w.add_metadata("session", {"id": "s", "launch": launch})
    eps = w.register_channel(topic="r/episodes", message_encoding="msgpack", schema_id=0)
    st_ = w.register_channel(topic="r/follower/state", message_encoding="msgpack", schema_id=0)
    for t, payload in states:
        w.add_message(st_, log_time=t, publish_time=t, data=payload)
    for ev, ep, tick in episodes:
        msg = Episode(event=ev, episode=ep, kind="playback", task="peg-in-hole", header=Header(t_ns=tick * 20_000_000, tick=tick))
        w.add_message(eps, log_time=tick, publish_time=tick * 20_000_000, data=encode(msg))
    if finish:
        w.finish()
    else:
        w.flush()
    stream.close()


def test_parts_are_read_as_one_recording_with_aborted_episodes_set_aside(tmp_path):
    base = tmp_path / "session.mcap"
    assert next_part_path(base) == base
    # Part 0: episode 0 complete, episode 1 started when the recorder was killed (no footer).
    write_part(base, "L", [("start", 0, 0), ("end", 0, 10), ("start", 1, 10)], [(1, b"a"), (2, b"b")], finish=False)
    part1 = next_part_path(base)
    assert part1.name == "session.1.mcap"
    # Part 1: the producer aborted episode 1 and ran it again as episode 2.
    write_part(part1, "L", [("abort", 1, 10), ("start", 2, 20), ("end", 2, 30)], [(3, b"c")])
    assert part_paths(base) == [base, part1] and next_part_path(base).name == "session.2.mcap"
    assert session_metadata(part1)["launch"] == "L"
    rec = read_recording(base, keep_messages=True)
    assert [e["episode"] for e in rec.episodes] == [0, 2] and [e["episode"] for e in rec.aborted] == [1]
    assert all(e["end_ns"] is not None for e in rec.episodes)
    assert [m.data for m in rec.topic("r/follower/state")] == [b"a", b"b", b"c"]  # one channel over both parts
    assert [p["truncated"] for p in rec.parts] == [True, False] and rec.truncated is False


def test_an_abort_after_the_end_discards_the_episode_too(tmp_path):
    # The producer was killed after the episode ended but before it saved the result: it aborts it.
    write_part(tmp_path / "s.mcap", "L", [("start", 0, 0), ("end", 0, 10), ("abort", 0, 0)], [])
    rec = read_recording(tmp_path / "s.mcap")
    assert rec.episodes == [] and [e["episode"] for e in rec.aborted] == [0]
