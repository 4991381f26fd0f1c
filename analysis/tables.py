"""The README's tables, generated from the code: ``python -m analysis.tables`` (``make tables``).

Each generated table sits in README.md between a ``<!-- NAME:begin ... -->`` line and a
``<!-- NAME:end -->`` line; ``TABLES`` maps each NAME to the function that writes its
Markdown. Adding a table is one function and one entry there, and its two marker lines
in the README. ``--check`` changes nothing and exits 1 where the README is out of date
(tests/test_tables.py does the same).
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable, Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"


def _cell(text: str) -> str:
    """Text made safe for one Markdown table cell."""
    return text.replace("|", "\\|").replace("\n", " ")


def _repo_path(path: Path) -> str:
    """A shipped file's path relative to the repository (as given if outside it)."""
    try:
        return path.resolve().relative_to(REPO).as_posix()
    except ValueError:
        return path.as_posix()


def agents_table() -> str:
    """The agent registry (``analysis.agents.AGENTS``): what each agent is, what it is told
    at run time and of the task's configuration, what structure of the task is written into
    it, what was chosen on dev scenes, and its shipped checkpoint on the paper level."""
    from analysis.agents import AGENTS, Kind

    rows = [
        "| name | what it is | told (besides each view and its pose) | written in "
        "| chosen on dev | checkpoint |",
        "|---|---|---|---|---|---|",
    ]
    for spec in AGENTS.values():
        told = ", ".join(item.value for item in spec.told) or "nothing"
        if spec.reads:
            told += "; config: " + ", ".join(fact.value for fact in spec.reads)
        written = "; ".join(f"**{s.kind.value}**: {s.what}" for s in spec.written_in) or "none"
        if spec.checkpoint is not None:
            checkpoint = f"`{_repo_path(spec.checkpoint)}`"
        elif any(s.kind is Kind.LEARNED for s in spec.written_in):
            checkpoint = "the user's"
        else:
            checkpoint = "none"
        cells = (f"`{spec.name}`", spec.summary, told, written, spec.dev_tuned or "no", checkpoint)
        rows.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(rows)


TABLES: dict[str, Callable[[], str]] = {"agents": agents_table}
"""Every generated table, by the name its README markers carry."""


def render(text: str, tables: Mapping[str, Callable[[], str]] = TABLES) -> str:
    """``text`` with every table of ``tables`` regenerated between its markers.

    Raises ValueError when a table's markers are missing, repeated or out of order."""
    for name, make in tables.items():
        begin = re.compile(rf"^<!-- {re.escape(name)}:begin\b.*-->\n", re.MULTILINE)
        end = re.compile(rf"^<!-- {re.escape(name)}:end -->$", re.MULTILINE)
        starts, ends = list(begin.finditer(text)), list(end.finditer(text))
        if len(starts) != 1 or len(ends) != 1 or ends[0].start() < starts[0].end():
            raise ValueError(
                f"the {name!r} table needs one '<!-- {name}:begin -->' line and, after it, "
                f"one '<!-- {name}:end -->' line (found {len(starts)} and {len(ends)})"
            )
        text = text[: starts[0].end()] + make().rstrip("\n") + "\n" + text[ends[0].start() :]
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--readme", type=Path, default=README, help="the file to update")
    parser.add_argument(
        "--check", action="store_true", help="change nothing; exit 1 if a table is out of date"
    )
    args = parser.parse_args(argv)
    text = args.readme.read_text()
    try:
        new = render(text)
    except ValueError as exc:
        raise SystemExit(f"{args.readme}: {exc}") from None
    if args.check:
        if new != text:
            print(f"{args.readme}: tables out of date; run python -m analysis.tables")
            return 1
        return 0
    if new != text:
        args.readme.write_text(new)
        print(f"{args.readme}: tables updated ({', '.join(TABLES)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
