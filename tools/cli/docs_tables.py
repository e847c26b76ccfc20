"""`hasten docs tables [--check]`: every published results table, rendered from its results file.

A results table in README.md or docs/*.md sits between two markers and is never typed by hand:

    <!-- results:NAME -->
    | ... the table, then one line naming the command, commit, machine and date ... |
    <!-- /results:NAME -->

NAME is `FILE/TABLE`: table TABLE of docs/results/FILE.json (`FILE` alone when the file holds one
table). A results file is small JSON:

    {"command": "the command that measured it", "commit": "abc1234", "machine": "...", "date": "YYYY-MM-DD",
     "tables": {"TABLE": {"columns": [...], "rows": [[...], ...]}}}

`command` may be a list (the commands in order: a run, then the study that tabulates it), and a
table may carry its own provenance fields (a table of a study measured at another commit). Cells are
written as they are printed (strings, or numbers). `<!-- generated:NAME -->` ... holds a table that
code makes instead of a file (GENERATED: the rig profiles' parameters, core.sim.profile).

`tables` rewrites what is between the markers; `tables --check` writes nothing and exits 1, naming
each document, table and results file that differ (tests/test_docs_results.py runs it). Also
`python -m tools.cli.docs_tables tables [--check]`, without the rest of the CLI.
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"
PROVENANCE = ("command", "commit", "machine", "date")
# Tables that code makes: name -> (module, function returning the markdown table).
GENERATED = {"profile": ("core.sim.profile", "profile_table_md")}
MARK = re.compile(r"^<!-- (results|generated):([\w./-]+) -->\n(.*?)^<!-- /\1:\2 -->$", re.S | re.M)


def documents(root: Path = ROOT) -> list[Path]:
    """README.md and every page under docs/."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def load_results(results: Path = RESULTS) -> dict[str, dict]:
    """{file stem: its object} for every docs/results/*.json."""
    return {p.stem: json.loads(p.read_text()) for p in sorted(results.glob("*.json"))}


def table_names(results: dict[str, dict]) -> list[str]:
    """Every table's NAME, as markers write it."""
    names = []
    for stem, data in results.items():
        tables = data.get("tables", {})
        names += [stem] if len(tables) == 1 else [f"{stem}/{t}" for t in tables]
    return names


def resolve(name: str, results: dict[str, dict]) -> tuple[dict, dict]:
    """(the results file's object, the table's object) for a marker's NAME; KeyError naming what is missing."""
    stem, _, table = name.partition("/")
    if stem not in results:
        raise KeyError(f"results:{name}: no docs/results/{stem}.json")
    tables = results[stem].get("tables", {})
    if not table:
        if len(tables) != 1:
            raise KeyError(f"results:{name}: docs/results/{stem}.json holds {len(tables)} tables: name one ({', '.join(tables)})")
        table = next(iter(tables))
    if table not in tables:
        raise KeyError(f"results:{name}: docs/results/{stem}.json has no table {table!r} (has: {', '.join(tables)})")
    return results[stem], tables[table]


def _cell(value) -> str:
    return str(value).replace("\n", " ").replace("|", "\\|")


def commands(command: str | list[str]) -> str:
    """The command (or the commands, in order) as the provenance line names them."""
    return ", then ".join(f"`{c}`" for c in ([command] if isinstance(command, str) else command))


def render_table(data: dict, table: dict, stem: str) -> str:
    """The markdown table and its provenance line."""
    columns = table["columns"]
    lines = ["| " + " | ".join(_cell(c) for c in columns) + " |", "|" + "---|" * len(columns)]
    for row in table["rows"]:
        if len(row) != len(columns):
            raise ValueError(f"docs/results/{stem}.json: a row of {len(row)} cells under {len(columns)} columns: {row}")
        lines.append("| " + " | ".join(_cell(c) for c in row) + " |")
    p = {k: table.get(k, data[k]) for k in PROVENANCE}
    lines += [
        "",
        f"*Measured by {commands(p['command'])} at commit {p['commit']}, {p['date']}, on a {p['machine']};"
        f" file: [docs/results/{stem}.json](results/{stem}.json).*",
    ]
    return "\n".join(lines) + "\n"


def render(kind: str, name: str, results: dict[str, dict], readme: bool = False) -> str:
    """What belongs between the markers of `kind:name` (blank lines around it, so that markdown
    sees the table as a block of its own)."""
    if kind == "generated":
        if name not in GENERATED:
            raise KeyError(f"generated:{name}: not one of {', '.join(GENERATED)}")
        module, function = GENERATED[name]
        text = getattr(importlib.import_module(module), function)().rstrip("\n") + "\n"
    else:
        data, table = resolve(name, results)
        text = render_table(data, table, name.partition("/")[0])
        if readme:
            text = text.replace("](results/", "](docs/results/")
    return "\n" + text + "\n"


def blocks(text: str) -> list[tuple[str, str, str]]:
    """(kind, name, body) of every marked table of a document."""
    return [(m[1], m[2], m[3]) for m in MARK.finditer(text)]


def update(text: str, results: dict[str, dict], readme: bool = False) -> tuple[str, list[str]]:
    """The document with every marked table rendered, and the names of those that differed."""
    differ: list[str] = []

    def one(m: re.Match) -> str:
        body = render(m[1], m[2], results, readme)
        if body != m[3]:
            differ.append(f"{m[1]}:{m[2]}")
        return f"<!-- {m[1]}:{m[2]} -->\n{body}<!-- /{m[1]}:{m[2]} -->"

    return MARK.sub(one, text), differ


def tables(check: bool, root: Path = ROOT) -> int:
    results = load_results(root / "docs" / "results")
    failed = 0
    for doc in documents(root):
        text = doc.read_text()
        try:
            new, differ = update(text, results, readme=doc.name == "README.md" and doc.parent == root)
        except (KeyError, ValueError) as exc:
            print(f"{doc.relative_to(root)}: {exc.args[0]}", file=sys.stderr)
            failed += 1
            continue
        for name in differ:
            stem = name.split(":", 1)[1].partition("/")[0]
            source = f"docs/results/{stem}.json" if name.startswith("results:") else "the code that makes it"
            verb = "differs from" if check else "rendered from"
            print(f"{doc.relative_to(root)}: table {name} {verb} {source}", file=sys.stderr)
        if differ and check:
            failed += 1
        elif differ:
            doc.write_text(new)
    return 1 if failed else 0


def cmd_tables(args: argparse.Namespace) -> int:
    return tables(args.check)


def _add_tables(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tables", help="render every results table of the docs from docs/results/*.json")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 naming each table that differs from its file")
    p.set_defaults(func=cmd_tables)


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """`hasten docs tables [--check]`."""
    docs = subparsers.add_parser("docs", help="the docs' results tables, rendered from docs/results (hasten docs tables)")
    _add_tables(docs.add_subparsers(dest="docs_command", required=True))
    return docs


def add_parsers(sub: argparse._SubParsersAction, json_help: str = "") -> None:
    """The same, in the form tools/cli/main.py's command groups have."""
    add_parser(sub)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.cli.docs_tables", description=__doc__.split("\n")[0])
    _add_tables(parser.add_subparsers(dest="docs_command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
