"""One control tick: in-process playback and the follower actor in lockstep are the same plant.

The same reference with the same noise realisation, executed in-process (`SimFollower`, as
`hasten sim` / `hasten refine` / the benchmarks run it) and through the real follower actor over
Zenoh (a client that knows only the wire format: reset_scene, one pose command per tick, one
follower_steps block back), gives bit-identical measured trajectories and forces. The gate is in
both: a reference that leaves the workspace box is refused in-process too.
"""

import os
import subprocess
import sys
import time

import msgpack
import numpy as np
import pinocchio as pin
import pytest
import zenoh
from rig import ROOT

from actors.runtime import free_local_port, router_config, zenoh_config
from core.config import ZenohConfig
from core.follower import Execution, StepLog
from core.keys import RigKeys
from core.messages import FollowerSteps, Header, PoseCommand, decode, encode
from core.safety import SafetyLimits
from core.se3 import PoseTrajectory
from core.sim.demos import demo_reference
from core.sim.env import FtNoise, SimArm
from core.sim.plant import arm_for
from core.sim.playback import SimFollower
from core.sim.profile import IDEAL, RIG
from core.sim.scenes import build_scene
from tools.cli.rig_configs import derive_config

TASK = "flat-erase"
NS = "test/onetick"
FORCE_LIMIT_N = 15.0


def reference() -> PoseTrajectory:
    """The erasing demonstration at 6x: approach, contact with the board, wiping."""
    return demo_reference(build_scene(TASK)).downsample(6)


@pytest.fixture(scope="module")
def follower_actor(tmp_path_factory):
    d = tmp_path_factory.mktemp("onetick")
    port = free_local_port()
    # sim-refine's follower alone, on the default rig profile (servo model, 10 iterations, sensor bias
    # of session 0, Preston ink); its protective stop at 15 N (the demonstration presses 5 N at most)
    cfg = derive_config(
        "sim-refine",
        d / "rig.toml",
        namespace=NS,
        port=port,
        clock="lockstep",
        out_dir=d / "runs",
        actors=["follower"],
        changes={"rig.task": TASK, "actors.follower.safety.force_limit_n": FORCE_LIMIT_N},
    )
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "actor", "follower", "--config", str(cfg)],
        cwd=ROOT,
        env=dict(os.environ, MUJOCO_GL="egl"),
        stderr=subprocess.DEVNULL,
    )
    session = zenoh.open(zenoh_config(ZenohConfig(embedded_router=f"tcp/127.0.0.1:{port}")))
    keys = RigKeys(NS)
    deadline = time.monotonic() + 60
    while not list(session.liveliness().get(keys.alive("follower"), timeout=1.0)):
        assert time.monotonic() < deadline, "the follower did not come up"
        time.sleep(0.2)
    yield session, keys
    session.close()
    proc.terminate()
    proc.wait(timeout=30)
    router.close()


def play_through_actor(
    session: zenoh.Session, keys: RigKeys, ref: PoseTrajectory, first_tick: int, window: int = 1
) -> tuple[Execution, list[FollowerSteps], int]:
    """`ref` played as the wire doc says: a scene reset (asking for `window` ticks in flight), then
    commands sent up to the granted window ahead of the last block received, until a protective stop.
    Returns the execution, every block received (until 0.5 s after the last) and the window granted."""
    first = ref.pose(0)
    request = {"position": first.translation.tolist(), "rotvec": pin.log3(first.rotation).tolist()}
    request |= {"noise_run": ref.noise_run(), "tick": first_tick} | ({"window": window} if window > 1 else {})
    replies = list(session.get(keys.rpc("follower", "reset_scene"), payload=msgpack.packb(request), timeout=10.0))
    assert replies and replies[0].ok is not None, "reset_scene failed"
    granted = msgpack.unpackb(replies[0].ok.payload.to_bytes()).get("window", 1)
    blocks = session.declare_subscriber(keys.follower_state, zenoh.handlers.FifoChannel(1 << 12))
    cmd = session.declare_publisher(keys.follower_cmd_pose, congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.3)  # the routes of the new subscriber and publisher
    states, received, sent = [], [], 0
    for k in range(len(ref)):
        while sent < min(len(ref), k + granted):
            position, rotvec = ref.positions[sent].tolist(), pin.log3(ref.rotations[sent]).tolist()
            header = Header(seq=sent, t_ns=0, tick=first_tick + sent)
            cmd.put(encode(PoseCommand(position=position, rotvec=rotvec, header=header)))
            sent += 1
        tick = first_tick + k
        while True:
            msg = decode(blocks.recv().payload.to_bytes())
            if isinstance(msg, FollowerSteps):
                received.append(msg)
                if msg.header.tick == tick:
                    break
        assert len(msg.status) == 10 and msg.first_step == 10 * tick
        states.append(msg.state(-1))
        if states[-1].status == "protective_stop":
            break
    time.sleep(0.5)  # anything the follower still sends (it must not, after a stop)
    while (sample := blocks.try_recv()) is not None:
        received.append(decode(sample.payload.to_bytes()))
    blocks.undeclare()
    cmd.undeclare()
    return Execution.from_tick_states(states, ref.rate_hz), received, granted


