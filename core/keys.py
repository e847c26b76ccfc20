"""Every Zenoh key expression of a rig, in one place.

Layout: `<namespace>/<actor>/<stream>`. Liveliness tokens and RPC live under verbatim `@` chunks
(`<namespace>/@alive/<actor>`, `<namespace>/<actor>/@rpc/<verb>`), which `*` and `**` never match,
so the recorder's `<namespace>/**` subscription sees data only.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")


def validate_namespace(namespace: str) -> str:
    """A namespace is one or more plain chunks (`hasten/rig1`); no wildcards, no `@`, no empty chunk."""
    chunks = namespace.split("/")
    if not namespace or any(not _CHUNK.match(c) for c in chunks):
        raise ValueError(
            f"namespace {namespace!r} must be '/'-separated chunks of letters, digits, '_', '-', '.' (e.g. 'hasten/rig1')"
        )
    return namespace


@dataclass(frozen=True)
class RigKeys:
    namespace: str

    def __post_init__(self) -> None:
        validate_namespace(self.namespace)

    # data streams
    @property
    def leader_joints(self) -> str:
        return f"{self.namespace}/leader/joints"

    @property
    def leader_feedback(self) -> str:
        return f"{self.namespace}/leader/feedback"

    @property
    def follower_state(self) -> str:
        return f"{self.namespace}/follower/state"

    @property
    def follower_cmd_pose(self) -> str:
        return f"{self.namespace}/follower/cmd/pose"

    def follower_camera(self, name: str = "front") -> str:
        return f"{self.namespace}/follower/camera/{name}"

    @property
    def episodes(self) -> str:
        return f"{self.namespace}/episodes"

    def status(self, actor: str) -> str:
        """An actor's input accounting (actor_status), about once a second."""
        return f"{self.namespace}/{actor}/status"

    @lru_cache(maxsize=256)  # noqa: B019 - a rig has a handful of keys; RigKeys is frozen and lives as long
    def message_type(self, key: str) -> str | None:
        """The message type a data key of this rig carries; None for a key that is not one."""
        fixed = {
            self.leader_joints: "leader_joints",
            self.leader_feedback: "leader_feedback",
            self.follower_state: "follower_state",
            self.follower_cmd_pose: "pose_command",
            self.episodes: "episode",
        }
        if key in fixed:
            return fixed[key]
        prefix = self.namespace + "/"
        if not key.startswith(prefix):
            return None
        chunks = key[len(prefix) :].split("/")
        if len(chunks) == 3 and chunks[:2] == ["follower", "camera"] and _CHUNK.match(chunks[2]):
            return "camera_frame"
        if len(chunks) == 2 and chunks[1] == "status" and _CHUNK.match(chunks[0]):
            return "actor_status"
        return None

    @property
    def all_data(self) -> str:
        """What the recorder subscribes to: every data key, none of the `@` ones."""
        return f"{self.namespace}/**"

    # liveliness and RPC (verbatim chunks)
    def alive(self, actor: str) -> str:
        return f"{self.namespace}/@alive/{actor}"

    @property
    def alive_all(self) -> str:
        return f"{self.namespace}/@alive/*"

    def rpc(self, actor: str, verb: str) -> str:
        return f"{self.namespace}/{actor}/@rpc/{verb}"
