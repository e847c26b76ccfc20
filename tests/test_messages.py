import math

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.keys import RigKeys, validate_namespace
from core.messages import (
    RPC_MAX_PAYLOAD_BYTES,
    ActorStatus,
    CameraFrame,
    Episode,
    FollowerState,
    Header,
    LeaderFeedback,
    LeaderJoints,
    MessageError,
    PoseCommand,
    decode,
    decode_empty_request,
    decode_reset_scene,
    decode_sync,
    encode,
    max_payload_bytes,
)
from tools.adversarial.fuzz import templates

EXAMPLES = [
    LeaderJoints(q=[0.1, -1.0, 1.2, -1.5, -1.57, 0.0], header=Header(seq=3, t_ns=40_000_000, tick=2)),
    LeaderFeedback(torque=[0.0] * 6, wrench=[0.0, 0.0, 4.5, 0.0, 0.0, 0.0]),
    PoseCommand(position=[-0.45, -0.13, 0.15], rotvec=[3.1, 0.0, 0.0]),
    FollowerState(
        step=19,
        q=[0.0] * 6,
        position=[-0.45, -0.13, 0.15],
        rotvec=[0.0, 3.1, 0.0],
        wrench=[0.0] * 6,
        ref_position=[-0.45, -0.13, 0.15],
        ref_rotvec=[0.0, 3.1, 0.0],
        status="ok",
        rejected=0,
    ),
    CameraFrame(width=2, height=1, rgb=bytes(6)),
    Episode(event="start", episode=0, kind="demo", task="flat-erase", speed=3, method="i2rlc", iteration=2),
]


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: m.TYPE)
def test_round_trip(msg):
    assert decode(encode(msg)) == msg


def raw_pose(**changes):
    body = {
        "v": 1,
        "type": "pose_command",
        "seq": 0,
        "t_ns": 0,
        "tick": 0,
        "position": [0.1, 0.2, 0.3],
        "rotvec": [0.0, 0.0, 0.0],
    }
    body.update(changes)
    return msgpack.packb(body)


@pytest.mark.parametrize(
    "payload, field",
    [
        (b"\xc1\xff garbage", "payload"),
        (msgpack.packb([1, 2, 3]), "payload"),
        (raw_pose(type="warp_drive"), "type"),
        (raw_pose(v=2), "v"),
        (raw_pose(position=[0.1, 0.2]), "position"),
        (raw_pose(position=[0.1, "x", 0.3]), "position[1]"),
        (raw_pose(position=[0.1, math.nan, 0.3]), "position[1]"),
        (raw_pose(rotvec=[0.0, math.inf, 0.0]), "rotvec[1]"),
        (raw_pose(position=[0.1, 0.2, 1e6]), "position[2]"),
        (raw_pose(seq=-1), "seq"),
        (raw_pose(tick=True), "tick"),
        (raw_pose(colour="blue"), "colour"),
        (msgpack.packb({"v": 1, "type": "pose_command", "seq": 0, "t_ns": 0, "tick": 0, "position": [0, 0, 0]}), "rotvec"),
    ],
)
def test_bad_messages_name_the_field(payload, field):
    with pytest.raises(MessageError) as err:
        decode(payload)
    assert err.value.field == field
    assert field in str(err.value)


def test_camera_frame_size_is_checked():
    body = msgpack.packb(
        {"v": 1, "type": "camera_frame", "seq": 0, "t_ns": 0, "tick": 0, "width": 4, "height": 4, "rgb": b"\0" * 10}
    )
    with pytest.raises(MessageError, match="rgb"):
        decode(body)


def test_keys_keep_liveliness_and_rpc_out_of_the_data_wildcard():
    import zenoh

    keys = RigKeys("hasten/rig1")
    everything = zenoh.KeyExpr(keys.all_data)
    assert everything.intersects(zenoh.KeyExpr(keys.follower_state))
    assert everything.intersects(zenoh.KeyExpr(keys.follower_camera("front")))
    assert not everything.intersects(zenoh.KeyExpr(keys.alive("follower")))
    assert not everything.intersects(zenoh.KeyExpr(keys.rpc("follower", "reset")))
    with pytest.raises(ValueError, match="namespace"):
        validate_namespace("hasten/**")


