"""The documents (README.md and every docs/*.md) against the code they document.

Every document:

- Every line of its fenced shell blocks is a command this test checks: `hasten ...` (`.venv/bin/`
  and `VAR=value` prefixes allowed) parsed by the real parser, `python -m tools.<module> ...` parsed
  by the module's own parser, or one of a few set-up commands (`make TARGET`, a target of the
  Makefile; `python3 -m venv`; `pip install`). Flags must be spelled out exactly.
- Every `hasten ...` quoted in the prose is a real command: a concrete one parses; a synopsis
  (`[--flag X]`, `A|B`, placeholders in capitals) names real commands and only their real options.
  In docs/cli.md a quoted `bench ...` / `study ...` is a `hasten bench|study` command.
- Every TOML block is a config (below), and every command naming a config loads it.
- A `runs/...` path is a placeholder (`runs/<id>`) or a session the same document's commands create.
- No document speaks of the tracker or of the order the project was written in.

docs/bring-up.md, more strictly:

- Every line of its fenced shell blocks is a command this test checks: `hasten ...` (parsed by the
  real parser, tools/cli/main.py `build_parser`) or `python -m tools.<module> ...` (parsed by the
  module's own argparse parser, captured from its `main()`, and each flag found in its `--help`).
  Flags must be spelled out exactly (argparse would accept an abbreviation). Comments, blank lines
  and `$ ` prompts are ignored; a line ending in a backslash continues on the next.
- Every TOML block is a config: `# file: PATH` (a file the guide asks the lab to write) must parse
  as a whole config; `# merge into: PATH` (keys for a file of the repository) must parse merged
  into that file. Commands that name one of these configs load it, with their `--set` / `--task`
  overrides and their `--host`.
- The guide names every follower status (core/messages.py FOLLOWER_STATUS) and every doctor check
  (the names tools/lab/doctor/ gives its `Check`s), each in a table row of its own.
- The lab refinement config it asks for (deploy/lab-refine.toml) is deploy/lab.toml (with the
  guide's keys merged) with the scheduler as the follower's source, and the lab's generated ACL lets
  that scheduler move the real arm to a playback's start; the numbers it quotes from the code (the
  scene reset's lift, the zeroing refusal) are the code's; the lab files' followers restart on failure.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import importlib
import io
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path
from unittest import mock

import pytest

from core.config import load_config, parse_config
from core.messages import FOLLOWER_STATUS
from tools.cli.common import config_overrides
from tools.cli.main import build_parser

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "bring-up.md"
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHELL_LANGS = {"sh", "bash", "shell", "console"}
FENCE = re.compile(r"^```([\w-]*)[^\n]*\n(.*?)^```[ \t]*$", re.M | re.S)
FILE_MARK = re.compile(r"^#\s*file:\s*(\S+)")
MERGE_MARK = re.compile(r"^#\s*merge into:\s*(\S+)")
# Log events the guide must name; each must be one an actor logs.
EVENTS = (
    "controller_fault",
    "protective_stop",
    "connection_back",
    "crashed",
    "fault_cleared",
    "demo_started",
    "demo_done",
)
REFINE = "deploy/lab-refine.toml"


def _text(doc: Path = GUIDE) -> str:
    return doc.read_text()


def _name(doc: Path) -> str:
    return str(doc.relative_to(ROOT))


def _blocks(langs: set[str], doc: Path = GUIDE) -> list[str]:
    return [body for lang, body in FENCE.findall(_text(doc)) if lang in langs]


def _command_lines(doc: Path = GUIDE) -> list[str]:
    """Every command of the shell blocks: comments and `$ ` prompts dropped, continuations joined."""
    out = []
    for body in _blocks(SHELL_LANGS, doc):
        pending = ""
        for raw in body.splitlines():
            line = raw.strip()
            if not pending:
                if line.startswith("$ "):
                    line = line[2:].strip()
                if not line or line.startswith("#"):
                    continue
            if line.endswith("\\"):
                pending += line[:-1] + " "
                continue
            out.append(pending + line)
            pending = ""
        assert not pending, f"a shell block ends inside a continued command: {pending!r}"
    return out


def _argv(line: str) -> list[str]:
    return shlex.split(line, comments=True)


def _normalise(line: str) -> str:
    """`MUJOCO_GL=egl .venv/bin/hasten ...` -> `hasten ...` (the other documents' spelling)."""
    words = line.split()
    while words and re.match(r"^[A-Z_][A-Z0-9_]*=\S*$", words[0]):
        words = words[1:]
    if words and words[0].startswith(".venv/bin/") and words[0] not in (".venv/bin/pip",):
        words[0] = words[0][len(".venv/bin/") :]
    return " ".join(words)


def _lines(doc: Path) -> list[str]:
    return _command_lines(doc) if doc == GUIDE else [_normalise(c) for c in _command_lines(doc)]


def _hasten_argvs(doc: Path = GUIDE) -> list[list[str]]:
    return [_argv(c)[1:] for c in _lines(doc) if c.startswith("hasten ")]


def _module_argvs(doc: Path = GUIDE) -> list[tuple[str, list[str]]]:
    out = []
    for c in _lines(doc):
        if c.startswith(("python -m tools.", "python3 -m tools.")):
            words = _argv(c)
            out.append((words[2], words[3:]))
    return out


def _all(fn) -> list:
    """fn(doc) for every document, each item with its document: [(doc name, item)]."""
    return [(_name(doc), item) for doc in DOCS for item in fn(doc)]


def _flags(argv: list[str]) -> list[str]:
    return [a.split("=", 1)[0] for a in argv if a.startswith("-") and a != "-" and not re.match(r"^-\d", a)]


def _leaf(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.ArgumentParser:
    """The (sub)parser that reads the options of `argv`: `keys bundle ...` -> the bundle parser."""
    for word in argv:
        sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sub is None or word not in sub.choices:
            break
        parser = sub.choices[word]
    return parser


def _check_flags_exact(parser: argparse.ArgumentParser, argv: list[str], what: str) -> None:
    known = set(parser._option_string_actions)
    unknown = [f for f in _flags(argv) if f not in known]
    assert not unknown, f"{what}: {unknown} not spelled as the parser's options ({sorted(known)})"


def _parse_hasten(argv: list[str]) -> argparse.Namespace:
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            ns = build_parser().parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"hasten {shlex.join(argv)}: the parser exits ({exc.code}): {err.getvalue().strip()}")
    return ns


def test_the_guide_has_commands_and_only_checked_ones():
    lines = _command_lines()
    assert len(_hasten_argvs()) >= 20 and _module_argvs(), "the guide's shell blocks hold few commands: is it there?"
    for line in lines:
        assert line.startswith(("hasten ", "python -m tools.")), (
            f"{line!r}: a shell block holds only `hasten ...` and `python -m tools.<module> ...` commands,"
            " which this test checks (put other programs in the prose)"
        )


@pytest.mark.parametrize("argv", _hasten_argvs(), ids=lambda a: " ".join(a)[:70])
def test_every_hasten_command_parses(argv):
    ns = _parse_hasten(argv)
    assert callable(getattr(ns, "func", None)), f"hasten {shlex.join(argv)}: parses to no command"
    _check_flags_exact(_leaf(build_parser(), argv), argv, f"hasten {shlex.join(argv)}")


def _prose(doc: Path = GUIDE) -> str:
    return FENCE.sub("", _text(doc))


# --- every document -----------------------------------------------------------------------------------
SETUP = re.compile(r"^(make [\w-]+|python3 -m venv \S+|(\.venv/bin/)?pip install .+)$")


def _make_targets() -> set[str]:
    return set(re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(), re.M))


