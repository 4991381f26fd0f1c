"""Statistics across training seeds: a learned agent's result is a distribution over
training seeds, not one number. These follow Agarwal et al. (2021, "Deep RL at the edge of
the statistical precipice", the rliable library), with scipy doing the arithmetic, and add
a test over new training runs *and* new scenes (``two_way_difference``)."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import pandas as pd
from scipy import stats

from analysis.agents import table_order
from analysis.stats import bootstrap_ci
from envs.errors import UserError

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
        raise UserError(f"some training seed lacks scene(s) {missing[:5]}: finish its sweep")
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
    """Welch-Satterthwaite degrees of freedom of the t reference (``satterthwaite_dof``)."""
    se: float
    """Standard error of ``mean_diff``."""


def satterthwaite_dof(parts: list[tuple[float, int]]) -> float:
    """Welch-Satterthwaite degrees of freedom of a sum of independent variance terms, each
    given as (its signed contribution, its degrees of freedom):
    ``(sum v)^2 / sum(v^2 / d)`` over the terms that are not 0."""
    varying = [(v, d) for v, d in parts if v != 0]
    total = sum(v for v, _ in varying)
    return float(total**2 / sum(v**2 / d for v, d in varying))


def seed_parts(steps: np.ndarray) -> list[tuple[float, int]]:
    """One agent's part of the variance of its mean over new training runs, as signed
    terms for ``satterthwaite_dof``: its seed means' variance over the seed count, less the
    per-episode noise that the scenes' part already carries (the seed-by-scene
    interaction's mean square over seeds times scenes; the ANOVA moment estimator of the
    seed effects' variance). None for one row, and none where the seed means vary no more
    than that noise explains (the estimate is floored at 0)."""
    seeds, scenes = steps.shape
    if seeds < 2:
        return []
    between = float(steps.mean(axis=1).var(ddof=1)) / seeds
    if scenes < 2:
        return [(between, seeds - 1)]
    interaction = (
        steps - steps.mean(axis=1, keepdims=True) - steps.mean(axis=0, keepdims=True) + steps.mean()
    )
    dof = (seeds - 1) * (scenes - 1)
    noise = float((interaction**2).sum() / dof) / (seeds * scenes)
    return [(between, seeds - 1), (-noise, dof)] if between > noise else []


def two_way_difference(reference: np.ndarray, other: np.ndarray, margin: float) -> TwoWayTest:
    """Test ``other``'s mean steps against ``reference``'s with both sources of chance:
    the training seeds and the scenes. Each array is one agent's (training seeds x scenes)
    steps over the same scenes, in the same column order (one row: one seed, or no training).

    The difference's variance is the sum of three parts: each agent's seed means' variance
    over its seed count (a new training run; an agent with one row adds none: exact for an
    agent without training, *unknown* for a learned agent with one checkpoint, which the
    caller must say), and the variance of the per-scene paired differences of the
    seed-averaged steps over the scene count (new scenes). The t reference takes
    Welch-Satterthwaite's degrees of freedom of that sum (``satterthwaite_dof``). Chosen by
    measurement (``benchmarks/seed_test_null.py``, under test in tests/test_stats.py): with
    5 seeds, over the range of seed-to-scene variance shares of the shipped records, it
    rejects a true null within [3%, 7%] at 0.05, where the smallest degrees of freedom of
    the parts (this function's earlier rule) rejected 0.3-1.2% where the scenes' part
    dominates, so lost most of its power there. Without seeds it is the paired t-test over
    scenes; without scene-to-scene variation and one seeded agent, a t-test on its seed
    means; with two seeded agents, Welch's test on their seed means.
    NaN where nothing can be estimated (one row each and one scene).
    """
    x, y = np.asarray(reference, dtype=float), np.asarray(other, dtype=float)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"scene counts differ: {x.shape[1]} and {y.shape[1]}")
    diff = float(y.mean() - x.mean())
    per_scene = y.mean(axis=0) - x.mean(axis=0)
    parts = seed_parts(x) + seed_parts(y)  # (signed variance term, degrees of freedom)
    if len(per_scene) > 1:
        parts.append((float(per_scene.var(ddof=1)) / len(per_scene), len(per_scene) - 1))
    if not parts and (len(x) < 2 and len(y) < 2 and len(per_scene) < 2):
        nan = float("nan")
        return TwoWayTest(diff, nan, nan, nan, nan, nan, nan)
    var = sum(v for v, _ in parts)
    if var == 0:  # nothing varies: the difference is exact
        exact = TwoWayTest(diff, diff, diff, 0.0 if diff else 1.0, 0.0, float("inf"), 0.0)
        return exact._replace(tost_p=0.0 if abs(diff) < margin else 1.0)
    dof = satterthwaite_dof(parts)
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
        se=se,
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
