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
def level_env(level: str, live_env: gym.Env) -> gym.Env:
    return live_env if level == "paper" else _level_env(level)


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


def _golden_cases() -> list:
    """(level, agent) of every pinned agent on every level, all in the default run: with
    ``reuse_unchanged`` the learned agents on the new levels take about 3 minutes together
    (they were marked slow while each aif decision redrew 25-49 poses)."""
    return [
        pytest.param(level, agent, id=f"{level}-{agent}")
        for level in LEVELS
        for agent in golden_agents(level)
    ]


@pytest.mark.parametrize(("case_level", "agent"), _golden_cases())
def test_steps_equal_golden(case_level: str, agent: str, live_env: gym.Env) -> None:
    golden = _golden(case_level)
    env = live_env if case_level == "paper" else _level_env(case_level)
    now = measure((agent,), env=env, level=case_level)[agent]
    assert now["steps"] == golden["agents"][agent]["steps"]
    assert now["mean"] == pytest.approx(golden["agents"][agent]["mean"], abs=0)
    assert np.isfinite(now["mean"])


_LEVEL_ENVS: dict[str, gym.Env] = {}


def _level_env(level: str) -> gym.Env:
    """One live env per level for the whole session (creating one costs seconds)."""
    if level not in _LEVEL_ENVS:
        _LEVEL_ENVS[level] = gym.make(LEVELS[level].env_id)
    return _LEVEL_ENVS[level]
