"""Summary statistics of episodes: bootstrap intervals, paired tests, the table."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import NamedTuple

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


EQUIVALENCE_MARGIN_STEPS = 0.5
"""The margin of "level with": two agents are called equivalent only when a paired TOST
shows their mean steps differ by less than this. Half a step is the smallest difference
the suite's claims are about (one look costs one step)."""

PAIRED_COLUMNS = ["agent", "n_pairs", "mean_diff", "wilcoxon_p", "holm_p", "tost_p"]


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


def tost_p(diff: np.ndarray, margin: float = EQUIVALENCE_MARGIN_STEPS) -> float:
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


def paired_against(episodes: pd.DataFrame, reference: str = "aif") -> pd.DataFrame:
    """Each agent's steps against ``reference``'s on shared scenes: the mean difference,
    a Wilcoxon signed-rank p, its Holm adjustment over the family of every agent of the
    table against the reference, and a TOST p of equivalence within
    ``EQUIVALENCE_MARGIN_STEPS``."""
    if reference not in set(episodes["agent"]):
        return pd.DataFrame(columns=PAIRED_COLUMNS)
    ref = episodes[episodes["agent"] == reference].set_index("scene_seed")["steps"]
    rows = []
    for agent in [a for a in table_order(episodes["agent"]) if a != reference]:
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
                tost_p=tost_p(diff),
            )
        )
    paired = pd.DataFrame(rows, columns=[c for c in PAIRED_COLUMNS if c != "holm_p"])
    paired.insert(4, "holm_p", holm(paired["wilcoxon_p"].to_numpy(dtype=float)))
    return paired


