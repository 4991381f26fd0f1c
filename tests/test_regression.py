"""Regression tests on step counts over the 30 validation scenes of every level (live)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from analysis.golden import checkpoint_fingerprints, golden_agents, golden_path, measure
from baselines.search import GridSearch, Oracle, privileged_goal
from envs.levels import LEVELS
from envs.policy import run_episode
from envs.scene import sample_scene
from envs.splits import SPLITS, target_for


@pytest.fixture(scope="module", params=list(LEVELS))
def level(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture(scope="module")
def level_env(level: str, live_env: gym.Env):
    if level == "paper":
        yield live_env
        return
    env = gym.make(LEVELS[level].env_id)
    yield env
    env.close()


def _golden(level: str) -> dict:
    return json.loads(golden_path(level).read_text())


def test_grid_search_and_oracle_take_exact_steps(level: str, level_env: gym.Env) -> None:
    config = LEVELS[level].config
    grid, oracle = GridSearch(config), Oracle(privileged_goal(level_env))
    for seed in SPLITS["validation"]:
        target = target_for(seed)
        goal = int(sample_scene(seed, config).goal_index[target])
        assert run_episode(level_env, grid, seed, target=target).steps == grid.order.index(goal) + 1
        assert run_episode(level_env, oracle, seed, target=target).steps == 1


def test_golden_file_matches_shipped_checkpoints_and_agents(level: str) -> None:
    golden = _golden(level)
    assert golden["search_fingerprint"] == LEVELS[level].config.fingerprint()
    assert golden["checkpoints"] == checkpoint_fingerprints(level), (
        "a shipped checkpoint changed: regenerate the golden file on purpose (python -m analysis.golden --write)"
    )
    assert sorted(golden["agents"]) == sorted(golden_agents(level)), (
        "the golden agents changed: regenerate the golden file on purpose"
    )


def test_steps_equal_golden(level: str, level_env: gym.Env) -> None:
    golden = _golden(level)
    now = measure(env=level_env, level=level)
    for agent, data in now.items():
        assert data["steps"] == golden["agents"][agent]["steps"], agent
        assert data["mean"] == pytest.approx(golden["agents"][agent]["mean"], abs=0)
        assert np.isfinite(data["mean"])