def test_in_process_and_through_the_actors_are_bit_identical(follower_actor):
    session, keys = follower_actor
    ref = reference()
    through, _, _ = play_through_actor(session, keys, ref, first_tick=1000)
    # A fresh in-process follower on the same profile, with the profile's sensor noise (1 N, 0.05 Nm), as the actor has it.
    local = SimFollower(arm_for(TASK, (0.0, 0.0), RIG, FtNoise(1.0, 0.05))).execute(ref)
    assert len(through.measured) == len(local.measured) == len(ref)
    assert np.array_equal(through.measured.positions, local.measured.positions)
    assert np.array_equal(through.measured.rotations, local.measured.rotations)
    assert np.array_equal(through.forces, local.forces)
    assert np.abs(local.forces[:, 2]).max() > 2.0  # it did press on the board (the noise mattered)
    # Another noise realisation moves the result: the equality above is not vacuous.
    other = PoseTrajectory(ref.positions + 1e-9, ref.rotations, ref.rate_hz)
    assert not np.array_equal(SimFollower(arm_for(TASK, (0.0, 0.0), RIG, FtNoise(1.0, 0.05))).execute(other).forces, local.forces)


def test_a_reference_outside_the_workspace_box_is_refused_in_process():
    limits = SafetyLimits()
    top = limits.workspace_max[2]
    scene = build_scene("peg-in-hole")
    rot = demo_reference(scene).rotations[0]
    # In free air 2 cm under the box's ceiling; then 1 s of references 1 cm above it (a 3 cm step,
    # within the jump limit: only the box refuses it), then back.
    z = np.r_[np.full(50, top - 0.02), np.full(50, top + 0.01), np.full(50, top - 0.02)]
    positions = np.c_[np.full_like(z, scene.center[0]), np.full_like(z, scene.center[1]), z]
    ref = PoseTrajectory(positions, np.repeat(rot[None], len(z), 0))
    fol = SimFollower(SimArm(scene, IDEAL), limits=limits)
    ex = fol.execute(ref)
    assert not ex.protective_stop
    # The arm held 2 cm under the ceiling: it never went towards the refused references.
    assert ex.measured.positions[:, 2].max() < top - 0.015
    assert fol.controller.offer(positions[60], rot, 0.0).startswith("position")  # the gate's reason
    with pytest.raises(ValueError, match="outside the workspace box"):
        fol.start_at(PoseTrajectory(positions[50:100], ref.rotations[50:100], ref.rate_hz))


def test_a_lockstep_block_holds_each_step_s_state_to_the_bit():
    """The follower's block of a tick (StepLog: cheap captures, converted once per tick) equals
    `state()` asked after each step, every field of every step, through contact."""
    ref = reference()
    follower = SimFollower(arm_for(TASK, (0.0, 0.0), RIG, FtNoise(1.0, 0.05)))
    c = follower.controller
    follower.start_at(ref)
    log, asked = StepLog(c), []

    def on_step() -> None:
        log.capture()
        asked.append(c.state())

    pressed = 0.0
    for k in range(len(ref)):
        log.clear()
        asked.clear()
        c.run_tick(k, ref.positions[k], ref.rotations[k], on_step=on_step)
        cols = log.columns()
        assert cols["first_step"] == asked[0].step
        for name in ("q", "position", "rotvec", "wrench", "ref_position", "ref_rotvec"):
            assert np.array_equal(np.array(cols[name]), np.array([getattr(s, name) for s in asked])), (k, name)
        assert cols["status"] == [s.status for s in asked]
        pressed = max(pressed, abs(asked[-1].wrench[2]))
    assert pressed > 2.0  # through contact with the board: the wrench's conversion was exercised


def pressing(ref: PoseTrajectory, depth_m: float) -> PoseTrajectory:
    """`ref` pushed ever deeper into the board, to `depth_m` below it at the end: 22 N at 8 cm."""
    positions = ref.positions.copy()
    positions[:, 2] -= np.linspace(0.0, depth_m, len(ref))
    return PoseTrajectory(positions, ref.rotations, ref.rate_hz)


def test_a_window_of_ticks_in_flight_gives_the_results_of_one_at_a_time(follower_actor):
    """Credit: the follower grants its lockstep_window to a producer that asks; with 8 commands in
    flight the blocks are those of tick by tick, bit for bit; a protective stop ends both at the same
    tick, the commands in flight behind it refused (counted in `rejected`) and never executed."""
    session, keys = follower_actor
    ref = reference()
    one, _, granted_one = play_through_actor(session, keys, ref, first_tick=5000)
    eight, _, granted = play_through_actor(session, keys, ref, first_tick=6000, window=8)
    assert (granted_one, granted) == (1, 8)  # FollowerParams.lockstep_window's default
    assert np.array_equal(one.measured.positions, eight.measured.positions)
    assert np.array_equal(one.forces, eight.forces)

    deep = pressing(ref, 0.08)  # over FORCE_LIMIT_N halfway
    stops = {}
    for window, first_tick in ((1, 7000), (8, 8000)):
        ex, blocks, _ = play_through_actor(session, keys, deep, first_tick, window)
        assert ex.protective_stop
        stops[window] = (ex, blocks)
        replies = list(session.get(keys.rpc("follower", "reset"), timeout=10.0))  # clear it for the next run
        assert replies and replies[0].ok is not None
    (ex1, blocks1), (ex8, blocks8) = stops[1], stops[8]
    assert ex1.stop_index == ex8.stop_index < len(deep) - 8  # the stop came with commands still to send
    assert np.array_equal(ex1.measured.positions, ex8.measured.positions)
    # After the stop's block nothing more was stepped: the 7 commands in flight were refused.
    assert blocks1[-1].header.tick == 7000 + ex1.stop_index
    assert blocks8[-1].header.tick == 8000 + ex8.stop_index and blocks8[-1].status[-1] == "protective_stop"
    # Window 1 sent nothing behind its stop; the next run's first block counts window 8's refusals.
    _, blocks_next, _ = play_through_actor(session, keys, ref.downsample(10), first_tick=9000)
    assert blocks_next[0].rejected - blocks8[-1].rejected == 7
