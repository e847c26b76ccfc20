"""How a study runs its points: on this machine, a few at a time in processes, or as Ray tasks on a
cluster of any number of nodes (`--ray ADDRESS`, `--ray auto`). Both give the same files.

A study is a list of `Point`s, each a whole refinement (in-process, or a rig through the actors): a
key (its folder under the study's out folder), a function named by module path (`fn(args, workdir) ->
dict`, importable on every node: hasten installed at the same commit; each point checks its node's
code against the driver's, `code_fingerprint`) and the CPUs it takes. A point is done once
`<out>/<key>/result.json` exists, so a study that was stopped goes on where it was. A point that fails
(its function raised, its process or node died) is reported and run once more; a second failure is
kept in `<out>/<key>/error.txt` and the study goes on without it.

On Ray, a point writes its files into a scratch folder on its node and returns them packed with its
result; the driver (the head, or wherever the command runs) unpacks them into `<out>/<key>/`, so the
study's layout is the same on one machine as on ten, with or without a shared file system.
`result.json` is always written by the driver, from the function's returned value, beside `args.json`
(the point's settings: a folder holding another study's result is refused, not reused) and `run.json`
(its node, time and attempts).
"""

from __future__ import annotations

import hashlib
import importlib
import io
import json
import os
import platform
import shutil
import sys
import tarfile
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

RAY_INSTALL = "pip install -e '.[cluster]'"  # the optional extra that brings Ray (pyproject.toml)
ATTEMPTS = 2  # a failed point runs once more, then the study goes on without it
RIG_CPUS = 2.0  # a rig through the actors: follower, producer, recorder and their router (~2 cores busy)
IN_PROCESS_CPUS = 1.0
ROOT = Path(__file__).resolve().parents[2]
CODE_DIRS = ("core", "actors", "tools")


class StudyError(RuntimeError):
    """A study that cannot run as asked (no Ray, a point larger than any node, code differing by node)."""


@dataclass(frozen=True)
class Point:
    key: str  # its folder under the study's out folder
    fn: str  # "module:function", called as function(args, workdir) -> a JSON-able dict
    args: dict[str, Any]
    cpus: float = IN_PROCESS_CPUS


@dataclass
class Outcome:
    key: str
    result: dict | None = None  # None: failed twice (error), or not run
    error: str | None = None
    attempts: int = 0
    node: str = ""
    wall_s: float | None = None  # the point's function, on its node
    latency_s: float | None = None  # submit to result on the driver, the last attempt
    done_before: bool = False  # its result.json was there at the start
    code: str | None = None  # the code_fingerprint it ran with (None: not recorded, an older run.json)
    history: list[str] = field(default_factory=list)  # each failed attempt's one-line reason


_FINGERPRINT: str | None = None


def code_fingerprint() -> str:
    """A hash of hasten's Python sources here: a point run on a node with other code is refused."""
    global _FINGERPRINT
    if _FINGERPRINT is None:
        h = hashlib.sha256()
        for d in CODE_DIRS:
            for path in sorted((ROOT / d).rglob("*.py")):
                h.update(str(path.relative_to(ROOT)).encode())
                h.update(path.read_bytes())
        _FINGERPRINT = h.hexdigest()[:16]
    return _FINGERPRINT


def _function(name: str) -> Callable[[dict, Path], dict]:
    module, _, attr = name.partition(":")
    return getattr(importlib.import_module(module), attr)


