"""The method bench's arms (`hasten bench methods --arms`): light, so that `hasten --help` reads them
without loading the simulator (tools/studies/methods.py runs them)."""

from __future__ import annotations

from dataclasses import dataclass

from core.refine.settings import METHODS


@dataclass(frozen=True)
class Arm:
    """A row group of the bench: the bound, the methods it runs, changes to LIRLC's LeadConfig."""

    bound: str
    methods: tuple[str, ...]
    lead: tuple[tuple[str, object], ...] = ()
    label: str = ""


ARMS = {
    "task": Arm("task", METHODS, label="task bound"),
    "sphere": Arm("sphere", ("i2rlc", "lirlc"), label="sphere 30 mm"),
    # the paper's own protocol: gain 0.4, 3 playbacks per stage (RefinementConfig's defaults), no bound
    "paper": Arm("none", ("i2rlc",), label="the paper's protocol (gain 0.4, I = 3, unbounded)"),
    "adaptive": Arm("task", ("lirlc",), (("adaptive", True),), label="task bound, adaptive schedule"),
    "adaptive-sphere": Arm("sphere", ("lirlc",), (("adaptive", True),), label="sphere 30 mm, adaptive schedule"),
    # the peg's task bound without its guided part (sideways in the hole as free space or contact)
    "unguided": Arm("task-unguided", ("i2rlc", "lirlc"), label="task bound, not guided in the hole"),
    "unguided-adaptive": Arm(
        "task-unguided", ("lirlc",), (("adaptive", True),), label="task bound, not guided in the hole, adaptive schedule"
    ),
    # LIRLC's update learning the error at every frequency, as it did before its 5 Hz low-pass
    "unfiltered": Arm("task", ("lirlc",), (("learn_below_hz", None),), label="task bound, learning every frequency"),
}
DEFAULT_ARMS = ("task", "sphere", "paper", "adaptive", "unfiltered")
PEG_ARMS = ("task", "sphere", "adaptive", "adaptive-sphere", "unfiltered")  # the peg: either bound, fixed and adaptive