@pytest.mark.parametrize("doc", DOCS, ids=_name)
def test_every_document_holds_only_checked_commands(doc):
    for line in _lines(doc):
        if line.startswith(("hasten ", "python -m tools.", "python3 -m tools.")):
            continue
        line = " ".join(_argv(line))  # its comment dropped
        assert SETUP.match(line), (
            f"{_name(doc)}: {line!r}: a shell block holds `hasten ...`, `python -m tools.<module> ...` and the"
            " set-up commands (make, python3 -m venv, pip install), which this test checks (put other programs"
            " in the prose or in a `text` block)"
        )
        if line.startswith("make "):
            assert line.split()[1] in _make_targets(), f"{_name(doc)}: {line!r}: no such target in the Makefile"


def test_the_documents_hold_commands():
    assert len(_all(_hasten_argvs)) >= 100, "few commands in the documents: are they there?"


@pytest.mark.parametrize("doc,argv", _all(_hasten_argvs), ids=lambda x: x if isinstance(x, str) else " ".join(x)[:60])
def test_every_hasten_command_of_every_document_parses(doc, argv):
    ns = _parse_hasten(argv)
    assert callable(getattr(ns, "func", None)), f"{doc}: hasten {shlex.join(argv)}: parses to no command"
    _check_flags_exact(_leaf(build_parser(), argv), argv, f"{doc}: hasten {shlex.join(argv)}")


