"""Each learned agent's training seeds one by one, and which of them are stuck (issue #46).

A t-interval over five seed means hides a seed that is stuck: on ``zoom`` one of ``aif``'s
seeds never looks from above, and its mean sits apart from the other four. ``stuck_reason``
names such a seed by a rule fixed in the issue, before it was applied: a seed is stuck
where its expected regret is more than ``STUCK_FACTOR`` times the median seed's on that
level, or where, on a level with high poses, it never opens from a high pose while the
median seed opens from one in at least half its episodes. The README then shows the
median, the per-seed values and the stuck fraction beside the t-interval.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from analysis.agents import get_agent, table_order
from envs.levels import LEVELS

__all__ = ["STUCK_FACTOR", "per_seed_markdown", "per_seed_table", "stuck_reason", "with_shape"]

RUN = ["level", "agent", "training_seed"]
STUCK_FACTOR = 1.5
"""A seed whose expected regret exceeds this many times the median seed's is stuck (and
by more than 0.05 steps: a median near 0 would make any regret "stuck")."""


def stuck_reason(
    expected_regret: float, median_regret: float, opening_high: float, median_high: float
) -> str:
    """Why one seed is stuck ("" where it is not): ``STUCK_FACTOR``, or never opening high
    where the median seed does (``opening_high`` NaN on levels without high poses)."""
    if expected_regret > STUCK_FACTOR * median_regret and expected_regret > median_regret + 0.05:
        return (
            f"expected regret {expected_regret:.2f} > {STUCK_FACTOR:g} x median {median_regret:.2f}"
        )
    if opening_high == 0 and median_high >= 0.5:
        return f"never opens high (median seed: {median_high:.0%})"
    return ""


def per_seed_table(episodes: pd.DataFrame) -> pd.DataFrame:
    """Each learned agent with several training seeds, one row per (level, agent, seed):
    scenes, mean steps, failures (episodes at the step limit without the goal), mean
    expected regret and, on a level with high poses, the share of episodes whose first
    pose is high (NaN elsewhere)."""
    rows = []
    for (level, agent, seed), mine in episodes.groupby(RUN, sort=False):
        if not get_agent(str(agent)).learned:
            continue
        config = LEVELS[str(level)].config
        first = [int(str(p).split()[0]) for p in mine["poses"]]
        rows.append(
            dict(
                level=level,
                agent=agent,
                training_seed=int(seed),
                n_scenes=len(mine),
                mean_steps=float(mine["steps"].mean()),
                failures=int((~mine["success"].astype(bool)).sum()),
                expected_regret=float(mine["expected_regret"].mean()),
                opening_high=(
                    float(np.mean([config.is_high(p) for p in first]))
                    if config.high_grid
                    else float("nan")
                ),
            )
        )
    table = pd.DataFrame(rows, columns=[*RUN, "n_scenes", "mean_steps", "failures",
                                        "expected_regret", "opening_high"])  # fmt: skip
    several = table.groupby(["level", "agent"])["training_seed"].transform("nunique") > 1
    table = table[several].copy()
    groups = table.groupby(["level", "agent"])
    median_regret = groups["expected_regret"].transform("median")
    median_high = groups["opening_high"].transform("median")
    table["stuck"] = [
        stuck_reason(r, m, h, mh)
        for r, m, h, mh in zip(
            table["expected_regret"], median_regret, table["opening_high"], median_high, strict=True
        )
    ]
    order = {a: i for i, a in enumerate(table_order(table["agent"]))}
    table = table.assign(
        _level=table["level"].map({lv: i for i, lv in enumerate(LEVELS)}),
        _agent=table["agent"].map(order),
    )
    return (
        table.sort_values(["_level", "_agent", "training_seed"])
        .drop(columns=["_level", "_agent"])
        .reset_index(drop=True)
    )


def per_seed_markdown(table: pd.DataFrame) -> str:
    """``per_seed_table`` as Markdown, with its caption."""
    lines = [
        "| level | agent | training seed | scenes | mean steps | failures | expected regret "
        "| opening high | stuck |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in table.itertuples():
        high = "" if pd.isna(r.opening_high) else f"{r.opening_high:.0%}"
        lines.append(
            f"| {r.level} | {r.agent} | {r.training_seed} | {r.n_scenes} | "
            f"{r.mean_steps:.2f} | {r.failures} | {r.expected_regret:.2f} | {high} | {r.stuck} |"
        )
    caption = (
        "Each learned agent with several shipped training seeds, seed by seed, on each "
        "level's test scenes (view bank, policy seed 0; seed 0 is the default checkpoint). "
        "Failures: episodes that ended at the 50-step limit without the goal. Expected "
        "regret: the mean summed decision gaps Q*(b, a) - V*(b) under bayes's programme "
        "(analysis.regret). Opening high: the share of episodes whose first pose is a high "
        "one (levels with high poses only). Stuck: a seed whose expected regret is more than "
        f"{STUCK_FACTOR:g} times the median seed's, or that never opens high where the median "
        "seed does (analysis.per_seed). Made by analysis.training_seeds on "
        f"{time.strftime('%Y-%m-%d')} from result records; the across-seed statistics are "
        "in seeds_<level>.md."
    )
    return "\n".join(lines) + "\n\n" + caption + "\n"


def with_shape(summary: pd.DataFrame, per_seed: pd.DataFrame) -> pd.DataFrame:
    """``summary`` (of ``analysis.seed_stats.across_seeds``) with, per learned agent with
    several seeds, ``median_of_means`` (the median seed's mean steps) and ``stuck_seeds``
    (the stuck seeds, space-separated; "" none, NaN for one seed)."""
    median = per_seed.groupby(["level", "agent"])["mean_steps"].median()
    stuck = (
        per_seed[per_seed["stuck"] != ""]
        .groupby(["level", "agent"])["training_seed"]
        .agg(lambda seeds: " ".join(str(int(s)) for s in sorted(seeds)))
    )
    keys = list(zip(summary["level"], summary["agent"], strict=True))
    out = summary.copy()
    out["median_of_means"] = [median.get(k, np.nan) for k in keys]
    out["stuck_seeds"] = [stuck.get(k, "") if k in median.index else np.nan for k in keys]
    return out
