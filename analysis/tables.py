"""The README's tables (and docs/results.md's), generated from the code: ``python -m
analysis.tables`` (``make tables``).

Each generated table sits in its page between a ``<!-- NAME:begin ... -->`` line and a
``<!-- NAME:end -->`` line; ``TABLES`` maps each NAME to the function that writes its
Markdown, ``PAGES`` each page to the NAMEs it holds. Adding a table is one function and one
entry in each, and its two marker lines in the page. ``--check`` changes nothing and exits
1 where a page is out of date (tests/test_tables.py does the same).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from envs.errors import UserError
from envs.io import atomic_write_text
from envs.runs import parse_args, run_cli

if TYPE_CHECKING:
    from analysis.agent_spec import AgentSpec

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
RESULTS_PAGE = REPO / "docs" / "results.md"


def _cell(text: str) -> str:
    """Text made safe for one Markdown table cell."""
    return text.replace("|", "\\|").replace("\n", " ")


def _repo_path(path: Path) -> str:
    """A shipped file's path relative to the repository (as given if outside it)."""
    try:
        return path.resolve().relative_to(REPO).as_posix()
    except ValueError:
        return path.as_posix()


def agents_table(specs: Iterable[AgentSpec] | None = None) -> str:
    """The agent registry (``analysis.agents.AGENTS``, or ``specs``: outside agents' rows
    too): what each agent is, what it is told at run time and of the task's configuration,
    what structure of the task is written into it, what was chosen on dev scenes, and its
    shipped checkpoint on the paper level."""
    from analysis.agents import AGENTS, Kind

    rows = [
        "| name | what it is | told (besides each view and its pose) | written in "
        "| chosen on dev | checkpoint |",
        "|---|---|---|---|---|---|",
    ]
    for spec in AGENTS.values() if specs is None else specs:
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


HELDOUT = REPO / "docs" / "results"
"""Where ``python -m analysis.heldout`` writes the test split's result files."""


def _heldout() -> tuple[Any, Any]:
    import pandas as pd

    summary = pd.read_csv(HELDOUT / "heldout_summary.csv")
    paired = pd.read_csv(HELDOUT / "heldout_paired.csv")
    return summary, paired


def _seed_spread(row: Any) -> str:
    """`` ±SD/k``: the SD of the mean steps across an agent's k policy seeds (none: "")."""
    if row is None:
        return ""
    return f" ±{row.sd_steps_across_seeds:.2f}/{len(str(row.policy_seeds).split())}"


def heldout_table() -> str:
    """Mean steps on every level's 300 test scenes, with the 95% CI and the expected regret
    (``docs/results/heldout_summary.csv``, made by ``analysis.heldout``)."""
    import pandas as pd

    from analysis.agents import failure_reason, table_order
    from envs.levels import LEVELS

    summary, _ = _heldout()
    levels = [level for level in LEVELS if level in set(summary["level"])]
    cell = {(r.level, r.agent): r for r in summary.itertuples()}
    seeds = HELDOUT / "heldout_policy_seeds.csv"
    spread = (
        {(r.level, r.agent): r for r in pd.read_csv(seeds).itertuples()} if seeds.exists() else {}
    )
    rows = [
        "| agent | " + " | ".join(levels) + " |",
        "|---|" + "---:|" * len(levels),
    ]
    failures = []
    for agent in table_order(summary["agent"]):
        cells = []
        for level in levels:
            r = cell.get((level, agent))
            why = failure_reason(agent, level) if r is not None else ""
            if why:
                failures.append(f"`{agent}` fails `{level}`: {why}")
            cells.append(
                ""
                if r is None
                else f"{r.mean_steps:.2f} [{r.ci_low:.2f}, {r.ci_high:.2f}]"
                + ("" if pd.isna(r.expected_regret) else f" ({r.expected_regret:.2f})")
                + _seed_spread(spread.get((level, agent)))
                + (" †" if why else "")
            )
        rows.append(f"| `{agent}` | " + " | ".join(cells) + " |")
    if failures:  # the registry's measured reasons (AgentSpec.failures), after a blank line
        rows += ["", "† " + "; ".join(failures) + "."]
    return "\n".join(rows)


def _names(rows: Any, tost: bool = False) -> str:
    """Agents of ``rows`` (of heldout_paired.csv) with their difference to aif, and with
    ``tost`` the equivalence test's Holm p and power."""
    return (
        ", ".join(
            f"`{r.agent}` ({r.mean_diff:+.2f}"
            + (f", TOST p {r.tost_holm_p:.2g}, power {r.tost_power:.2f}" if tost else "")
            + ")"
            for r in rows.itertuples()
        )
        or "none"
    )


