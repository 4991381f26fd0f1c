"""The size of the across-seed test under a true null, by simulation (issue #46).

``analysis.seed_stats.two_way_difference`` tests one agent's mean steps against
``aif``'s over new training runs and new scenes. Its variance of the difference has a
seeds' part (each agent's seed means) and a scenes' part (the per-scene paired
differences); how much of it the seeds carry, the *seed share*, sets how well a t reference
fits. ``shipped_shares`` reads that share off every comparison of the shipped records, and
``null_rejection_rate`` simulates comparisons of two agents with the same expected steps at
a given share, so that the test's false-rejection rate can be checked over the range the
tables actually meet (tests/test_stats.py, ``benchmarks/seed_test_null.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from analysis.seed_stats import TwoWayTest, seed_parts, steps_matrix, two_way_difference

__all__ = ["Share", "min_dof_test", "null_rejection_rate", "seed_effect_variance", "shipped_shares"]

SHIPPED_RECORDS = (Path("docs/results/records"), Path("docs/results/seeds/records"))
"""The held-out records (training seed 0, every agent) and the other training seeds'."""


class Share(NamedTuple):
    """One shipped comparison against ``aif`` on one level."""

    level: str
    agent: str
    reference_seeds: int
    other_seeds: int
    seed_share: float
    """The seeds' part of the difference's variance, over the whole."""
    other_fraction: float
    """Of the seeds' part, the share that is the other agent's (0 for one row)."""
    shares_checkpoint: bool
    """Whether the agent runs ``aif``'s own seed-0 checkpoint (``aif-no-memory``): its
    episodes are then not independent of ``aif``'s seed 0, which the test assumes."""
    reference: np.ndarray
    """``aif``'s (seeds x scenes) steps."""
    other: np.ndarray
    """The agent's (seeds x scenes) steps, the same scenes in the same order."""


def _parts(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """(reference seeds', other seeds', scenes') variance of the mean difference, as
    ``two_way_difference`` estimates them."""

    def seeds(m: np.ndarray) -> float:
        return sum(v for v, _ in seed_parts(m))

    per_scene = y.mean(axis=0) - x.mean(axis=0)
    return seeds(x), seeds(y), float(per_scene.var(ddof=1) / len(per_scene))


def _shares_checkpoint(agent: str, level: str) -> bool:
    from analysis.agents import AGENTS

    spec, aif = AGENTS.get(agent), AGENTS["aif"]
    mine = spec.checkpoint_for(level) if spec is not None else None
    return mine is not None and mine == aif.checkpoint_for(level)


def shipped_shares(folders: tuple[Path, ...] = SHIPPED_RECORDS) -> list[Share]:
    """Every (level, agent) against ``aif`` on the test split's records (policy seed 0),
    with its seed share; comparisons where nothing varies are left out."""
    from analysis.records import merge, record_files

    episodes, _ = merge(record_files([f for f in folders if f.is_dir()]))
    episodes = episodes[(episodes["scenes"] == "test") & (episodes["policy_seed"] == 0)]
    shares = []
    for level, on_level in episodes.groupby("level", sort=False):
        if "aif" not in set(on_level["agent"]):
            continue
        mine_ref = on_level[on_level["agent"] == "aif"]
        for agent, mine in on_level.groupby("agent", sort=False):
            if agent == "aif":
                continue
            shared = sorted(set(steps_matrix(mine_ref)[2]) & set(steps_matrix(mine)[2]))
            ref, other = steps_matrix(mine_ref, shared)[0], steps_matrix(mine, shared)[0]
            vx, vy, vs = _parts(ref, other)
            if vx + vy + vs == 0:
                continue
            seeds = vx + vy
            shares.append(
                Share(
                    str(level),
                    str(agent),
                    len(ref),
                    len(other),
                    seeds / (seeds + vs),
                    vy / seeds if seeds else 0.0,
                    _shares_checkpoint(str(agent), str(level)),
                    ref,
                    other,
                )
            )
    return shares


def min_dof_test(reference: np.ndarray, other: np.ndarray, margin: float) -> TwoWayTest:
    """The earlier rule, for comparison only: each agent's seed means' variance over its
    seed count plus the per-scene paired differences' over the scene count (no correction
    for the noise both carry), on the smallest degrees of freedom of the parts that vary.
    It rejected 0.3-1.2% at 0.05 where the scenes' part dominates."""
    from scipy import stats

    x, y = np.asarray(reference, dtype=float), np.asarray(other, dtype=float)
    diff = float(y.mean() - x.mean())
    per_scene = y.mean(axis=0) - x.mean(axis=0)
    parts = [
        (float(m.var(ddof=1)) / len(m), len(m) - 1)
        for m in (x.mean(axis=1), y.mean(axis=1), per_scene)
        if len(m) > 1
    ]
    var = sum(v for v, _ in parts)
    nan = float("nan")
    if var <= 0:
        return TwoWayTest(diff, nan, nan, nan, nan, nan, 0.0)
    dof = float(min(d for v, d in parts if v > 0))
    se = float(np.sqrt(var))
    p = float(2 * stats.t.sf(abs(diff) / se, dof))
    return TwoWayTest(diff, nan, nan, p, nan, dof, se)


def seed_effect_variance(steps: np.ndarray) -> float:
    """The variance of the true seed effects of a (seeds x scenes) array: the ANOVA
    moment estimate ``seed_parts`` makes, times the seed count (0 for one row)."""
    return len(steps) * sum(v for v, _ in seed_parts(steps))


def null_rejection_rate(
    reference: np.ndarray,
    other: np.ndarray,
    replications: int = 2000,
    seed: int = 0,
    alpha: float = 0.05,
    test: Callable[[np.ndarray, np.ndarray, float], TwoWayTest] = two_way_difference,
) -> float:
    """The share of ``replications`` simulated comparisons with ``test``'s p below
    ``alpha``, built from two real (seeds x scenes) arrays with the difference between the
    agents removed: a true null with the shipped data's shape.

    Each replication resamples the scenes with replacement (the same columns for both
    agents, as they ran the same scenes), keeps each seed's row centred on zero (its
    per-episode noise and the scenes' paired structure stay as measured), and adds a fresh
    seed effect per row, normal with ``seed_effect_variance`` of that agent (none for one
    row): a new set of training runs on new scenes, both agents of the same expected steps.
    Seeded: the same arguments give the same rate.
    """
    x, y = np.asarray(reference, dtype=float), np.asarray(other, dtype=float)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"scene counts differ: {x.shape[1]} and {y.shape[1]}")
    rng = np.random.default_rng(seed)
    x_rows = x - x.mean(axis=1, keepdims=True)
    y_rows = y - y.mean(axis=1, keepdims=True)
    sd_x, sd_y = np.sqrt(seed_effect_variance(x)), np.sqrt(seed_effect_variance(y))
    scenes = x.shape[1]
    rejected = 0
    for _ in range(replications):
        cols = rng.integers(0, scenes, scenes)
        new_x = x_rows[:, cols] + rng.normal(0.0, sd_x, (len(x), 1))
        new_y = y_rows[:, cols] + rng.normal(0.0, sd_y, (len(y), 1))
        rejected += test(new_x, new_y, 0.0).p < alpha
    return rejected / replications
