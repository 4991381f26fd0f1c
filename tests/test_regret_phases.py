"""The expected regret split by phase: analytic episodes, the record check, the shipped table."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from analysis.regret import Limit, episode_expected_regret
from analysis.regret_phases import Detour, main, phase_gaps, phase_table, regret_goal
from baselines.bayes import object_cells, scene_facts
from envs.errors import UserError
from envs.scene import sample_scene
from envs.splits import target_for

SCENE = 10_003


def _goal_and_a_view_of_it(limit: Limit) -> tuple[int, int, int]:
    """(target, its goal pose, another pose whose view shows the goal) on ``SCENE``."""
    target = target_for(SCENE)
    facts = scene_facts(sample_scene(SCENE, limit.config), limit.config, target)
    planner = limit.planner(target)
    viewer = next(
        p
        for p, mask in enumerate(planner.masks)
        if p != facts.goal and mask >> facts.goal & 1 and not planner.colour_only(p)
    )
    return target, facts.goal, viewer


def test_a_detour_after_the_target_is_in_view_costs_one_step_in_the_reach() -> None:
    limit = Limit.of_level("paper")
    target, goal, viewer = _goal_and_a_view_of_it(limit)
    straight = phase_gaps(limit, SCENE, target, [viewer, goal])
    assert straight.reach_steps == 0.0  # once located, its pose is one step away: optimal
    assert straight.detour is None
    other = next(p for p in range(limit.config.num_poses) if p not in (goal, viewer))
    detour = phase_gaps(limit, SCENE, target, [viewer, other, goal])
    assert detour.reach_steps == pytest.approx(1.0)  # one step more than the one needed
    assert detour.opening_steps == straight.opening_steps
    assert detour.search_steps == 0.0  # no decision between the opening and the sighting


def test_a_detour_is_told_by_what_stands_where_it_went() -> None:
    limit = Limit.of_level("lookalike")
    target, goal, viewer = _goal_and_a_view_of_it(limit)
    scene = sample_scene(SCENE, limit.config)
    facts = scene_facts(scene, limit.config, target)
    objects = {int(c) for c in object_cells(scene, limit.config)}
    lookalike = min(facts.same_colour)
    other = min(objects - facts.same_colour - {goal})
    empty = min(set(range(limit.config.num_cells)) - objects)
    for step, kind in (
        (lookalike, Detour.SAME_COLOUR),
        (other, Detour.OTHER_OBJECT),
        (empty, Detour.EMPTY),
    ):
        gaps = phase_gaps(limit, SCENE, target, [viewer, step, goal])
        assert gaps.detour == kind and gaps.reach_steps == pytest.approx(1.0)
    # a detour is the first step after the sighting; later steps do not change it
    assert phase_gaps(limit, SCENE, target, [viewer, empty, lookalike, goal]).detour == Detour.EMPTY
    zoom = Limit.of_level("zoom")
    target, goal, viewer = _goal_and_a_view_of_it(zoom)
    high = next(p for p in range(zoom.config.num_cells, zoom.config.num_poses) if p != viewer)
    assert phase_gaps(zoom, SCENE, target, [viewer, high, goal]).detour == Detour.HIGH_POSE


@pytest.mark.parametrize("level", ["paper", "lookalike", "zoom"])
def test_the_phases_sum_to_the_episodes_expected_regret(level: str) -> None:
    limit = Limit.of_level(level)
    target, goal, _ = _goal_and_a_view_of_it(limit)
    planner = limit.planner(target)
    blind = next(p for p, mask in enumerate(planner.masks) if not mask >> goal & 1)
    for poses in ([0, 5, 24, 12, 7], [12], [blind, blind, blind, goal]):
        gaps = phase_gaps(limit, SCENE, target, poses)
        assert gaps.total_steps == pytest.approx(
            episode_expected_regret(limit, SCENE, poses), abs=1e-12
        )
        assert gaps.opening_steps >= 0 and gaps.search_steps >= 0 and gaps.reach_steps >= 0
    # looking again from where the target is not: gaps while searching, none in the reach
    revisits = phase_gaps(limit, SCENE, target, [blind, blind, blind, goal])
    assert revisits.search_steps >= 2.0 and revisits.reach_steps == 0.0


def test_a_record_scored_otherwise_is_refused() -> None:
    limit = Limit.of_level("paper")
    poses = [0, 5, 24]
    regret = episode_expected_regret(limit, SCENE, poses)
    row = dict(
        level="paper",
        agent="aif",
        training_seed=0,
        scene_seed=SCENE,
        target=target_for(SCENE),
        steps=3,
        poses="0 5 24",
    )
    good = pd.DataFrame([row | dict(expected_regret=regret)])
    table = phase_table(good, progress=False)
    assert table["expected_regret_steps"].item() == pytest.approx(regret)
    with pytest.raises(UserError, match="its record holds"):
        phase_table(pd.DataFrame([row | dict(expected_regret=regret + 0.5)]), progress=False)


def test_the_goal_is_a_tenth_of_bayes_expected_steps_off_paper() -> None:
    assert regret_goal("paper", [SCENE]) == 0.10
    goal = regret_goal("lookalike", [SCENE])
    bayes = Limit.of_level("lookalike").planner(target_for(SCENE))
    assert goal == pytest.approx(0.1 * bayes.expected_steps())


def test_check_finds_a_changed_table(tmp_path: Path) -> None:
    args = ["--levels", "paper", "--agents", "aif", "--out", str(tmp_path), "--no-progress"]
    assert main(args) == 0
    assert main([*args, "--check"]) == 0
    (tmp_path / "regret_phases.md").write_text("edited by hand\n")
    assert main([*args, "--check"]) == 1


def test_the_shipped_table_is_up_to_date() -> None:
    assert main(["--check", "--no-progress"]) == 0, "run python -m analysis.regret_phases"
