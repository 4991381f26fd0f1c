"""Summary statistics of episodes: bootstrap intervals, paired tests, the table."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pandas as pd
from scipy import stats

from analysis.agents import AGENTS, PAPER_STEPS, Told, table_order
from analysis.regret import Limit, expected_regrets, limit_expected_steps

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
    "expected_regret",
    "expected_regret_ci_low",
    "expected_regret_ci_high",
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


def reads_the_goal(agent: str) -> bool:
    """Whether ``agent`` is told the goal pose (``oracle``): its choices then depend on
    what the belief does not know, so summing their gaps under that belief measures
    nothing (its one step to the goal "costs" the prior's bad odds); expected regret is
    left blank for it."""
    spec = AGENTS.get(agent)  # the registry's: an outside name is not imported here
    return spec is not None and Told.GOAL in spec.told


def summarise(
    episodes: pd.DataFrame, seed: int = 0, paper_level: bool = True, limit: Limit | None = None
) -> pd.DataFrame:
    """One row per agent, in the canonical agent order. Failures count with their step limit.

    With the level's ``limit`` (``analysis.regret``): ``regret`` is mean steps minus
    ``bayes``'s expected steps on the same scenes, and ``expected_regret`` the mean (with a
    bootstrap interval) of each episode's summed decision gaps, free of scene luck; without
    it both are NaN; ``expected_regret`` is NaN too for an agent told the goal
    (``reads_the_goal``). ``paper_steps`` only on the paper level (the paper has no other levels).
    """
    rows = []
    order = table_order(episodes["agent"])
    for agent in order:
        ep = episodes[episodes["agent"] == agent]
        steps = ep["steps"].to_numpy(dtype=float)
        low, high = bootstrap_ci(steps, seed)
        regret = gaps_mean = gaps_low = gaps_high = float("nan")
        if limit is not None:
            optimum = limit_expected_steps(limit, ep["scene_seed"].astype(int))
            regret = float(steps.mean() - optimum.mean())
        if limit is not None and not reads_the_goal(agent):
            # a column made earlier (analysis.records carry it) saves recomputing the gaps
            gaps = (
                ep["expected_regret"].to_numpy(dtype=float)
                if "expected_regret" in ep
                else expected_regrets(ep, limit)
            )
            gaps_mean = float(gaps.mean())
            gaps_low, gaps_high = bootstrap_ci(gaps, seed)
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
                regret=regret,
                expected_regret=gaps_mean,
                expected_regret_ci_low=gaps_low,
                expected_regret_ci_high=gaps_high,
            )
        )
    return pd.DataFrame(rows, columns=SUMMARY_COLUMNS)


EQUIVALENCE_FRACTION = 0.1
"""The margin of "equivalent", fixed before the tables were regenerated with it (issue #46):
two agents are called equivalent on a level only when their mean steps differ by less than
a tenth of ``bayes``'s expected steps on the same scenes (``equivalence_margin``: 0.29 on
paper and lookalike, 0.43 on large, 0.20 on zoom). A tenth of the limit is what the
suite's goals are written in ("a tenth of ``bayes``'s expected steps"), scales with how
hard the level is, and is below what any agent's design change in the log has moved
(0.5 steps, the old fixed margin, let a 0.3-step gap to the limit pass as "level")."""

ALPHA = 0.05
"""The family-wise error rate of every test, difference and equivalence alike."""

POWER_TO_CLAIM = 0.8
"""An equivalence is claimed only where its test had at least this power (``tost_power``)
to call two agents of equal expected steps equivalent."""


def equivalence_margin(limit: Limit, scene_seeds: Iterable[int]) -> float:
    """The level's equivalence margin on ``scene_seeds``: ``EQUIVALENCE_FRACTION`` of
    ``bayes``'s mean expected steps there (``analysis.regret.limit_expected_steps``)."""
    return EQUIVALENCE_FRACTION * float(limit_expected_steps(limit, scene_seeds).mean())


