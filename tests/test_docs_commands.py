"""docs/bring-up.md against the code it documents.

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
  scene reset's lift, the zeroing refusal) are the code's; the lab files' followers never restart.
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
from tools.cli.main import build_parser
from tools.cli.rig import config_overrides

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "bring-up.md"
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


def _text() -> str:
    return GUIDE.read_text()


def _blocks(langs: set[str]) -> list[str]:
    return [body for lang, body in FENCE.findall(_text()) if lang in langs]


def _command_lines() -> list[str]:
    """Every command of the shell blocks: comments and `$ ` prompts dropped, continuations joined."""
    out = []
    for body in _blocks(SHELL_LANGS):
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


def _hasten_argvs() -> list[list[str]]:
    return [_argv(c)[1:] for c in _command_lines() if c.startswith("hasten ")]


def _module_argvs() -> list[tuple[str, list[str]]]:
    out = []
    for c in _command_lines():
        if c.startswith("python -m tools."):
            words = _argv(c)
            out.append((words[2], words[3:]))
    return out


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


def _prose() -> str:
    return FENCE.sub("", _text())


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
def _toml_blocks() -> tuple[dict[str, dict], dict[str, list[dict]]]:
    """(files the guide defines, {repo file: fragments to merge into it})."""
    files: dict[str, dict] = {}
    merges: dict[str, list[dict]] = {}
    for body in _blocks({"toml"}):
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


def _configs() -> dict[str, dict]:
    """Every config a command may name: the guide's files, and repo files with the guide's keys merged."""
    files, merges = _toml_blocks()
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
    """A command naming a config: the config exists (in the repo, or written as the guide says),
    loads with the command's overrides, and has the host the command names."""
    from tools.lab import doctor

    configs = _configs()
    written: dict[str, Path] = {}
    for name, data in configs.items():
        written[name] = tmp_path / name
        _write_toml(data, written[name])
    checked = 0
    for argv in _hasten_argvs():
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
    assert checked >= 15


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
    for path in (ROOT / "actors").glob("*.py"):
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


def test_the_lab_followers_never_restart():
    for name in ("deploy/lab.toml", "deploy/lab-policy.toml"):
        data = tomllib.loads((ROOT / name).read_text())
        assert data["actors"]["follower"].get("restart") == "never", f"{name}: the guide says its follower never restarts"