def execute(fn: str, args: dict, workdir: str, fingerprint: str) -> tuple[dict, float, str]:
    """Run one point here (a pool process or a Ray worker): its result, wall time and node name."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # a point that renders does so offscreen, on any node
    if code_fingerprint() != fingerprint:
        raise StudyError(
            f"node {platform.node()} runs other hasten code (sources {code_fingerprint()}, the driver's {fingerprint}): "
            "install the same commit on every node"
        )
    Path(workdir).mkdir(parents=True, exist_ok=True)
    function = _function(fn)  # its imports are the engine's cost, not the point's
    t0 = time.perf_counter()
    result = function(args, Path(workdir))
    return json.loads(json.dumps(result)), time.perf_counter() - t0, platform.node()


def _execute_packed(fn: str, args: dict, fingerprint: str) -> tuple[dict, float, str, bytes]:
    """A Ray task: the point in a scratch folder of its node, its files returned as a tar archive."""
    import ray

    scratch = tempfile.mkdtemp(prefix="hasten-point-")
    try:
        result, wall_s, _ = execute(fn, args, scratch, fingerprint)
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tar:
            tar.add(scratch, arcname=".")
        node = ray.get_runtime_context().get_node_id()[:12]
        return result, wall_s, f"{platform.node()}/{node}", buf.getvalue()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)  # result.json appears whole or not at all: a killed driver leaves no half result


class _Bar:
    def __init__(self, label: str, total: int, stream: TextIO) -> None:
        self.label, self.total, self.stream = label, total, stream

    def draw(self, done: int, note: str) -> None:
        bar = "#" * int(30 * done / self.total) if self.total else ""
        end = "\n" if done == self.total else ""
        print(f"\r[{self.label}] {bar:<30} {done:>3}/{self.total}  {note[:70]:<70}", end=end, file=self.stream, flush=True)

    def say(self, text: str) -> None:
        print(f"\n[{self.label}] {text}", file=self.stream, flush=True)


class _LocalPool:
    """Points in processes of this machine, `parallel` at once."""

    def __init__(self, parallel: int) -> None:
        self.parallel = parallel
        self.pool = ProcessPoolExecutor(max_workers=parallel)
        self.description = f"{parallel} process(es) on this machine"

    def submit(self, point: Point, out: Path, fingerprint: str) -> Future:
        return self.pool.submit(execute, point.fn, point.args, str(out / point.key), fingerprint)

    def wait(self, pending: list) -> tuple[list, list]:
        done, rest = wait(pending, return_when=FIRST_COMPLETED)
        return list(done), list(rest)

    def result(self, handle: Future, out: Path, key: str) -> tuple[dict, float, str]:
        try:
            return handle.result()
        except Exception as exc:
            if type(exc).__name__ == "BrokenProcessPool":  # one point killed its process: a fresh pool for the rest
                self.pool = ProcessPoolExecutor(max_workers=self.parallel)
            raise

    def close(self) -> None:
        self.pool.shutdown(cancel_futures=True)


class _RayPool:
    """Points as Ray tasks on the cluster at `address` ("auto": the one this machine belongs to)."""

    def __init__(self, address: str, points: Sequence[Point]) -> None:
        try:
            import ray
        except ImportError:
            raise StudyError(f"--ray needs Ray: {RAY_INSTALL}") from None
        self.ray = ray
        try:
            ray.init(address=address, log_to_driver=False, logging_level="ERROR", configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise StudyError(f"--ray {address}: no Ray cluster there ({exc})") from None
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        cpus = [n.get("Resources", {}).get("CPU", 0.0) for n in nodes]
        biggest = max((p.cpus for p in points), default=0.0)
        if biggest > max(cpus, default=0.0):
            ray.shutdown()
            raise StudyError(
                f"--ray {address}: a point takes {biggest:g} CPUs and the largest node has {max(cpus, default=0):g} "
                "(start nodes with more: ray start --num-cpus N)"
            )
        self.description = f"Ray at {address}: {len(nodes)} node(s), {sum(cpus):g} CPUs"
        self.task = ray.remote(max_retries=0)(_execute_packed)  # retries are the study's (reported, once)

    def submit(self, point: Point, out: Path, fingerprint: str):
        return self.task.options(num_cpus=point.cpus).remote(point.fn, point.args, fingerprint)

    def wait(self, pending: list) -> tuple[list, list]:
        return self.ray.wait(pending, num_returns=1)

    def result(self, handle, out: Path, key: str) -> tuple[dict, float, str]:
        try:
            result, wall_s, node, packed = self.ray.get(handle)
        except self.ray.exceptions.RayTaskError as exc:  # the point's own exception, with its node's traceback
            raise RuntimeError(str(exc.cause) if exc.cause else str(exc)) from None
        folder = out / key
        folder.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=io.BytesIO(packed), mode="r:gz") as tar:
            tar.extractall(folder, filter="data")
        return result, wall_s, node

    def close(self) -> None:
        self.ray.shutdown()


def run_study(
    points: Sequence[Point],
    out: Path,
    *,
    ray: str | None = None,
    parallel: int = 1,
    label: str = "study",
    note: Callable[[Outcome], str] | None = None,
    stream: TextIO | None = None,
) -> dict[str, Outcome]:
    """Run every point of `points` without a result under `out`, locally (`parallel` at once) or on
    the Ray cluster at `ray`; returns each point's outcome, keyed as the points (results read back
    for the points done before)."""
    stream = stream or sys.stderr
    keys = [p.key for p in points]
    if len(set(keys)) != len(keys):
        raise StudyError(f"a study's points need distinct keys, got {keys}")
    out.mkdir(parents=True, exist_ok=True)
    outcomes: dict[str, Outcome] = {}
    todo: list[Point] = []
    for p in points:
        path = out / p.key / "result.json"
        if path.exists():
            stored = out / p.key / "args.json"
            if stored.exists() and json.loads(stored.read_text()) != json.loads(json.dumps(p.args)):
                raise StudyError(f"{out / p.key}: a result of other settings than this study's (args.json); use another --out")
            run = out / p.key / "run.json"
            code = json.loads(run.read_text()).get("code") if run.exists() else None
            outcomes[p.key] = Outcome(p.key, result=json.loads(path.read_text()), done_before=True, code=code)
        else:
            outcomes[p.key] = Outcome(p.key)
            todo.append(p)
    bar = _Bar(label, len(points), stream)
    done = len(points) - len(todo)
    fingerprint = code_fingerprint()
    # A resumed point keeps its result whatever code made it: said here, and in `mixed_code`
    other = mixed_code(outcomes, fingerprint)  # (only the resumed points have a result yet)
    if other:
        bar.say(
            f"{len(other)} point(s) done before by other code than this ({', '.join(other[:3])}"
            f"{', ...' if len(other) > 3 else ''}): their results are kept; another --out runs them again"
        )
    if not todo:
        bar.draw(done, "all done before")
        return outcomes
    pool: _LocalPool | _RayPool = _RayPool(ray, todo) if ray else _LocalPool(parallel)
    bar.say(f"{len(todo)} point(s) to run, {done} done before; on {pool.description}")
    bar.draw(done, "starting")
    submitted: dict[Any, tuple[Point, float]] = {}
    try:
        for p in todo:
            submitted[pool.submit(p, out, fingerprint)] = (p, time.perf_counter())
        pending = list(submitted)
        while pending:
            finished, pending = pool.wait(pending)
            for handle in finished:
                p, t_submit = submitted.pop(handle)
                o = outcomes[p.key]
                o.attempts += 1
                try:
                    o.result, o.wall_s, o.node = pool.result(handle, out, p.key)
                except Exception as exc:  # one point's failure never ends the study
                    reason = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
                    o.history.append(reason)
                    if o.attempts < ATTEMPTS:
                        bar.say(f"{p.key} failed ({reason}); running it again")
                        handle = pool.submit(p, out, fingerprint)
                        submitted[handle] = (p, time.perf_counter())
                        pending.append(handle)
                        continue
                    o.error = "".join(traceback.format_exception(exc))
                    (out / p.key).mkdir(parents=True, exist_ok=True)
                    (out / p.key / "error.txt").write_text("\n".join(o.history) + "\n\n" + o.error)
                    bar.say(f"{p.key} failed twice ({reason}); the study goes on without it")
                    done += 1
                    bar.draw(done, f"{p.key} failed")
                    continue
                o.latency_s, o.code = time.perf_counter() - t_submit, fingerprint
                folder = out / p.key
                folder.mkdir(parents=True, exist_ok=True)
                (folder / "error.txt").unlink(missing_ok=True)
                _write_json(folder / "args.json", p.args)
                _write_json(
                    folder / "run.json",
                    {"node": o.node, "wall_s": o.wall_s, "attempts": o.attempts, "failures": o.history, "code": o.code},
                )
                _write_json(folder / "result.json", o.result)
                done += 1
                bar.draw(done, note(o) if note else f"{p.key} on {o.node} in {o.wall_s:.1f} s")
    finally:
        pool.close()
    return outcomes


def add_engine_arguments(p: Any, parallel_default: int = 1) -> None:
    """`--parallel` and `--ray`, as every study takes them."""
    p.add_argument("--parallel", type=int, default=parallel_default, help="points at once on this machine (without --ray)")
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        help=f"run the points as Ray tasks on the cluster at ADDRESS (host:port, or auto); needs {RAY_INSTALL}",
    )


def failed(outcomes: dict[str, Outcome]) -> list[str]:
    return [k for k, o in outcomes.items() if o.result is None]


def mixed_code(outcomes: dict[str, Outcome], here: str | None = None) -> list[str]:
    """The points whose result was made by other code than this (`here`, default the current
    code_fingerprint): resumed from an older run."""
    here = here or code_fingerprint()
    return sorted(k for k, o in outcomes.items() if o.result is not None and o.code != here)