# --- hostile input: what an outsider on the network can send -------------------------------------


@pytest.mark.parametrize("version", [1.0, True, "1", 2, None])
def test_the_schema_version_is_exactly_the_integer_one(version):
    # 1.0 and true compare equal to 1 in Python; both passed the check once.
    with pytest.raises(MessageError) as err:
        decode(raw_pose(v=version))
    assert err.value.field == "v"


@pytest.mark.parametrize("t_ns", [1e30, 2**63, 2**64 - 1, -1, 1.5])
def test_header_times_beyond_int64_are_refused(t_ns):
    # t_ns = 1e30 once went unchecked into the MCAP writer and crashed the recorder.
    with pytest.raises(MessageError) as err:
        decode(raw_pose(t_ns=t_ns))
    assert err.value.field == "t_ns"


def test_free_text_is_bounded_and_printable():
    ep = msgpack.unpackb(encode(EXAMPLES[-1]))
    for task in ("x" * 65, "flat\x00erase", "\x1b[2J"):
        with pytest.raises(MessageError, match="task"):
            decode(msgpack.packb({**ep, "task": task}))


def test_the_header_cannot_be_smuggled_as_a_field():
    with pytest.raises(MessageError) as err:
        decode(raw_pose(header={"seq": 1}))
    assert err.value.field == "header"


def test_an_abort_and_a_status_round_trip():
    abort = Episode(event="abort", episode=4, kind="playback", task="peg-in-hole", header=Header(t_ns=5, tick=9))
    assert decode(encode(abort)) == abort
    status = ActorStatus(actor="follower", inputs={"ns/follower/cmd/pose": [10, 7, 2, 1]}, final=True)
    assert decode(encode(status)) == status
    bad = msgpack.unpackb(encode(status))
    with pytest.raises(MessageError, match="inputs"):
        decode(msgpack.packb({**bad, "inputs": {"k": [1, 2, 3]}}))


def test_size_limits_cover_every_legitimate_message():
    big = CameraFrame(width=4096, height=4096, rgb=bytes(4096 * 4096 * 3))
    assert len(encode(big)) <= max_payload_bytes("camera_frame")
    for msg in EXAMPLES:
        assert len(encode(msg)) <= max_payload_bytes(msg.TYPE)


def test_rpc_requests_are_decoded_strictly():
    decode_empty_request("reset", None)
    decode_empty_request("reset", b"")
    decode_empty_request("reset", msgpack.packb({}))
    for junk in (b"x", msgpack.packb({"force": True}), msgpack.packb([1])):
        with pytest.raises(MessageError):  # once, any payload at all was a reset
            decode_empty_request("reset", junk)
    req = decode_reset_scene(msgpack.packb({"position": [-0.4, 0.0, 0.2], "rotvec": [3.1, 0, 0], "noise_run": 3, "tick": 40}))
    assert req.tick == 40 and req.noise_run == 3
    assert req.session is None and req.session_time_s is None  # the current session, at its start
    body = {"position": [-0.4, 0.0, 0.2], "rotvec": [3.1, 0, 0], "session": 104, "session_time_s": 12.5}
    req = decode_reset_scene(msgpack.packb(body))
    assert req.session == 104 and req.session_time_s == 12.5
    for body, field in (
        ({"rotvec": [0, 0, 0]}, "position"),
        ({"position": [0, 0, math.nan], "rotvec": [0, 0, 0]}, "position[2]"),
        ({"position": [0, 0, 0], "rotvec": [0, 0, 0], "noise_run": 2**32}, "noise_run"),
        ({"position": [0, 0, 0], "rotvec": [0, 0, 0], "tick": -1}, "tick"),
        ({"position": [0, 0, 0], "rotvec": [0, 0, 0], "reset_stop": True}, "reset_stop"),
        ({"position": [0, 0, 0], "rotvec": [0, 0, 0], "session": -2}, "session"),
        ({"position": [0, 0, 0], "rotvec": [0, 0, 0], "session_time_s": math.inf}, "session_time_s"),
        ({"position": [0, 0, 0], "rotvec": [0, 0, 0], "session_time_s": "soon"}, "session_time_s"),
    ):
        with pytest.raises(MessageError) as err:
            decode_reset_scene(msgpack.packb(body))
        assert err.value.field == field
    assert decode_sync(msgpack.packb({"episode": 3})).episode == 3
    with pytest.raises(MessageError):
        decode_sync(b"\xc1" * (RPC_MAX_PAYLOAD_BYTES + 1))


