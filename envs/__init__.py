"""The shared active-search task: live ManiSkill task, scene splits and view banks.

Importing this package registers ``PandaActiveSearch-v1`` and one id per task level
(``envs.levels``, e.g. ``PandaActiveSearch-Lookalike-v1``) with ManiSkill and gymnasium,
and ``PandaActiveSearchBank-v1`` (the same task replayed from a view bank) with gymnasium.
``gymnasium.make("PandaActiveSearch-v1")`` gives one environment in NumPy form with
``Discrete`` actions; ``gymnasium.make("PandaActiveSearch-v1", batched=True)`` gives
ManiSkill's raw batched torch form, made through ManiSkill's own registration (its
``MSTimeLimit`` wrapper, batched ``truncated``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from mani_skill.utils.registration import register_env

from envs.active_search import ENV_ID, PandaActiveSearchEnv, observation_space
from envs.config import COLOURS, SearchConfig, colour_index
from envs.levels import LEVELS, get_level
from envs.scene import SceneSpec, camera_poses, goal_indices, grid_xy, sample_scene
from envs.splits import SPLITS, parse_seeds, split_of, target_for
from envs.wrappers import SingleEnvNumpy

# register_env gave gymnasium ManiSkill's raw form under each level's id; keep those specs
# for ``batched=True`` and register the NumPy single-env form as the default.
MANISKILL_SPECS: dict[str, Any] = {}
for _level in LEVELS.values():
    if _level.name != "paper":  # the paper task is registered by its class decorator
        register_env(
            _level.env_id,
            max_episode_steps=_level.config.max_steps,
            search_config=_level.config.to_dict(),
        )(PandaActiveSearchEnv)
    MANISKILL_SPECS[_level.name] = gym.registry.pop(_level.env_id)
MANISKILL_SPEC = MANISKILL_SPECS["paper"]


def make_env(batched: bool = False, level: str = "paper", **kwargs: Any) -> gym.Env:
    """Build the live task of ``level``; NumPy single-env form unless ``batched``.

    The raw form is made from ManiSkill's registration, so it carries ManiSkill's
    ``MSTimeLimit`` at the configuration's ``max_steps``. ``search_config`` replaces
    the level's configuration.
    """
    spec = MANISKILL_SPECS[get_level(level).name]
    config = kwargs.get("search_config") or spec.kwargs.get("search_config")
    if isinstance(config, dict):
        config = SearchConfig.from_dict(config)
    max_steps = (config or SearchConfig()).max_steps
    env = gym.make(spec, max_episode_steps=max_steps, **kwargs)
    return env if batched else SingleEnvNumpy(env)


# ManiSkill disables gymnasium's passive checker for its torch form; the tests run the full
# checkers (gymnasium's and SB3's) on the NumPy form instead. The raw form inside already
# enforces reset-before-step, so the NumPy form is the outermost layer and its own methods
# (``action_masks``) are reachable as ``env.action_masks()``.
for _level in LEVELS.values():
    gym.register(
        _level.env_id,
        entry_point="envs:make_env",
        kwargs={"level": _level.name},
        max_episode_steps=None,
        disable_env_checker=True,
        order_enforce=False,
    )

BANK_ENV_ID = "PandaActiveSearchBank-v1"
"""The task replayed from a view bank: ``gym.make(BANK_ENV_ID, bank="data/banks/train.npz")``."""
gym.register(
    BANK_ENV_ID,
    entry_point="envs.view_bank:make_bank_env",
    max_episode_steps=None,
    order_enforce=False,
)

__all__ = [
    "BANK_ENV_ID",
    "LEVELS",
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