def heldout_claims() -> str:
    """The comparative sentences the test split carries, per level: who needs fewer or more
    steps than ``aif`` after Holm's correction at ``ALPHA``, and who is equivalent to it
    (``analysis.stats.equivalent``: a Holm-adjusted TOST within the level's margin, with
    its power). Every other pair is undecided, and said to be."""
    from analysis.stats import ALPHA, equivalent
    from envs.levels import LEVELS

    _, paired = _heldout()
    lines = []
    for level in [lv for lv in LEVELS if lv in set(paired["level"])]:
        mine = paired[paired["level"] == level]
        fewer = mine[(mine["holm_p"] < ALPHA) & (mine["mean_diff"] < 0)]
        more = mine[(mine["holm_p"] < ALPHA) & (mine["mean_diff"] > 0)]
        claims = [
            equivalent(r.tost_holm_p, r.tost_power) and r.Index not in fewer.index.union(more.index)
            for r in mine.itertuples()
        ]
        same = mine[claims]
        decided = fewer.index.union(more.index).union(same.index)
        margin = float(mine["margin"].iloc[0])
        undecided = mine[~mine.index.isin(decided)]

        lines.append(
            f"- **{level}**: fewer steps than `aif`: {_names(fewer)}; more: {_names(more)}; "
            f"equivalent to it (within ±{margin:.2f}, Holm): {_names(same, tost=True)}; "
            f"undecided: {_names(undecided)}."
        )
    return "\n".join(lines)


SEEDS = HELDOUT / "seeds"
"""Where ``python -m analysis.training_seeds`` writes the across-training-seed files."""