# A few thousand random and mutated payloads: decode() either returns a message that is valid by
# every rule (finite, in range, re-encodes to itself) or raises MessageError, never anything else.

_valid_bodies = st.sampled_from(sorted(templates().items()))


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_decode_never_raises_anything_but_message_error(data):
    mtype, body = data.draw(_valid_bodies)
    body = dict(body)
    choice = data.draw(st.integers(0, 3))
    if choice == 0:
        payload = data.draw(st.binary(max_size=300))
    elif choice == 1:
        key = data.draw(st.sampled_from(sorted(body)))
        body[key] = data.draw(
            st.one_of(
                st.none(),
                st.booleans(),
                st.integers(min_value=-(2**63), max_value=2**64 - 1),  # what msgpack can carry
                st.floats(allow_nan=True, allow_infinity=True),
                st.text(max_size=80),
                st.binary(max_size=20),
                st.lists(st.floats(allow_nan=True), max_size=8),
                st.dictionaries(st.text(max_size=5), st.integers(-10, 10), max_size=3),
            )
        )
        payload = msgpack.packb(body, use_bin_type=True)
    elif choice == 2:
        payload = msgpack.packb(body, use_bin_type=True)
        cut = data.draw(st.integers(0, len(payload)))
        flip = data.draw(st.integers(0, 255))
        payload = payload[:cut] + bytes([flip]) + payload[cut + 1 :]
    else:
        extra = data.draw(st.text(min_size=1, max_size=8))
        body[extra] = data.draw(st.integers(min_value=-(2**63), max_value=2**63))
        payload = msgpack.packb(body, use_bin_type=True)
    try:
        msg = decode(payload)
    except MessageError:
        return
    assert decode(encode(msg)) == msg
    for value in vars(msg).values():
        if isinstance(value, list) and value and isinstance(value[0], float):
            assert all(math.isfinite(x) for x in value)
    assert 0 <= msg.header.t_ns <= 2**63 - 1 and 0 <= msg.header.tick <= 2**63 - 1


def test_episode_speed_may_be_fractional_but_not_anything():
    ep = Episode(event="start", episode=0, kind="playback", task="flat-erase", speed=2.5, method="lirlc", iteration=1)
    assert decode(encode(ep)).speed == 2.5
    assert decode(encode(Episode(event="start", episode=0, kind="playback", task="t", speed=3.0))).speed == 3
    for bad in (0.5, float("nan"), float("inf"), "2.5", True, 5000.0):
        body = msgpack.unpackb(encode(Episode(event="start", episode=0, kind="playback", task="t")))
        body["speed"] = bad
        with pytest.raises(MessageError, match="speed"):
            decode(msgpack.packb(body))


@pytest.mark.parametrize(
    "bad, error",
    [
        (math.nan, "non-finite value nan"),
        (math.inf, "non-finite value inf"),
        (True, "expected a number, got bool"),
        ("0.5", "expected a number, got str"),
        (None, "expected a number, got NoneType"),
        (1e9, "is outside"),
    ],
)
def test_a_block_with_one_bad_number_is_refused_naming_it(bad, error):
    """follower_steps rows take a fast path (C-level checks of the whole block); one bad number
    anywhere still fails it, and the element-wise check names the number."""
    body = templates()["follower_steps"]
    body["wrench"] = [[0.5] * 6 for _ in range(10)]
    body["wrench"][7][4] = bad
    with pytest.raises(MessageError, match=rf"wrench\[7\]\[4\].*{error}"):
        decode(msgpack.packb(body))
    body["wrench"][7][4] = 3  # an integer is a number: taken, as a float
    assert decode(msgpack.packb(body)).wrench[7] == [0.5, 0.5, 0.5, 0.5, 3.0, 0.5]
