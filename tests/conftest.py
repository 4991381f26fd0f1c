"""Shared fixtures: one live environment per test session (creating one costs ~6 s)."""

from __future__ import annotations

import os
from pathlib import Path

import gymnasium as gym
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "2")

import envs  # noqa: E402,F401  (registers PandaActiveSearch-v1)
from envs.config import SearchConfig  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def live_env() -> gym.Env:
    env = gym.make("PandaActiveSearch-v1")
    yield env
    env.close()


@pytest.fixture(scope="session")
def config() -> SearchConfig:
    return SearchConfig()


@pytest.fixture(scope="session")
def small_bank(tmp_path_factory: pytest.TempPathFactory, config: SearchConfig):
    """A freshly rendered view bank of a few dev scenes (real rendering)."""
    from envs.view_bank import render_bank

    path = tmp_path_factory.mktemp("bank") / "dev_small.npz"
    return render_bank(
        [10_000, 10_001, 10_002, 10_003], config, path, chunk_size=2, progress=False
    ), path
