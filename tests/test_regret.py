"""Expected regret (``analysis.regret``): the decision gaps under ``bayes``'s programme.

The analytic check: for any policy, the expected steps equal the optimum plus the expected
sum of its decision gaps (a telescoping sum: each gap is what that choice adds to the
optimal cost-to-go). So over many scenes, mean steps minus mean summed gaps must come out
at ``V*`` of the prior, for a good policy and a bad one alike, with far less spread than
the steps themselves. A wrong gap, belief update or prior breaks it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from analysis.regret import Limit, expected_regrets, limit_expected_steps
from analysis.stats import summarise
from baselines.bayes import (
    BayesSearch,
    decision_gap,
    decision_gaps,
    observe,
    prior_belief,
    scene_facts,
)
from envs.scene import sample_scene
from envs.splits import target_for


def play_fixed_order(limit: Limit, seed: int, order: list[int]) -> tuple[list[int], int]:
    """Perfect perception, poses in ``order`` until the target is in view, then its goal."""
    target = target_for(seed)
    facts = scene_facts(sample_scene(seed, limit.config), limit.config, target)
    planner = limit.planner(target)
    belief, poses = prior_belief(limit.config), []
    for pose in order:
        poses.append(pose)
        if pose == facts.goal:
            return poses, target
        belief = observe(planner, belief, pose, facts)
        if belief.located:
            return [*poses, facts.goal], target
    raise AssertionError("the order never showed the target")


@pytest.mark.parametrize(
    ("level", "order_name", "scenes", "limit_steps"),
    [
        ("paper", "row by row", 1500, 2.96),
        ("paper", "shuffled once", 1500, 2.96),
        ("large", "shuffled once", 600, 210 / 49),  # exact there too (baselines.bayes_cover)
    ],
)
def test_steps_minus_gaps_is_the_optimum(
    level: str, order_name: str, scenes: int, limit_steps: float
) -> None:
    limit = Limit.of_level(level)
    cells = limit.config.num_cells
    order = list(range(cells))
    if order_name == "shuffled once":
        order = [int(p) for p in np.random.default_rng(3).permutation(cells)]
    seeds = list(range(50_000, 50_000 + scenes))
    steps, gaps = [], []
    for seed in seeds:
        poses, _ = play_fixed_order(limit, seed, order)
        steps.append(len(poses))
        target = target_for(seed)
        facts = scene_facts(sample_scene(seed, limit.config), limit.config, target)
        gaps.append(sum(decision_gaps(limit.planner(target), facts, poses, limit.config)))
    steps_a, gaps_a = np.array(steps, float), np.array(gaps, float)
    optimum = limit_expected_steps(limit, seeds).mean()
    assert optimum == pytest.approx(limit_steps, abs=1e-9)  # the level's limit (docs/levels.md)
    centred = steps_a - gaps_a
    se = centred.std(ddof=1) / np.sqrt(len(seeds))
    assert abs(centred.mean() - optimum) < 4 * se + 1e-9
    assert gaps_a.mean() > 0.5  # a fixed order is far from optimal: the test has power
    assert centred.std() < 0.8 * steps_a.std()  # the gaps take out most of the scene luck


def test_bayes_itself_has_no_gap_and_a_wasted_look_costs_one() -> None:
    limit = Limit.of_level("paper")
    seed = 40_007
    scene = sample_scene(seed, limit.config)
    target = target_for(seed)
    agent = BayesSearch(limit.config, lambda: scene)
    agent.reset(target, np.zeros(1))
    pose, poses = limit.config.num_poses, []
    while pose != agent.facts.goal:
        pose = agent.act({"pose_index": np.array(pose)})
        poses.append(pose)
    facts = scene_facts(scene, limit.config, target)
    planner = limit.planner(target)
    assert decision_gaps(planner, facts, poses, limit.config) == pytest.approx([0.0] * len(poses))
    # looking again from the first pose shows nothing new: exactly one step lost
    after_first = observe(planner, prior_belief(limit.config), poses[0], facts)
    if not after_first.located:
        assert decision_gap(planner, after_first, poses[0], facts.goal) == pytest.approx(1.0)
    located = after_first._replace(located=True)
    assert decision_gap(planner, located, facts.goal, facts.goal) == 0.0
    assert decision_gap(planner, located, (facts.goal + 1) % 25, facts.goal) == 1.0


def test_summary_columns_use_the_expectation() -> None:
    limit = Limit.of_level("paper")
    rows = []
    for seed in range(40_000, 40_020):
        poses, target = play_fixed_order(limit, seed, list(range(25)))
        rows.append(
            dict(
                agent="grid",
                scene_seed=seed,
                steps=len(poses),
                poses=" ".join(map(str, poses)),
                success=True,
                travel_m=0.0,
                target=target,
            )
        )
    episodes = pd.DataFrame(rows)
    summary = summarise(episodes, paper_level=True, limit=limit).iloc[0]
    expected = limit_expected_steps(limit, episodes["scene_seed"]).mean()
    assert summary.regret == pytest.approx(episodes["steps"].mean() - expected)
    assert summary.expected_regret == pytest.approx(expected_regrets(episodes, limit).mean())
    assert (
        summary.expected_regret_ci_low <= summary.expected_regret <= summary.expected_regret_ci_high
    )
    told_goal = episodes.assign(
        agent="oracle",
        steps=1,
        poses=episodes["scene_seed"].map(
            lambda s: str(int(sample_scene(s, limit.config).goal_index[target_for(s)]))
        ),
    )
    oracle = summarise(told_goal, paper_level=True, limit=limit).iloc[0]
    assert np.isnan(oracle.expected_regret) and oracle.regret < 0  # below the limit: it is told
    without = summarise(episodes, paper_level=True).iloc[0]
    assert np.isnan(without.regret) and np.isnan(without.expected_regret)