def seeds_table() -> str:
    """Per level, on the 300 test scenes: each learned agent shipped with several training
    seeds, the mean over seeds of each seed's mean steps with its t-interval across seeds
    (and the seed count), and each agent that is not trained, its mean with its bootstrap
    interval across scenes; against ``aif``, once it has ``FULL_SEEDS`` and so has the
    other (if trained), the Holm p of a t-test over new training runs and new scenes, and
    "equivalent" where ``analysis.stats.equivalent`` allows it (a Holm-adjusted TOST within
    the level's margin, with its power)
    (``docs/results/seeds/``, made by ``analysis.training_seeds``). A learned agent with
    one seed on a level is blank there: its held-out row stands."""
    import pandas as pd

    from analysis.agents import get_agent, table_order
    from analysis.stats import equivalent
    from analysis.training_seeds import FULL_SEEDS
    from envs.levels import LEVELS

    summary = pd.read_csv(SEEDS / "seeds_summary.csv", dtype={"stuck_seeds": str})
    paired = pd.read_csv(SEEDS / "seeds_paired.csv")
    learned = {a: get_agent(a).learned for a in summary["agent"]}
    agents = [
        a
        for a in table_order(summary["agent"])
        if not learned[a] or (summary[summary["agent"] == a]["n_seeds"] > 1).any()
    ]
    cell = {(r.level, r.agent): r for r in summary.itertuples()}
    versus = {(r.level, r.agent): r for r in paired.itertuples()}
    rows = ["| agent | " + " | ".join(LEVELS) + " |", "|---|" + "---:|" * len(LEVELS)]
    for agent in agents:
        cells = []
        for level in LEVELS:
            r = cell.get((level, agent))
            if r is None or (learned[agent] and r.n_seeds < 2):
                cells.append("")
                continue
            if learned[agent]:
                interval = f"[{r.seed_ci_low:.2f}, {r.seed_ci_high:.2f}] ({r.n_seeds})"
                stuck = str(r.stuck_seeds).split() if isinstance(r.stuck_seeds, str) else []
                if stuck:  # the interval hides the shape: the median and the stuck share too
                    interval += f" median {r.median_of_means:.2f}, {len(stuck)}/{r.n_seeds} stuck"
            else:
                interval = f"[{r.scene_ci_low:.2f}, {r.scene_ci_high:.2f}]"
            text = f"{r.mean_of_means:.2f} {interval}"
            v = versus.get((level, agent))
            aif = cell.get((level, "aif"))
            full = aif is not None and aif.n_seeds >= FULL_SEEDS
            if v is not None and full and (not learned[agent] or r.n_seeds >= FULL_SEEDS):
                text += f" p {v.two_way_holm_p:.2g}"  # fewer seeds: no claim
                if equivalent(v.two_way_tost_holm_p, v.two_way_tost_power):
                    text += ", equivalent"
            cells.append(text)
        rows.append(f"| `{agent}` | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def headline() -> str:
    """The README's one-sentence finding, from the across-seed comparisons against ``aif``
    (``seeds_paired.csv``: Holm p of the two-way test, ``mean_diff`` = the agent's steps
    minus ``aif``'s)."""
    import pandas as pd

    from envs.levels import LEVELS

    paired = pd.read_csv(SEEDS / "seeds_paired.csv")
    versus = {(r.level, r.agent): r for r in paired.itertuples()}

    def levels_where(agent: str, aif_fewer: bool) -> list[str]:
        found = []
        for level in LEVELS:
            v = versus.get((level, agent))
            if v is not None and v.two_way_holm_p < 0.05 and (v.mean_diff > 0) == aif_fewer:
                found.append(level)
        return found

    def count(levels: list[str]) -> str:
        return f"{len(levels)} of {len(LEVELS)} levels" + (
            f" ({', '.join(levels)})" if levels else ""
        )

    return (
        "**Finding.** Over five training seeds on 300 test scenes a level, the learned `aif` "
        f"takes fewer steps than `ppo` on {count(levels_where('ppo', True))}, and more than the "
        f"limit `bayes` on {count(levels_where('bayes', False))}; the hand-specified "
        f"`aif-pymdp` takes fewer than `aif` on {count(levels_where('aif-pymdp', False))}; "
        "each at Holm p < 0.05 (the across-seed table below)."
    )


def splits_table() -> str:
    """The scene splits (``envs.splits``): seeds, count and use."""
    from envs.splits import SPLIT_USES, SPLITS

    rows = ["| split | seeds | scenes | use |", "|---|---|---:|---|"]
    for name, seeds in SPLITS.items():
        rows.append(
            f"| `{name}` | {seeds.start}-{seeds.stop - 1} | {len(seeds):,} | {SPLIT_USES[name]} |"
        )
    return "\n".join(rows)


TABLES: dict[str, Callable[[], str]] = {
    "headline": headline,
    "splits": splits_table,
    "agents": agents_table,
    "heldout": heldout_table,
    "heldout-claims": heldout_claims,
    "seeds": seeds_table,
}
"""Every generated table, by the name its markers carry."""

PAGES: dict[Path, tuple[str, ...]] = {
    README: ("headline", "agents", "heldout", "seeds"),
    RESULTS_PAGE: ("heldout-claims",),
    REPO / "docs" / "task.md": ("splits",),  # seed 0's sentences: the README leads with the seeds'
}
"""Each page with generated tables, and the tables it holds."""


def render(text: str, tables: Mapping[str, Callable[[], str]] | None = None) -> str:
    """``text`` with every table of ``tables`` (default: the README's) regenerated between
    its markers.

    Raises ValueError when a table's markers are missing, repeated or out of order."""
    if tables is None:
        tables = {name: TABLES[name] for name in PAGES[README]}
    for name, make in tables.items():
        begin = re.compile(rf"^<!-- {re.escape(name)}:begin\b.*-->\n", re.MULTILINE)
        end = re.compile(rf"^<!-- {re.escape(name)}:end -->$", re.MULTILINE)
        starts, ends = list(begin.finditer(text)), list(end.finditer(text))
        if len(starts) != 1 or len(ends) != 1 or ends[0].start() < starts[0].end():
            raise UserError(
                f"the {name!r} table needs one '<!-- {name}:begin -->' line and, after it, "
                f"one '<!-- {name}:end -->' line (found {len(starts)} and {len(ends)})"
            )
        text = text[: starts[0].end()] + make().rstrip("\n") + "\n" + text[ends[0].start() :]
    return text


@dataclass
class TablesArgs:
    """Regenerate every generated table between its markers."""

    readme: Path | None = None
    """Update this file's README tables only (default: every page of PAGES)."""
    check: bool = False
    """Change nothing; exit 1 if a table is out of date."""


def main(argv: list[str] | None = None) -> int:
    args = parse_args(TablesArgs, argv, "analysis.tables")
    pages = {args.readme: PAGES[README]} if args.readme is not None else PAGES
    stale = 0
    for page, names in pages.items():
        text = page.read_text()
        try:
            new = render(text, {name: TABLES[name] for name in names})
        except ValueError as exc:
            raise UserError(f"{page}: {exc}") from None
        if new == text:
            continue
        stale += 1
        if args.check:
            print(f"{page}: tables out of date; run python -m analysis.tables")
        else:
            atomic_write_text(page, new)
            print(f"{page}: tables updated ({', '.join(names)})")
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    run_cli(main)