@pytest.mark.parametrize("doc,cmd", _all(_module_argvs), ids=lambda x: x if isinstance(x, str) else " ".join([x[0], *x[1]])[:60])
def test_every_module_command_of_every_document_parses(doc, cmd):
    module, argv = cmd
    parsed = _parse_module(module, argv)
    _check_flags_exact(_leaf(parsed.parser, argv), argv, f"{doc}: python -m {module} {shlex.join(argv)}")


PLACEHOLDER = re.compile(r"^[A-Z][A-Z0-9_]*([.,=/][A-Za-z0-9_.,=/]*)?$")
OPTION = re.compile(r"(?<![\w-])(--?[A-Za-z][\w-]*)")


def _is_synopsis(span: str, words: list[str]) -> bool:
    return any(c in span for c in "[]|…") or "..." in span or any(PLACEHOLDER.match(w) for w in words[1:])


def _check_span(doc: str, span: str) -> None:
    """One quoted command of the prose (`hasten ...`): see the module docstring."""
    words = span.split()[1:]
    parser, rest = build_parser(), list(words)
    while rest:  # the command path
        sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sub is None:
            break
        word = rest[0]
        if word in sub.choices:
            parser, rest = sub.choices[word], rest[1:]
            continue
        alternatives = word.split("|")
        if len(alternatives) > 1 and all(a in sub.choices for a in alternatives):
            return  # `hasten bench sim|refine|...`: a list of commands
        if word.startswith("<") and word.endswith(">"):
            return  # `hasten <command> --help`
        assert word.startswith("-") or not sub.choices or PLACEHOLDER.match(word), (
            f"{doc}: `{span}`: {word!r} is not one of {sorted(sub.choices)}"
        )
        break
    if not rest:
        return  # a command named, without its arguments
    known = set(parser._option_string_actions)
    unknown = [f for f in OPTION.findall(" ".join(rest)) if f not in known]
    assert not unknown, f"{doc}: `{span}`: {unknown} are not options of it ({sorted(known)})"
    if _is_synopsis(span, words) or "--help" in rest or "-h" in rest:
        return
    argv = _argv(span)[1:]
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            build_parser().parse_args(argv)
    except SystemExit:
        # prose names an option or a command without all it needs ("`hasten dataset --format lerobot`
        # writes ..."); what is given must still be valid
        partial = ("the following arguments are required", "expected one argument")
        assert any(p in err.getvalue() for p in partial), f"{doc}: `{span}`: {err.getvalue().strip()}"


def _spans(doc: Path) -> list[str]:
    prose = _prose(doc)
    spans = re.findall(r"(?<!`)`(hasten [^`]+)`(?!`)", prose)
    if doc.name == "cli.md":  # its bullets name `bench ...` and `study ...` without the `hasten`
        spans += ["hasten " + s for s in re.findall(r"(?<!`)`((?:bench|study) [a-z][^`]*)`(?!`)", prose)]
    return [" ".join(s.split()) for s in spans]


