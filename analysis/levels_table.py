"""One compact table across the task levels, from each level's comparison.

    python -m analysis.levels_table            # reads results/<level>/validation/, prints Markdown
    python -m analysis.levels_table --out docs/levels_table.md

Each cell is an agent's mean steps on a level's 30 validation scenes and, in brackets,
its regret (mean steps minus ``bayes``'s on the same scenes). Empty: the agent does not
run on that level (no checkpoint there). Below it, each learned agent and the template
heuristic against ``aif`` with the paired Wilcoxon test, per level.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from analysis.agents import table_order
from analysis.regret import Limit
from analysis.stats import equivalence_margin, paired_against
from envs.errors import UserError
from envs.io import atomic_write_text
from envs.levels import LEVELS, results_dir
from envs.runs import parse_args, run_cli


def load(root: Path = Path(".")) -> tuple[pd.DataFrame, dict[str, pd.DataFrame]]:
    """(mean steps per agent x level, per-level episodes) from the levels' result folders."""
    means: dict[str, pd.Series] = {}
    episodes: dict[str, pd.DataFrame] = {}
    for level in LEVELS:
        path = root / results_dir(level) / "episodes.csv"
        if not path.exists():
            continue
        ep = pd.read_csv(path)
        episodes[level] = ep
        means[level] = ep.groupby("agent")["steps"].mean()
    table = pd.DataFrame(means)
    order = table_order(table.index)
    return table.loc[order], episodes


def markdown(table: pd.DataFrame, episodes: dict[str, pd.DataFrame]) -> str:
    """The table as Markdown with its caption, and the paired tests against ``aif``."""
    levels = list(table.columns)
    lines = ["| agent | " + " | ".join(levels) + " |", "|---|" + "---:|" * len(levels)]
    for agent, row in table.iterrows():
        cells = []
        for level in levels:
            value = row[level]
            if pd.isna(value):
                cells.append("")
                continue
            limit = table.loc["bayes", level] if "bayes" in table.index else float("nan")
            regret = "" if agent == "bayes" or pd.isna(limit) else f" ({value - limit:+.2f})"
            cells.append(f"{value:.2f}{regret}")
        lines.append(f"| {agent} | " + " | ".join(cells) + " |")
    tests = []
    for level, ep in episodes.items():
        margin = equivalence_margin(Limit.of_level(level), ep["scene_seed"].astype(int).unique())
        paired = paired_against(ep, "aif", margin=margin)
        for r in paired.itertuples():
            if r.agent in ("heuristic", "heuristic-template", "ppo", "bayes"):
                tests.append(
                    f"{level}: {r.agent} {r.mean_diff:+.2f} steps vs aif (p {r.wilcoxon_p:.2g})"
                )
    caption = (
        "Mean steps-to-goal on each level's 30 validation scenes (`make compare`, from the view "
        "bank: the same episodes as live; `make compare-levels`, live rendering); in brackets the "
        "regret, mean steps minus `bayes`'s (perfect "
        "perception of each view's footprint, Bayes-optimal plan: exact on paper, lookalike and "
        "zoom, depth-2 expectimax on large). Empty: no checkpoint on that level. Failures count "
        "as 50 steps."
    )
    return (
        "\n".join(lines)
        + "\n\n"
        + caption
        + "\n\nPaired Wilcoxon tests against `aif`: "
        + ("; ".join(tests) or "none (aif ran on no level)")
        + ".\n"
    )


@dataclass
class LevelsTableArgs:
    """The 30 validation scenes' compact table of every level."""

    out: Path | None = None
    """Also write the Markdown here."""


def main(argv: list[str] | None = None) -> None:
    args = parse_args(LevelsTableArgs, argv, "analysis.levels_table")
    table, episodes = load()
    if table.empty:
        raise UserError(
            "error: no results/<level>/validation/episodes.csv yet; run make compare-levels"
        )
    text = markdown(table, episodes)
    print(text)
    if args.out is not None:
        atomic_write_text(args.out, text)
        print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    run_cli(main)
