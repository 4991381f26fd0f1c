"""Shared fixtures: one live environment per test session (creating one costs ~6 s)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import pytest

if os.environ.get("PYTEST_XDIST_WORKER"):  # ``make test``: two workers of one thread each
    os.environ["OMP_NUM_THREADS"] = "1"  # (two 2-thread processes stall on 2 cores)
    os.environ.setdefault("LP_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "2")

import envs  # noqa: E402,F401  (registers PandaActiveSearch-v1)
from envs.config import SearchConfig  # noqa: E402

if TYPE_CHECKING:
    from baselines.ppo.train import TrainConfig

REPO_ROOT = Path(__file__).resolve().parents[1]


def held_by_another_thread(lock: Any) -> bool:
    """Whether a thread other than a fresh one holds ``lock`` (a ``threading.RLock`` before
    Python 3.14 has no ``locked()``): a fresh thread tries to take it without waiting."""
    import threading

    taken: list[bool] = []

    def probe() -> None:
        got = lock.acquire(blocking=False)
        if got:
            lock.release()
        taken.append(got)

    thread = threading.Thread(target=probe)
    thread.start()
    thread.join()
    return not taken[0]


def view_at(env: gym.Env, pose: int) -> np.ndarray:
    """The (H, W, 3) uint8 view at ``pose``, stepped on the raw task inside ``env``: tests
    that look at every pose step on past the goal, which the NumPy form refuses."""
    obs = env.unwrapped.step(np.array([pose]))[0]
    return obs["image"][0].cpu().numpy()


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


def tiny_train_config(
    bank: Path, out: Path, algorithm: str = "ppo", **overrides: Any
) -> TrainConfig:
    """A few hundred training steps of a PPO variant: train on two scenes of ``bank``,
    evaluate on two others (the small bank's dev scenes)."""
    from baselines.ppo.train import TrainConfig

    settings: dict[str, Any] = dict(
        algorithm=algorithm,
        seed=3,
        total_timesteps=256,
        n_envs=2,
        n_steps=64,
        batch_size=64,
        n_epochs=1,
        eval_freq=128,
        train_scenes="10000-10001",
        eval_scenes="10002-10003",
        train_bank=bank,
        dev_bank=bank,
        output_dir=out,
        progress_bar=False,
    )
    return TrainConfig(**{**settings, **overrides})