@pytest.mark.parametrize("doc", DOCS, ids=_name)
def test_commands_in_the_prose_of_every_document_exist(doc):
    spans = _spans(doc)
    assert spans or doc.name in ("wire-format.md",), f"{_name(doc)}: no `hasten ...` in its prose: is this test reading it?"
    for span in spans:
        _check_span(_name(doc), span)


def test_a_synopsis_with_a_wrong_option_is_caught():
    with pytest.raises(AssertionError, match="--no-such-flag"):
        _check_span("x", "hasten sim --task T [--no-such-flag N]")
    with pytest.raises(AssertionError, match="not one of"):
        _check_span("x", "hasten bench nothing")
    with pytest.raises(AssertionError, match="invalid choice"):
        _check_span("x", "hasten sim --task flat --speed 3")
    _check_span("x", "hasten sim --task T --speed N [--offset DX,DY] [--json]")


@pytest.mark.parametrize("doc", DOCS, ids=_name)
def test_run_folders_are_placeholders_or_made_in_the_document(doc):
    """`runs/` is gitignored: a document names `runs/<id>`, or a session its own commands create."""
    text = _text(doc)
    made = set(re.findall(r"--session[ =]([\w.-]+)", text)) | set(re.findall(r"--out[ =]runs/([\w.-]+)", text))
    for m in re.finditer(r"(?<![\w./-])runs/([^\s`'\")\]]+)", text):
        first = m[1].split("/")[0]
        assert first.startswith("<") or first in made, (
            f"{_name(doc)}: `runs/{m[1]}` is a folder only its author has: write `runs/<id>`, or the command that makes it"
        )


TRACKER = re.compile(
    r"\b(issues? \d+|\(issue \d+\)|before issue|this session|until now|new today|today|as of now|previous session)\b",
    re.I,
)


@pytest.mark.parametrize("doc", DOCS, ids=_name)
def test_no_document_speaks_of_the_tracker_or_of_when(doc):
    found = sorted({m[0] for m in TRACKER.finditer(_text(doc))})
    assert not found, f"{_name(doc)}: {found}: say what the project does and measured, not when or in which issue"


def test_commands_in_the_prose_exist():
    """`hasten X` quoted in the text names a real command; one with arguments parses; a quoted
    `--set KEY=VALUE` loads with deploy/lab.toml as the guide merges it."""
    spans = re.findall(r"(?<!`)`(hasten [^`]+)`(?!`)", _prose())
    assert spans
    for span in spans:
        argv = _argv(span)[1:]
        if len(argv) > 2 or any(a.startswith("-") for a in argv):
            _parse_hasten(argv)
            _check_flags_exact(_leaf(build_parser(), argv), argv, span)
            continue
        parser = build_parser()
        for word in argv:
            sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
            assert sub is not None and word in sub.choices, f"`{span}`: no such command"
            parser = sub.choices[word]


def test_set_overrides_in_the_prose_load(tmp_path):
    from core.config import parse_set

    sets = re.findall(r"(?<!`)`--set ([^`]+)`(?!`)", _prose())
    assert sets
    lab = tmp_path / "lab.toml"
    _write_toml(_configs()["deploy/lab.toml"], lab)
    for item in sets:
        load_config(lab, parse_set([item]), paths=False)


class _Parsed(Exception):
    def __init__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace) -> None:
        self.parser, self.namespace = parser, namespace


def _parse_module(module: str, argv: list[str]) -> _Parsed:
    """Run `module.main()` with `argv` until its parser has parsed them (nothing after that runs)."""
    mod = importlib.import_module(module)
    original = argparse.ArgumentParser.parse_args

    def capture(self, args=None, namespace=None):
        raise _Parsed(self, original(self, args, namespace))

    err = io.StringIO()
    with mock.patch.object(argparse.ArgumentParser, "parse_args", capture), mock.patch.object(sys, "argv", [module, *argv]):
        try:
            with contextlib.redirect_stderr(err):
                mod.main()
        except _Parsed as parsed:
            return parsed
        except SystemExit as exc:
            pytest.fail(f"python -m {module} {shlex.join(argv)}: the parser exits ({exc.code}): {err.getvalue().strip()}")
    pytest.fail(f"python -m {module}: main() parsed no arguments with argparse")