def markdown_table(summary: pd.DataFrame, paired: pd.DataFrame, caption: str) -> str:
    """The comparison table as Markdown, with an honest caption (the family the Holm
    column corrects over is every agent of the table against aif: say so in ``caption``)."""
    lines = [
        "| agent | n | mean steps | median | 95% CI (mean) | success | travel (m) | paper | regret "
        "| expected regret [95% CI] "
        f"| vs aif: mean diff | Wilcoxon p | p (Holm) | TOST p (±{EQUIVALENCE_MARGIN_STEPS:g}) |",
        "|---|---:|---:|---:|---|---:|---:|---:|---:|---|---:|---:|---:|---:|",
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
            d, p = pair.loc[r.agent, "mean_diff"], pair.loc[r.agent, "wilcoxon_p"]
            holm_p, tost = pair.loc[r.agent, "holm_p"], pair.loc[r.agent, "tost_p"]
            diff, pval = f"{d:+.2f}", f"{p:.2g} | {holm_p:.2g} | {tost:.2g}"
        else:
            diff, pval = "", " | | "
        lines.append(
            f"| {r.agent} | {r.n} | {r.mean_steps:.2f} | {r.median_steps:g} | [{r.ci_low:.2f}, {r.ci_high:.2f}] | "
            f"{r.success_rate:.0%} | {r.mean_travel_m:.2f} | {paper} | {regret} | {gaps} | {diff} | {pval} |"
        )
    return "\n".join(lines) + "\n\n" + caption + "\n"


# Across training seeds (analysis.sweep). A learned agent's result is a distribution over
# training seeds, not one number: these follow Agarwal et al. (2021, "Deep RL at the edge
# of the statistical precipice", the rliable library) with scipy doing the arithmetic.

SEED_COLUMNS = [
    "level",
    "agent",
    "n_seeds",
    "n_scenes",
    "seed_means",
    "mean_of_means",
    "seed_ci_low",
    "seed_ci_high",
    "scene_ci_low",
    "scene_ci_high",
    "iqm",
    "iqm_ci_low",
    "iqm_ci_high",
]


def seed_interval(seed_means: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """Student-t interval of the mean over training seeds (NaN with fewer than 2 seeds).

    The seeds are the experimental units here: each is one independent training run.
    """
    x = np.asarray(seed_means, dtype=float)
    if len(x) < 2:
        return float("nan"), float("nan")
    if np.all(x == x[0]):  # no spread: scipy would return NaN
        return float(x[0]), float(x[0])
    low, high = stats.t.interval(level, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    return float(low), float(high)


def iqm(values: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% (rliable's robust aggregate)."""
    return float(stats.trim_mean(np.asarray(values, dtype=float), 0.25, axis=None))


def two_way_bootstrap(
    steps: np.ndarray,
    statistic: Callable[[np.ndarray], float],
    seed: int = 0,
    resamples: int = 2_000,
) -> tuple[float, float]:
    """95% percentile interval of ``statistic`` over a (seeds x scenes) array, resampling
    training seeds and scenes with replacement, the same scenes for every seed (they ran the
    same scenes), so the interval covers both a new training run and new scenes.

    rliable's stratified bootstrap keeps the tasks fixed and resamples runs only; with the
    scenes as its tasks, that interval would say nothing about other scenes.
    """
    steps = np.asarray(steps, dtype=float)
    rng = np.random.default_rng(seed)
    n_seeds, n_scenes = steps.shape
    values = np.empty(resamples)
    for b in range(resamples):
        rows = rng.integers(0, n_seeds, n_seeds)
        cols = rng.integers(0, n_scenes, n_scenes)
        values[b] = statistic(steps[np.ix_(rows, cols)])
    return float(np.quantile(values, 0.025)), float(np.quantile(values, 0.975))


def steps_matrix(
    episodes: pd.DataFrame, scenes: list[int] | None = None
) -> tuple[np.ndarray, list[int], list[int]]:
    """One agent's steps as a (training seeds x scenes) array, its seeds in row order and
    its scenes in column order: ``scenes``, or those every seed ran. Agents without
    training are one row. Raises on a repeated (seed, scene) or a named scene a seed lacks."""
    seeds = episodes["training_seed"].astype("Float64").fillna(-1).astype(int)
    table = episodes.assign(training_seed=seeds.to_numpy()).pivot(
        index="training_seed", columns="scene_seed", values="steps"
    )
    if scenes is None:
        scenes = sorted(int(c) for c in table.columns[table.notna().all(axis=0)])
    missing = [s for s in scenes if s not in table.columns or table[s].isna().any()]
    if missing:
        raise ValueError(f"some training seed lacks scene(s) {missing[:5]}")
    return table[scenes].to_numpy(dtype=float), [int(s) for s in table.index], scenes


def across_seeds(episodes: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Per (level, agent): the mean over training seeds of each seed's mean steps, with a
    t-interval across seeds, the scene-level bootstrap interval of the mean over scenes of
    the seed-averaged steps, and the IQM with its two-way (seeds and scenes) interval.
    Scenes that not every seed ran are left out, with a warning."""
    rows = []
    for level in episodes["level"].unique():
        on_level = episodes[episodes["level"] == level]
        for agent in table_order(on_level["agent"]):
            mine = on_level[on_level["agent"] == agent]
            steps, seeds, scenes = steps_matrix(mine)
            if len(scenes) < mine["scene_seed"].nunique():
                warnings.warn(
                    f"{agent} on {level}: scenes not run by every seed are left out", stacklevel=2
                )
            means = steps.mean(axis=1)
            seed_low, seed_high = seed_interval(means)
            scene_low, scene_high = bootstrap_ci(steps.mean(axis=0), seed)
            iqm_low, iqm_high = two_way_bootstrap(steps, iqm, seed)
            rows.append(
                dict(
                    level=level,
                    agent=agent,
                    n_seeds=len(seeds),
                    n_scenes=steps.shape[1],
                    seed_means=" ".join(f"{m:.3f}" for m in means),
                    mean_of_means=float(means.mean()),
                    seed_ci_low=seed_low,
                    seed_ci_high=seed_high,
                    scene_ci_low=scene_low,
                    scene_ci_high=scene_high,
                    iqm=iqm(steps),
                    iqm_ci_low=iqm_low,
                    iqm_ci_high=iqm_high,
                )
            )
    return pd.DataFrame(rows, columns=SEED_COLUMNS)


class TwoWayTest(NamedTuple):
    """A comparison of two agents over new training runs and new scenes
    (``two_way_difference``)."""

    mean_diff: float
    """``other``'s mean steps minus ``reference``'s (means over seeds and scenes)."""
    ci_low: float
    """Lower end of the difference's 95% t-interval."""
    ci_high: float
    """Upper end of the difference's 95% t-interval."""
    p: float
    """Two-sided t-test p that the difference is 0."""
    tost_p: float
    """Two one-sided t-tests that it lies within ±margin: the larger p (small: equivalent)."""
    dof: float
    """Degrees of freedom of the t reference (the smallest of the parts that vary)."""


def two_way_difference(
    reference: np.ndarray, other: np.ndarray, margin: float = EQUIVALENCE_MARGIN_STEPS
) -> TwoWayTest:
    """Test ``other``'s mean steps against ``reference``'s with both sources of chance:
    the training seeds and the scenes. Each array is one agent's (training seeds x scenes)
    steps over the same scenes, in the same column order (one row: one seed, or no training).

    The difference's variance is the sum of three parts: each agent's seed means' variance
    over its seed count (a new training run; an agent with one row adds none: exact for an
    agent without training, *unknown* for a learned agent with one checkpoint, which the
    caller must say), and the variance of the per-scene paired differences of the
    seed-averaged steps over the scene count (new scenes). The t reference takes the
    smallest degrees of freedom among the parts that vary, not Welch-Satterthwaite's: with
    3-5 seeds Satterthwaite's rises exactly when the seed variance comes out small, and its
    test rejected a true null 7.5% (3 seeds) and 5.7% (5) of the time at 0.05; this one
    stays under 5% (``benchmarks/seed_test_null.py``), at the price of power where the
    scenes' part dominates. Without seeds it is the paired t-test over scenes; without
    scene-to-scene variation, a t-test on the seed means. A scene-level paired test holds
    the seeds drawn fixed, a t-test on seed means the scenes; this one covers both.
    NaN where nothing can be estimated (one row each and one scene).
    """
    x, y = np.asarray(reference, dtype=float), np.asarray(other, dtype=float)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"scene counts differ: {x.shape[1]} and {y.shape[1]}")
    diff = float(y.mean() - x.mean())
    per_scene = y.mean(axis=0) - x.mean(axis=0)
    parts = [  # (variance of the mean, degrees of freedom)
        (float(m.var(ddof=1)) / len(m), len(m) - 1)
        for m in (x.mean(axis=1), y.mean(axis=1), per_scene)
        if len(m) > 1
    ]
    if not parts:
        nan = float("nan")
        return TwoWayTest(diff, nan, nan, nan, nan, nan)
    var = sum(v for v, _ in parts)
    if var == 0:  # nothing varies: the difference is exact
        exact = TwoWayTest(diff, diff, diff, 0.0 if diff else 1.0, 0.0, float("inf"))
        return exact._replace(tost_p=0.0 if abs(diff) < margin else 1.0)
    dof = float(min(d for v, d in parts if v > 0))
    se = float(np.sqrt(var))
    half = float(stats.t.ppf(0.975, dof)) * se
    lower = stats.t.sf((diff + margin) / se, dof)  # H0: diff <= -margin
    upper = stats.t.cdf((diff - margin) / se, dof)  # H0: diff >= +margin
    return TwoWayTest(
        mean_diff=diff,
        ci_low=diff - half,
        ci_high=diff + half,
        p=float(2 * stats.t.sf(abs(diff) / se, dof)),
        tost_p=float(max(lower, upper)),
        dof=dof,
    )


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X < Y): how often agent X needs fewer steps than Y (ties count half), averaged over
    scenes; on each scene, over every pair of X's and Y's training seeds (rliable's
    probability of improvement, with scenes as its tasks and fewer steps better).

    ``x`` and ``y`` are (seeds x scenes) arrays over the same scenes.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"scene counts differ: {x.shape[1]} and {y.shape[1]}")
    # pairs[i, k, j]: X's seed i against Y's seed k on scene j (the Mann-Whitney U / nm)
    xs, ys = x[:, None, :], y[None, :, :]
    pairs = (xs < ys) + 0.5 * (xs == ys)
    return float(pairs.mean())


def improvement_table(episodes: pd.DataFrame, reference: str = "aif") -> pd.DataFrame:
    """Per level and agent: P(reference needs fewer steps than the agent), over shared scenes."""
    rows = []
    for level in episodes["level"].unique():
        on_level = episodes[episodes["level"] == level]
        if reference not in set(on_level["agent"]):
            continue
        ref = on_level[on_level["agent"] == reference]
        for agent in [a for a in table_order(on_level["agent"]) if a != reference]:
            other = on_level[on_level["agent"] == agent]
            # scenes every seed of both agents ran, in one order for both matrices
            shared = sorted(set(steps_matrix(ref)[2]) & set(steps_matrix(other)[2]))
            x, _, _ = steps_matrix(ref, shared)
            y, _, _ = steps_matrix(other, shared)
            rows.append(
                dict(
                    level=level,
                    reference=reference,
                    agent=agent,
                    n_scenes=x.shape[1],
                    p_reference_better=probability_of_improvement(x, y),
                )
            )
    return pd.DataFrame(
        rows, columns=["level", "reference", "agent", "n_scenes", "p_reference_better"]
    )
