"""Regret without scene luck: each episode's decisions scored against the level's ``bayes``.

A table's old ``regret`` (mean steps minus ``bayes``'s realised mean on the same scenes)
carries the luck of those scenes: ``bayes`` took 2.67 steps on the paper level's validation
scenes against its expectation of 2.96, which shifted every paper regret by about 0.3
(issue #23). Two measures remove it:

- ``regret``: mean steps minus ``bayes``'s *expected* steps on the same scenes, ``V*`` of the
  prior for each scene's target colour (``limit_expected_steps``);
- ``expected regret``: per episode, the sum over its decisions of ``Q*(b, a) - V*(b)``, where
  ``b`` is the perfect-perception belief after the episode's views so far and ``a`` the pose
  it chose (``baselines.bayes.decision_gaps``). It is what the agent's choices cost in
  expectation over where the target could still be, so where the target happened to be
  drops out. Its mean over episodes is the agent's expected steps above the optimum,
  given the beliefs its choices led to. An episode cut at the step limit sums the gaps of
  the steps it took.

Both are exact on every level: ``V*`` and ``Q*`` come from the exact planner
(``baselines.bayes_cover`` on the 7 x 7 level, where ``bayes`` itself plans two steps ahead;
its plan scores a gap of 0 at every decision), so no gap is negative.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

import numpy as np
import pandas as pd

from baselines.bayes import BayesPlanner, decision_gaps, planners_by_target, scene_facts
from envs.config import SearchConfig
from envs.levels import get_level
from envs.scene import sample_scene
from envs.splits import target_for

__all__ = ["Limit", "expected_regrets", "limit_expected_steps"]


class Limit(NamedTuple):
    """What episodes are scored against: the task configuration's exact Bayes-optimal plan."""

    config: SearchConfig

    @classmethod
    def of_level(cls, level: str, config: SearchConfig | None = None) -> Limit:
        """``level``'s limit (on ``config`` when given: a comparison's explicit flags)."""
        return cls(config or get_level(level).config)

    def planner(self, target: int) -> BayesPlanner:
        """The exact planner of ``target``'s colour (shared by the process)."""
        return planners_by_target(self.config, None)[target]


def episode_expected_regret(limit: Limit, scene_seed: int, poses: Iterable[int]) -> float:
    """Sum of the decision gaps of one episode on scene ``scene_seed``."""
    target = target_for(int(scene_seed))
    facts = scene_facts(sample_scene(int(scene_seed), limit.config), limit.config, target)
    gaps = decision_gaps(limit.planner(target), facts, [int(p) for p in poses], limit.config)
    return float(sum(gaps))


def expected_regrets(episodes: pd.DataFrame, limit: Limit) -> np.ndarray:
    """The expected regret of each row of ``episodes`` (columns ``scene_seed``, ``poses``:
    the poses as space-separated indices, as ``episodes.csv`` stores them)."""
    return np.array(
        [
            episode_expected_regret(limit, int(seed), map(int, str(poses).split()))
            for seed, poses in zip(episodes["scene_seed"], episodes["poses"], strict=True)
        ],
        dtype=float,
    )


def limit_expected_steps(limit: Limit, scene_seeds: Iterable[int]) -> np.ndarray:
    """``bayes``'s expected steps on each scene: ``V*`` of the prior for its target colour
    (its look-alike count sets the search problem; the placement does not enter)."""
    return np.array(
        [limit.planner(target_for(int(s))).expected_steps() for s in scene_seeds],
        dtype=float,
    )