def tost_power(margin: float, se: float, dof: float, alpha: float = ALPHA) -> float:
    """Power of a TOST at level ``alpha`` within ±``margin`` when the true difference is 0,
    for an estimate with standard error ``se`` on a t reference with ``dof`` degrees of
    freedom: both one-sided tests reject when |estimate| < margin - t(1 - alpha) se, so
    the power is 2 T(margin / se - t(1 - alpha)) - 1 (0 where that is negative; the SE
    taken as known). 1 where nothing varies (the difference is exact); NaN where nothing
    was estimated."""
    if se == 0:  # nothing varies: the difference is exact, and so is the test
        return 1.0
    if not np.isfinite(se) or se < 0 or not dof > 0:
        return float("nan")
    shift = margin / se - float(stats.t.ppf(1 - alpha, dof))
    return float(max(0.0, 2 * stats.t.cdf(shift, dof) - 1))


def equivalent(tost_holm_p: float, power: float) -> bool:
    """Whether a row may say "equivalent": its Holm-adjusted TOST p below ``ALPHA`` and its
    power (at the Bonferroni level, a lower bound of Holm's) at least ``POWER_TO_CLAIM``."""
    return bool(tost_holm_p < ALPHA and power >= POWER_TO_CLAIM)


PAIRED_COLUMNS = [
    "agent",
    "n_pairs",
    "mean_diff",
    "wilcoxon_p",
    "holm_p",
    "margin",
    "tost_p",
    "tost_holm_p",
    "tost_power",
]


def holm(p_values: np.ndarray) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error control; NaN entries ignored).

    Sort the m p-values ascending; the k-th smallest (k = 0..m-1) is multiplied by
    ``m - k``, made non-decreasing along the order, and capped at 1.
    """
    p = np.asarray(p_values, dtype=float)
    adjusted = np.full_like(p, np.nan)
    finite = np.flatnonzero(~np.isnan(p))
    if len(finite) == 0:
        return adjusted
    order = finite[np.argsort(p[finite], kind="stable")]
    m = len(order)
    scaled = np.maximum.accumulate((m - np.arange(m)) * p[order])
    adjusted[order] = np.minimum(scaled, 1.0)
    return adjusted


def tost_p(diff: np.ndarray, margin: float) -> float:
    """p-value of a paired two one-sided t-test (TOST) that the mean of ``diff`` lies
    within (-margin, +margin): the larger of the two one-sided p-values. Small means
    "equivalent within the margin"; a difference that never varies is decided exactly."""
    d = np.asarray(diff, dtype=float)
    if len(d) < 2:
        return float("nan")
    if np.all(d == d[0]):
        return 0.0 if abs(d[0]) < margin else 1.0
    se = d.std(ddof=1) / np.sqrt(len(d))
    df = len(d) - 1
    p_above_lower = stats.t.sf((d.mean() + margin) / se, df)  # H0: mean <= -margin
    p_below_upper = stats.t.cdf((d.mean() - margin) / se, df)  # H0: mean >= +margin
    return float(max(p_above_lower, p_below_upper))


def paired_against(
    episodes: pd.DataFrame, reference: str = "aif", *, margin: float
) -> pd.DataFrame:
    """Each agent's steps against ``reference``'s on shared scenes: the mean difference,
    a Wilcoxon signed-rank p, its Holm adjustment over the family of every agent of the
    table against the reference, and a paired TOST p of equivalence within ``margin``
    (``equivalence_margin``), Holm-adjusted over the same family, with its power at the
    Bonferroni level (``tost_power``)."""
    if reference not in set(episodes["agent"]):
        return pd.DataFrame(columns=PAIRED_COLUMNS)
    ref = episodes[episodes["agent"] == reference].set_index("scene_seed")["steps"]
    rows, spread = [], []
    for agent in [a for a in table_order(episodes["agent"]) if a != reference]:
        other = episodes[episodes["agent"] == agent].set_index("scene_seed")["steps"]
        shared = ref.index.intersection(other.index)
        diff = (other.loc[shared] - ref.loc[shared]).to_numpy(dtype=float)
        p = float("nan")
        if len(diff) and np.any(diff != 0):
            p = float(stats.wilcoxon(diff, zero_method="wilcox").pvalue)
        elif len(diff):
            p = 1.0
        spread.append(
            (diff.std(ddof=1) / np.sqrt(len(diff)), len(diff) - 1)
            if len(diff) > 1
            else (float("nan"), 0)
        )
        rows.append(
            dict(
                agent=agent,
                n_pairs=len(shared),
                mean_diff=float(diff.mean()) if len(diff) else float("nan"),
                wilcoxon_p=p,
                margin=margin,
                tost_p=tost_p(diff, margin),
            )
        )
    paired = pd.DataFrame(rows, columns=[c for c in PAIRED_COLUMNS if c in rows[0]] if rows else [])
    if paired.empty:
        return pd.DataFrame(columns=PAIRED_COLUMNS)
    paired["holm_p"] = holm(paired["wilcoxon_p"].to_numpy(dtype=float))
    paired["tost_holm_p"] = holm(paired["tost_p"].to_numpy(dtype=float))
    family = len(paired)
    paired["tost_power"] = [tost_power(margin, se, dof, ALPHA / family) for se, dof in spread]
    return paired[PAIRED_COLUMNS]


def equivalence_cell(tost_holm_p: float, power: float) -> str:
    """The TOST's cell: its Holm p and power, and "equivalent" where ``equivalent``."""
    if np.isnan(tost_holm_p):
        return ""
    power_text = "" if np.isnan(power) else f", power {power:.2f}"
    claim = ", equivalent" if equivalent(tost_holm_p, power) else ""
    return f"{tost_holm_p:.2g}{power_text}{claim}"


