"""Layering you can see: core/ imports nothing from actors/ or tools/, does no Zenoh and no file I/O
outside core/io/, actors/ import nothing from tools/, no module of the project imports itself back through others, and
`hasten --help` loads no simulator, pinocchio, torch or Zenoh. Imports inside functions count (they
run too), except under `if TYPE_CHECKING:`."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("core", "actors", "tools")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def imports_of(module: str) -> set[str]:
    """Every module `module` imports (absolute names; `from a import b` gives a.b when b is a module)."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names if f"{base}.{alias.name}" in MODULES)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


GRAPH = {m: {i for i in imports_of(m) if i in MODULES and i != m} for m in MODULES}


def _within(name: str, top: str) -> bool:
    return name == top or name.startswith(top + ".")


@pytest.mark.parametrize(
    "layer, forbidden",
    [("core", ("actors", "tools", "zenoh")), ("actors", ("tools",))],
)
def test_layers_import_only_downwards(layer, forbidden):
    bad = sorted(
        f"{m} imports {i}" for m in MODULES if _within(m, layer) for i in imports_of(m) if any(_within(i, f) for f in forbidden)
    )
    assert not bad, bad


def test_no_import_cycles():
    # Tarjan's strongly connected components: a component of more than one module is a cycle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(GRAPH[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(GRAPH):
        if v not in index:
            strong(v)
    assert not cycles, cycles


# File I/O, as the AST shows it: open(), Path methods that touch the disk, numpy/torch/os file calls.
FILE_ATTRS = {"write_text", "read_text", "write_bytes", "read_bytes", "mkdir", "unlink", "savefig", "touch", "rename", "rmdir"}
FILE_ATTRS |= {"iterdir", "glob", "rglob", "exists", "stat"}
FILE_CALLS = {("np", "save"), ("np", "savez"), ("np", "savez_compressed"), ("np", "load"), ("os", "replace"), ("os", "remove")}
FILE_CALLS |= {("torch", "save"), ("torch", "load"), ("shutil", "rmtree"), ("json", "dump"), ("json", "load")}
FILE_CALLS |= {("tomllib", "load")}
# core/io/ is the one place in core/ that reads or writes files (the formats: recordings, datasets,
# checkpoints, the config file); refinement, rollouts, sessions and the journal keep theirs in
# actors/ (actors/refine_files.py, actors/journal.py).


def file_io_of(module: str) -> set[str]:
    tree = ast.parse(MODULES[module].read_text())
    found = set()
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Name) and f.id == "open":
            found.add("open()")
        elif isinstance(f, ast.Attribute) and f.attr in FILE_ATTRS:
            found.add(f".{f.attr}()")
        elif isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and (f.value.id, f.attr) in FILE_CALLS:
            found.add(f"{f.value.id}.{f.attr}()")
    return found


def test_core_does_no_file_io_outside_core_io():
    doing = {m: sorted(file_io_of(m)) for m in MODULES if _within(m, "core") and not _within(m, "core.io")}
    bad = {m: calls for m, calls in doing.items() if calls}
    assert not bad, f"core/ must do no file I/O outside core/io/ (put it there, or in actors/ or tools/): {bad}"
    assert not file_io_of("core.refine.comparison") and "open()" in file_io_of("core.io.mcap")  # the check sees calls


def test_the_cycle_check_sees_function_level_imports():
    assert "tools.cli.il_pipeline" in GRAPH["tools.cli.sim"]  # imported inside cmd_demo
    assert "tools.cli.sim" not in GRAPH["tools.cli.il_pipeline"]


HEAVY = ("mujoco", "torch", "pinocchio", "zenoh")
HELP_ARGVS = [
    [],
    ["sim"],
    ["demo"],
    ["refine"],
    ["launch"],
    ["actor"],
    ["inspect"],
    ["dataset"],
    ["train"],
    ["eval"],
    ["bench"],
    ["doctor"],
    *(["bench", b] for b in ("sim", "refine", "zenoh", "act", "servoj")),
    ["study"],
    *(["study", b] for b in ("step", "peg-plant", "hold", "methods", "act-lerobot", "robustness", "sweep", "paper")),
]


def test_help_loads_no_simulator_pinocchio_torch_or_zenoh():
    probe = f"""
import contextlib, io, sys
from tools.cli.main import main
for argv in {HELP_ARGVS!r}:
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            main([*argv, "--help"])
        except SystemExit as exc:
            assert exc.code == 0, (argv, exc.code)
print(sorted({{m.split(".")[0] for m in sys.modules}} & set({HEAVY!r})))
"""
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", f"hasten --help imported {out.stdout.strip()}"
