"""Summary statistics of episodes: bootstrap intervals, paired tests, the table."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats

from analysis.agents import AGENTS, PAPER_STEPS

SUMMARY_COLUMNS = [
    "agent",
    "n",
    "mean_steps",
    "median_steps",
    "ci_low",
    "ci_high",
    "success_rate",
    "mean_travel_m",
    "paper_steps",
    "regret",
]


def bootstrap_ci(
    values: np.ndarray, seed: int = 0, resamples: int = 10_000, level: float = 0.95
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (seeded, so tables are reproducible)."""
    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = rng.choice(values, size=(resamples, len(values)), replace=True).mean(axis=1)
    alpha = (1 - level) / 2
    return float(np.quantile(means, alpha)), float(np.quantile(means, 1 - alpha))


def summarise(episodes: pd.DataFrame, seed: int = 0, paper_level: bool = True) -> pd.DataFrame:
    """One row per agent, in the canonical agent order. Failures count with their step limit.

    ``regret``: mean steps minus those of ``bayes`` (the level's limit), when it ran on the
    same scenes; ``paper_steps`` only on the paper level (the paper has no other levels).
    """
    rows = []
    limit = float("nan")
    if "bayes" in set(episodes["agent"]):
        limit = float(episodes[episodes["agent"] == "bayes"]["steps"].mean())
    order = [a for a in AGENTS if a in set(episodes["agent"])]
    for agent in order:
        ep = episodes[episodes["agent"] == agent]
        steps = ep["steps"].to_numpy(dtype=float)
        low, high = bootstrap_ci(steps, seed)
        rows.append(
            dict(
                agent=agent,
                n=len(ep),
                mean_steps=steps.mean(),
                median_steps=float(np.median(steps)),
                ci_low=low,
                ci_high=high,
                success_rate=float(ep["success"].astype(bool).mean()),
                mean_travel_m=float(ep["travel_m"].mean()),
                paper_steps=PAPER_STEPS.get(agent, float("nan")) if paper_level else float("nan"),
                regret=steps.mean() - limit,
            )
        )
    return pd.DataFrame(rows, columns=SUMMARY_COLUMNS)


def paired_against(episodes: pd.DataFrame, reference: str = "aif") -> pd.DataFrame:
    """Wilcoxon signed-rank test of each agent's steps against ``reference`` on shared scenes."""
    if reference not in set(episodes["agent"]):
        return pd.DataFrame(columns=["agent", "n_pairs", "mean_diff", "wilcoxon_p"])
    ref = episodes[episodes["agent"] == reference].set_index("scene_seed")["steps"]
    rows = []
    for agent in [a for a in AGENTS if a in set(episodes["agent"]) and a != reference]:
        other = episodes[episodes["agent"] == agent].set_index("scene_seed")["steps"]
        shared = ref.index.intersection(other.index)
        diff = (other.loc[shared] - ref.loc[shared]).to_numpy(dtype=float)
        p = float("nan")
        if len(diff) and np.any(diff != 0):
            p = float(stats.wilcoxon(diff, zero_method="wilcox").pvalue)
        elif len(diff):
            p = 1.0
        rows.append(
            dict(
                agent=agent,
                n_pairs=len(shared),
                mean_diff=float(diff.mean()) if len(diff) else float("nan"),
                wilcoxon_p=p,
            )
        )
    return pd.DataFrame(rows)


def markdown_table(summary: pd.DataFrame, paired: pd.DataFrame, caption: str) -> str:
    """The comparison table as Markdown, with an honest caption."""
    lines = [
        "| agent | n | mean steps | median | 95% CI (mean) | success | travel (m) | paper | regret | vs aif: mean diff | Wilcoxon p |",
        "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    pair = paired.set_index("agent") if len(paired) else None
    for r in summary.itertuples():
        paper = "" if np.isnan(r.paper_steps) else f"{r.paper_steps:g}"
        regret = "" if np.isnan(r.regret) else f"{r.regret:+.2f}"
        if pair is not None and r.agent in pair.index:
            d, p = pair.loc[r.agent, "mean_diff"], pair.loc[r.agent, "wilcoxon_p"]
            diff, pval = f"{d:+.2f}", f"{p:.2g}"
        else:
            diff, pval = "", ""
        lines.append(
            f"| {r.agent} | {r.n} | {r.mean_steps:.2f} | {r.median_steps:g} | [{r.ci_low:.2f}, {r.ci_high:.2f}] | "
            f"{r.success_rate:.0%} | {r.mean_travel_m:.2f} | {paper} | {regret} | {diff} | {pval} |"
        )
    return "\n".join(lines) + "\n\n" + caption + "\n"
