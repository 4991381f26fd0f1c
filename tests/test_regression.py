"""Regression tests on step counts over the 30 validation scenes (live rendering)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from analysis.agents import GOLDEN_AGENTS
from analysis.golden import GOLDEN, checkpoint_fingerprints, measure
from baselines.search import GridSearch, Oracle, privileged_goal
from envs.config import SearchConfig
from envs.policy import run_episode
from envs.scene import sample_scene
from envs.splits import SPLITS, target_for


@pytest.fixture(scope="module")
def golden() -> dict:
    return json.loads(GOLDEN.read_text())


def test_grid_search_and_oracle_take_exact_steps(live_env: gym.Env) -> None:
    config = SearchConfig()
    grid, oracle = GridSearch(config), Oracle(privileged_goal(live_env))
    for seed in SPLITS["validation"]:
        target = target_for(seed)
        goal = int(sample_scene(seed, config).goal_index[target])
        assert run_episode(live_env, grid, seed, target=target).steps == grid.order.index(goal) + 1
        assert run_episode(live_env, oracle, seed, target=target).steps == 1


def test_golden_file_matches_shipped_checkpoints(golden: dict) -> None:
    assert golden["search_fingerprint"] == SearchConfig().fingerprint()
    assert golden["checkpoints"] == checkpoint_fingerprints(), (
        "a shipped checkpoint changed: regenerate the golden file on purpose (python -m analysis.golden --write)"
    )


@pytest.mark.parametrize("agent", GOLDEN_AGENTS)
def test_steps_equal_golden(agent: str, golden: dict, live_env: gym.Env) -> None:
    now = measure((agent,), env=live_env)[agent]
    assert now["steps"] == golden["agents"][agent]["steps"]
    assert now["mean"] == pytest.approx(golden["agents"][agent]["mean"], abs=0)
    assert np.isfinite(now["mean"])
