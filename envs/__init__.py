"""The shared active-search task: live ManiSkill task, scene splits and view banks.

Importing this package registers ``PandaActiveSearch-v1`` with ManiSkill and gymnasium.
``gymnasium.make("PandaActiveSearch-v1")`` gives one environment in NumPy form with
``Discrete`` actions; ``gymnasium.make("PandaActiveSearch-v1", batched=True)`` gives
ManiSkill's raw batched torch form.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from envs.active_search import ENV_ID, PandaActiveSearchEnv, observation_space
from envs.config import COLOURS, SearchConfig, colour_index
from envs.scene import SceneSpec, camera_poses, goal_indices, grid_xy, sample_scene
from envs.splits import SPLITS, parse_seeds, split_of, target_for
from envs.wrappers import SingleEnvNumpy


def make_env(batched: bool = False, **kwargs: Any) -> gym.Env:
    """Build the live task; NumPy single-env form unless ``batched``."""
    from mani_skill.utils.registration import make

    env = make(ENV_ID, **kwargs)
    return env if batched else SingleEnvNumpy(env)


# register_env registered ManiSkill's raw form under ENV_ID; give gymnasium the
# wrapped form by default instead, keeping the raw one behind ``batched=True``.
gym.registry.pop(ENV_ID, None)
gym.register(ENV_ID, entry_point="envs:make_env", max_episode_steps=None)

__all__ = [
    "COLOURS",
    "ENV_ID",
    "SPLITS",
    "PandaActiveSearchEnv",
    "SceneSpec",
    "SearchConfig",
    "SingleEnvNumpy",
    "camera_poses",
    "colour_index",
    "goal_indices",
    "grid_xy",
    "make_env",
    "observation_space",
    "parse_seeds",
    "sample_scene",
    "split_of",
    "target_for",
]