def markdown_table(summary: pd.DataFrame, paired: pd.DataFrame, caption: str) -> str:
    """The comparison table as Markdown, with an honest caption (the family the Holm
    column corrects over is every agent of the table against aif: say so in ``caption``)."""
    within = f" within ±{paired['margin'].iloc[0]:.2f}" if len(paired) else ""
    lines = [
        "| agent | n | mean steps | median | 95% CI (mean) | success | travel (m) | paper | regret "
        "| expected regret [95% CI] "
        f"| vs aif: mean diff | Wilcoxon p | p (Holm) | TOST{within}: p (Holm), power |",
        "|---|---:|---:|---:|---|---:|---:|---:|---:|---|---:|---:|---:|---|",
    ]
    pair = paired.set_index("agent") if len(paired) else None
    for r in summary.itertuples():
        paper = "" if np.isnan(r.paper_steps) else f"{r.paper_steps:g}"
        regret = "" if np.isnan(r.regret) else f"{r.regret:+.2f}"
        gaps = (
            ""
            if np.isnan(r.expected_regret)
            else f"{r.expected_regret:.2f} [{r.expected_regret_ci_low:.2f}, {r.expected_regret_ci_high:.2f}]"
        )
        if pair is not None and r.agent in pair.index:
            v = pair.loc[r.agent]
            tost = equivalence_cell(float(v["tost_holm_p"]), float(v["tost_power"]))
            diff = f"{v['mean_diff']:+.2f}"
            pval = f"{v['wilcoxon_p']:.2g} | {v['holm_p']:.2g} | {tost}"
        else:
            diff, pval = "", " | | "
        lines.append(
            f"| {r.agent} | {r.n} | {r.mean_steps:.2f} | {r.median_steps:g} | [{r.ci_low:.2f}, {r.ci_high:.2f}] | "
            f"{r.success_rate:.0%} | {r.mean_travel_m:.2f} | {paper} | {regret} | {gaps} | {diff} | {pval} |"
        )
    return "\n".join(lines) + "\n\n" + caption + "\n"


TOST_CAPTION = (
    "'TOST': paired two one-sided t-tests that the mean difference lies within the margin, "
    "a tenth of bayes's expected steps on these scenes (fixed before the tables were made), "
    "Holm-adjusted over the same family; 'power': its chance to call an agent of equal "
    "expected steps equivalent, at the Bonferroni level (a lower bound of Holm's); "
    "'equivalent' only where the adjusted p is below 0.05 and the power at least 0.8."
)
"""The TOST columns' caption, shared by every table that has them."""