@pytest.mark.parametrize("module,argv", _module_argvs(), ids=lambda x: x if isinstance(x, str) else " ".join(x))
def test_every_module_command_parses(module, argv):
    parsed = _parse_module(module, argv)
    _check_flags_exact(parsed.parser, argv, f"python -m {module} {shlex.join(argv)}")


def test_every_module_flag_is_in_its_help():
    """The same flags, seen from outside: `python -m MODULE --help` lists each."""
    used: dict[str, set[str]] = {}
    for module, argv in _module_argvs():
        used.setdefault(module, set()).update(_flags(argv))
    for module, flags in used.items():
        out = subprocess.run([sys.executable, "-m", module, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        missing = [f for f in flags if not re.search(rf"(?<![\w-]){re.escape(f)}(?![\w-])", out.stdout)]
        assert not missing, f"python -m {module} --help does not list {missing}:\n{out.stdout}"


# --- configs ------------------------------------------------------------------------------------------
def _toml_blocks(doc: Path = GUIDE) -> tuple[dict[str, dict], dict[str, list[dict]]]:
    """(files the document defines, {repo file: fragments to merge into it})."""
    files: dict[str, dict] = {}
    merges: dict[str, list[dict]] = {}
    for body in _blocks({"toml"}, doc):
        first = body.splitlines()[0] if body.strip() else ""
        data = tomllib.loads(body)
        if m := FILE_MARK.match(first):
            assert m[1] not in files, f"the guide defines {m[1]} twice"
            files[m[1]] = data
        elif m := MERGE_MARK.match(first):
            assert (ROOT / m[1]).is_file(), f"`# merge into: {m[1]}`: no such file in the repository"
            merges.setdefault(m[1], []).append(data)
        else:
            pytest.fail(f"a TOML block starts with neither `# file: PATH` nor `# merge into: PATH`: {first!r}")
    return files, merges


def _merge(into: dict, extra: dict) -> dict:
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value
    return into


def _configs(doc: Path = GUIDE) -> dict[str, dict]:
    """Every config a command may name: the document's files, and repo files with its keys merged."""
    files, merges = _toml_blocks(doc)
    out = dict(files)
    for path, fragments in merges.items():
        data = tomllib.loads((ROOT / path).read_text())
        for fragment in fragments:
            _merge(data, fragment)
        out[path] = data
    return out


def test_every_toml_block_is_a_valid_config():
    files, merges = _toml_blocks()
    assert files and merges
    for path, data in _configs().items():
        parse_config(data, Path(path))  # raises ConfigError naming the key


@pytest.mark.parametrize("doc", [d for d in DOCS if d != GUIDE], ids=_name)
def test_every_toml_block_of_every_document_is_a_valid_config(doc):
    for path, data in _configs(doc).items():
        parse_config(data, Path(path))


def _write_toml(data: dict, path: Path) -> None:
    """A small TOML writer for what configs hold: tables, strings, numbers, booleans, lists of them."""

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {v!r}")

    lines: list[str] = []

    def table(name: str, t: dict) -> None:
        scalars = {k: v for k, v in t.items() if not isinstance(v, dict)}
        if name:
            lines.append(f"[{name}]")
        lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        for k, v in t.items():
            if isinstance(v, dict):
                table(f"{name}.{k}" if name else k, v)

    table("", data)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    assert tomllib.loads(path.read_text()) == data  # written back exactly


def _config_paths(ns: argparse.Namespace) -> list[str]:
    value = getattr(ns, "config", None)
    if value is None:
        return []
    return list(value) if isinstance(value, list) else [value]


def test_commands_load_the_configs_they_name(tmp_path):
    assert _load_the_configs(GUIDE, tmp_path) >= 15


@pytest.mark.parametrize("doc", [d for d in DOCS if d != GUIDE], ids=_name)
def test_commands_of_every_document_load_the_configs_they_name(doc, tmp_path):
    _load_the_configs(doc, tmp_path)


def _load_the_configs(doc: Path, tmp_path: Path) -> int:
    """A command naming a config: the config exists (in the repo, or written as the document says),
    loads with the command's overrides, and has the host the command names."""
    from tools.lab import doctor

    configs = _configs(doc)
    written: dict[str, Path] = {}
    for name, data in configs.items():
        written[name] = tmp_path / name
        _write_toml(data, written[name])
    checked = 0
    for argv in _hasten_argvs(doc):
        ns = _parse_hasten(argv)
        for name in _config_paths(ns):
            path = written.get(name) or ROOT / name
            assert path.is_file(), f"hasten {shlex.join(argv)}: {name} is neither in the repository nor defined in the guide"
            config = load_config(path, config_overrides(ns), paths=False)
            host = getattr(ns, "host", None)
            if host:
                if config.hosts:
                    assert host in config.hosts, f"hasten {shlex.join(argv)}: no host {host!r} in {name}"
                else:
                    assert host in {a.common.host for a in config.actors.values()}, f"hasten {shlex.join(argv)}: {host!r}"
            if ns.command == "doctor":
                doctor.load(str(path), host)  # the doctor's own checks of --host
            if ns.command == "keys" and ns.keys_command == "add" and ns.role == "actor":
                assert ns.name in config.actors, f"hasten {shlex.join(argv)}: no actor {ns.name!r} in {name}"
            if ns.command == "reset":
                assert not config.hosts or host, f"hasten {shlex.join(argv)}: a config with [hosts] needs --host"
                if config.zenoh.security == "mtls":
                    assert ns.operator in config.zenoh.operators, f"hasten {shlex.join(argv)}: not an operator of {name}"
            checked += 1
    return checked


# --- names --------------------------------------------------------------------------------------------
def _doctor_checks() -> set[str]:
    """The name of every Check the doctor makes (every module of tools/lab/doctor/): the first argument
    of each `Check(...)`."""
    names = set()
    for path in sorted((ROOT / "tools" / "lab" / "doctor").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "Check" and node.args:
                first = node.args[0]
                if isinstance(first, ast.Constant) and isinstance(first.value, str):
                    names.add(first.value)
    return names


def _table_rows() -> set[str]:
    """The first cell of every table row, when it is one `code` word."""
    return set(re.findall(r"^\|\s*`([\w-]+)`\s*\|", _text(), re.M))


def test_every_follower_status_has_a_row():
    missing = [s for s in FOLLOWER_STATUS if s not in _table_rows()]
    assert not missing, f"docs/bring-up.md has no status table row for {missing}"


def test_every_doctor_check_has_a_row():
    names = _doctor_checks()
    assert len(names) >= 10, names  # the AST walk found them
    missing = sorted(n for n in names if n not in _table_rows())
    assert not missing, f"docs/bring-up.md has no doctor table row for {missing}"


def test_the_log_events_it_names_are_logged():
    logged = set()
    for path in (ROOT / "actors").rglob("*.py"):  # the actors and their backends
        logged |= set(re.findall(r"\blog\(\s*\"(\w+)\"", path.read_text()))
    text = _text()
    for event in EVENTS:
        assert event in logged, f"no actor logs {event!r}"
        assert f"`{event}`" in text, f"docs/bring-up.md does not name the log event {event!r}"
    # the other one-word rows: the log events' table
    named = _table_rows() - set(FOLLOWER_STATUS) - _doctor_checks() - _safety_keys()
    invented = sorted(named - logged)
    assert not invented, f"docs/bring-up.md lists log events no actor logs: {invented}"


def _safety_keys() -> set[str]:
    from dataclasses import fields

    from core.safety import SafetyLimits

    return {f.name for f in fields(SafetyLimits)}


def test_the_safety_table_names_real_keys():
    rows = _table_rows()
    text = _text()
    keys = _safety_keys()
    for key in keys:
        assert f"`{key}`" in text, f"docs/bring-up.md's safety table does not name safety.{key}"
    assert "force_limit_n" in rows and "watchdog_hold" in rows


# --- the lab refinement -------------------------------------------------------------------------------
def test_the_lab_refinement_is_the_lab_with_the_scheduler_commanding():
    """deploy/lab-refine.toml: the lab's rig, keys, hosts, recorder and follower (source aside), no
    leader, a scheduler that the generated ACL lets reset the real arm's scene and command it."""
    from core.keys import RigKeys
    from core.network import CALL, PUBLISH, Identity, permissions

    configs = _configs()
    assert REFINE in configs, f"the guide defines no {REFINE}"
    lab, refine = configs["deploy/lab.toml"], configs[REFINE]
    for table in ("rig", "zenoh", "hosts"):
        assert refine[table] == lab[table], f"{REFINE} [{table}] differs from deploy/lab.toml's"
    assert refine["actors"]["recorder"] == lab["actors"]["recorder"]
    follower = dict(refine["actors"]["follower"])
    assert follower.pop("source") == "pose"
    lab_follower = {k: v for k, v in lab["actors"]["follower"].items() if k != "source"}
    assert follower == lab_follower, f"{REFINE}: the follower is not deploy/lab.toml's (with the guide's keys)"
    assert "leader" not in refine["actors"] and refine["actors"]["scheduler"]["kind"] == "scheduler"
    assert refine["supervisor"]["exit_with"] == "scheduler"
    config = parse_config(refine, Path(REFINE))
    assert config.zenoh.security == "mtls"
    keys = RigKeys(config.rig.namespace)
    grants = permissions(config, Identity("actor", "scheduler"))
    assert (CALL, keys.rpc("follower", "reset_scene")) in grants, "the lab ACL gives the scheduler no scene reset"
    assert (PUBLISH, keys.follower_cmd_pose) in grants
    assert (CALL, keys.rpc("follower", "reset")) not in grants  # on a real arm, operators only (the guide says so)


def test_the_numbers_it_quotes_are_the_codes():
    from actors.backends.ur_rtde import ZERO_REFUSE_N
    from core.config import FollowerParams

    text = _text()
    lifts = re.findall(r"`reset_lift_m` \((\d+(?:\.\d+)?) m", text)
    assert lifts and all(float(x) == FollowerParams().reset_lift_m for x in lifts), lifts
    assert f"limit {ZERO_REFUSE_N:g} N" in text and f"more than {ZERO_REFUSE_N:g} N" in text
    for _, data in _toml_blocks()[0].items():  # the guide's files keep the default lift
        assert "reset_lift_m" not in data.get("actors", {}).get("follower", {})


def test_the_lab_followers_restart_on_failure():
    for name in ("deploy/lab.toml", "deploy/lab-policy.toml", "deploy/lab-refine.toml"):
        data = tomllib.loads((ROOT / name).read_text())
        restart = data["actors"]["follower"].get("restart", "on-failure")
        assert restart == "on-failure", f"{name}: the guide says its follower is restarted on failure (the sitting's zero kept)"
    assert 'restart = "on-failure"' in _text() and "keeps the sitting's F/T zero" in _text()


# --- links --------------------------------------------------------------------------------------------
def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*]", "", heading.strip()).lower()
    return re.sub(r"\s", "-", re.sub(r"[^\w\- ]", "", text))


def _anchors(doc: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for heading in re.findall(r"^#{1,6} (.+)$", FENCE.sub("", _text(doc)), re.M):
        slug = _slug(heading)
        out.add(slug if slug not in seen else f"{slug}-{seen[slug]}")
        seen[slug] = seen.get(slug, 0) + 1
    return out


@pytest.mark.parametrize("doc", DOCS, ids=_name)
def test_every_link_resolves(doc):
    """A relative link names a file of the repository and, with `#anchor`, one of its headings."""
    for target in re.findall(r"\]\(([^)\s]+)\)", FENCE.sub("", _text(doc))):
        if re.match(r"^[a-z]+:", target):
            continue  # http(s), mailto
        path, _, anchor = target.partition("#")
        linked = (doc.parent / path).resolve() if path else doc
        assert linked.exists(), f"{_name(doc)}: ({target}): no {path}"
        if anchor:
            assert linked.suffix == ".md" and anchor in _anchors(linked), (
                f"{_name(doc)}: ({target}): no heading with the anchor #{anchor} in {linked.relative_to(ROOT)}"
            )


# --- the way in -----------------------------------------------------------------------------------------
# What a newcomer looks for, the README's link to it, and what the section it opens must hold.
WAY_IN = {
    "refine my own recording": ("docs/recipes.md#refine-your-own-recording", ("hasten launch deploy/sim-refine.toml",)),
    "make a LeRobot dataset": ("docs/recipes.md#collect-rollouts-into-a-dataset", ("--format lerobot",)),
    "train and evaluate ACT": ("docs/recipes.md#train-and-evaluate-act", ("hasten train ", "hasten eval ")),
    "set up the lab with keys": ("docs/lab.md#walkthrough", ("hasten keys init", "hasten keys bundle")),
    "bring up a UR5e": ("docs/bring-up.md", ("hasten doctor",)),
    "view a session in Foxglove": ("docs/recipes.md#view-a-recorded-session-in-foxglove", ("hasten export foxglove",)),
    "watch a running rig": ("docs/recipes.md#watch-a-running-rig", ("hasten view ", 'rig.clock="realtime"')),
    "replay into a recorder": ("docs/recipes.md#replay-a-recording-into-a-running-recorder", ("hasten replay ",)),
    "read the current method comparison": (
        "docs/refinement.md#the-method-comparison",
        ("<!-- results:methods-flat-erase/summary -->", "<!-- results:methods-flat-erase/per-seed -->"),
    ),
    "replay a refined reference in another sitting": (
        "docs/refinement.md#a-refined-reference-in-another-sitting",
        ("calibration hold", "<!-- results:sittings/resets -->", "<!-- results:sittings/sittings -->"),
    ),
}


def _section(doc: Path, anchor: str) -> str:
    """The text under the heading whose anchor is `anchor`, to the next heading of its level or above."""
    text, out, level, fenced = _text(doc), [], None, False
    for line in text.splitlines():
        fenced ^= line.startswith("```")
        m = None if fenced else re.match(r"^(#{1,6}) (.+)$", line)
        if m and level is not None and len(m[1]) <= level:
            break
        if m and level is None and _slug(m[2]) == anchor:
            level = len(m[1])
        if level is not None:
            out.append(line)
    return "\n".join(out)


@pytest.mark.parametrize("task", WAY_IN)
def test_a_newcomer_finds_it_from_the_readme(task):
    link, needles = WAY_IN[task]
    readme = _text(ROOT / "README.md")
    assert f"]({link})" in readme, f"README.md links to no {link} ({task})"
    path, _, anchor = link.partition("#")
    section = _section(ROOT / path, anchor) if anchor else _text(ROOT / path)
    for needle in needles:
        assert needle in section, f"{link} ({task}) holds no {needle!r}"
    assert "make demo" in readme and "make test" in readme


@pytest.mark.parametrize("doc", DOCS, ids=_name)
def test_every_file_it_names_exists(doc):
    """A source file or config named in a document (`core/...py`, `deploy/...toml`) is in the repository."""
    named = set(re.findall(r"(?<![\w/.-])((?:core|actors|tools|tests|deploy)/[\w/.-]*\w\.(?:py|toml|html))", _text(doc)))
    written = set(_toml_blocks(doc)[0])  # files the document asks the reader to write
    missing = sorted(p for p in named - written if not (ROOT / p).exists())
    assert not missing, f"{_name(doc)} names files that do not exist: {missing}"
