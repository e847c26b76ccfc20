"""The docs' results tables against their files (tools/cli/docs_tables.py).

- Every docs/results/*.json has its provenance: the command that measured it (a `hasten ...` command
  parses with the real parser, a `pytest ...` one names test files that exist), the commit (one of
  this repository's, where git can tell), the machine and the date, and tables of whole rows.
- Every marked table in README.md and docs/*.md is what `tables` renders from its file (or, for a
  generated one, from the code that makes it): `tables --check` passes.
- Every results file is used: each of its tables is in some document; every marker names a file
  and a table that exist.
- No results table is typed by hand: a document's table whose header says it holds measurements
  of a results file sits between markers.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tools.cli import docs_tables
from tools.cli.main import build_parser

ROOT = Path(__file__).resolve().parents[1]
RESULTS = docs_tables.load_results()
DATE = re.compile(r"^\d{4}-\d{2}-\d{2}$")
COMMIT = re.compile(r"^[0-9a-f]{7,40}$")


def _commands(value) -> list[str]:
    return [value] if isinstance(value, str) else list(value)


def _provenances() -> list[tuple[str, dict]]:
    """(what, provenance) of every file and of every table that carries its own."""
    out = []
    for stem, data in RESULTS.items():
        file = {k: data.get(k) for k in docs_tables.PROVENANCE}
        out.append((f"{stem}.json", file))
        for name, table in data.get("tables", {}).items():
            own = {k: table[k] for k in docs_tables.PROVENANCE if k in table}
            if own:
                out.append((f"{stem}.json table {name}", {**file, **own}))
    return out


def test_there_are_results_files():
    assert len(RESULTS) >= 10, sorted(RESULTS)


@pytest.mark.parametrize("what,prov", _provenances(), ids=lambda x: x if isinstance(x, str) else "")
def test_every_results_file_has_its_provenance(what, prov):
    for key in docs_tables.PROVENANCE:
        assert prov.get(key), f"docs/results/{what}: no {key!r}"
    assert DATE.match(prov["date"]), f"docs/results/{what}: date {prov['date']!r} is not YYYY-MM-DD"
    assert COMMIT.match(prov["commit"]), f"docs/results/{what}: commit {prov['commit']!r} is not a git hash"
    assert isinstance(prov["machine"], str) and prov["machine"].strip()
    commands = _commands(prov["command"])
    assert commands and all(isinstance(c, str) and c.strip() for c in commands)
    for command in commands:
        words = shlex.split(command)
        if words[0] == "hasten":
            err = io.StringIO()
            try:
                with contextlib.redirect_stderr(err):
                    ns = build_parser().parse_args(words[1:])
            except SystemExit:
                pytest.fail(f"docs/results/{what}: `{command}` does not parse: {err.getvalue().strip()}")
            assert callable(getattr(ns, "func", None)), f"docs/results/{what}: `{command}` is no command"
        elif words[0] == "pytest":
            tests = [w for w in words[1:] if not w.startswith("-")]
            assert tests, f"docs/results/{what}: `{command}` names no test file"
            for t in tests:
                assert (ROOT / t.split("::")[0]).is_file(), f"docs/results/{what}: `{command}`: no {t}"
        else:
            pytest.fail(f"docs/results/{what}: `{command}` is neither a `hasten ...` nor a `pytest ...` command")


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(), reason="needs the git history")
@pytest.mark.parametrize("commit", sorted({p["commit"] for _, p in _provenances()}))
def test_every_commit_is_one_of_this_repository(commit):
    out = subprocess.run(["git", "cat-file", "-e", f"{commit}^{{commit}}"], cwd=ROOT, capture_output=True, timeout=30)
    if out.returncode != 0:
        shallow = subprocess.run(["git", "rev-parse", "--is-shallow-repository"], cwd=ROOT, capture_output=True, text=True)
        if shallow.stdout.strip() == "true":
            pytest.skip("a shallow clone does not hold the commit")
    assert out.returncode == 0, f"no commit {commit} in this repository's history"


@pytest.mark.parametrize("stem", sorted(RESULTS))
def test_every_table_has_whole_rows(stem):
    tables = RESULTS[stem].get("tables")
    assert isinstance(tables, dict) and tables, f"docs/results/{stem}.json: no tables"
    for name, table in tables.items():
        columns, rows = table.get("columns"), table.get("rows")
        assert columns and rows, f"docs/results/{stem}.json table {name}: no columns or no rows"
        for row in rows:
            assert len(row) == len(columns), f"docs/results/{stem}.json table {name}: {row} under {columns}"


def test_every_table_in_the_docs_matches_its_file():
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = docs_tables.tables(check=True)
    assert code == 0, f"run `python -m tools.cli.docs_tables tables`:\n{err.getvalue()}"


def _marked() -> dict[str, list[str]]:
    """{NAME: [documents]} of every results marker."""
    out: dict[str, list[str]] = {}
    for doc in docs_tables.documents():
        for kind, name, _ in docs_tables.blocks(doc.read_text()):
            if kind == "results":
                out.setdefault(name, []).append(str(doc.relative_to(ROOT)))
    return out


def test_every_results_file_is_used_and_every_marker_resolves():
    marked = _marked()
    for name, docs in marked.items():
        try:
            docs_tables.resolve(name, RESULTS)
        except KeyError as exc:
            pytest.fail(f"{', '.join(docs)}: {exc.args[0]}")
    used = {id(docs_tables.resolve(name, RESULTS)[1]) for name in marked}
    for stem, data in RESULTS.items():
        for table_name, table in data["tables"].items():
            assert id(table) in used, f"docs/results/{stem}.json table {table_name} is in no document"


def test_the_markers_are_closed():
    opening = re.compile(r"^<!-- (results|generated):([\w./-]+) -->$", re.M)
    for doc in docs_tables.documents():
        text = doc.read_text()
        opened = [f"{m[1]}:{m[2]}" for m in opening.finditer(text)]
        closed = [f"{k}:{n}" for k, n, _ in docs_tables.blocks(text)]
        assert sorted(opened) == sorted(closed), (
            f"{doc.relative_to(ROOT)}: a marker without its closing one: {set(opened) - set(closed)}"
        )


def test_measured_tables_are_not_typed_by_hand():
    """A table followed by a provenance line outside markers was typed (or pasted) by hand."""
    for doc in docs_tables.documents():
        text = docs_tables.MARK.sub("", doc.read_text())
        assert "*Measured by `" not in text, f"{doc.relative_to(ROOT)}: a results table outside its markers"


def test_a_changed_file_is_caught(tmp_path):
    """--check fails, naming the file and the table, when a results file and its table differ."""
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "README.md").write_text("# x\n\n<!-- results:demo -->\n<!-- /results:demo -->\n")
    results = tmp_path / "docs" / "results" / "demo.json"
    data = {
        "command": "hasten bench sim",
        "commit": "abc1234",
        "machine": "m",
        "date": "2000-01-01",
        "tables": {"demo": {"columns": ["a", "b"], "rows": [["1", "2"]]}},
    }

    results.write_text(json.dumps(data))
    assert docs_tables.tables(check=False, root=tmp_path) == 0
    assert docs_tables.tables(check=True, root=tmp_path) == 0
    assert "| 1 | 2 |" in (tmp_path / "README.md").read_text()
    data["tables"]["demo"]["rows"] = [["1", "3"]]
    results.write_text(json.dumps(data))
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert docs_tables.tables(check=True, root=tmp_path) == 1
    assert "README.md: table results:demo differs from docs/results/demo.json" in err.getvalue()


def test_the_module_runs_alone():
    out = subprocess.run(
        [sys.executable, "-m", "tools.cli.docs_tables", "tables", "--check"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
