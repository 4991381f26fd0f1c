"""The shared active-search task: live ManiSkill task, scene splits and view banks.

Importing this package registers ``PandaActiveSearch-v1`` and one id per task level
(``envs.levels``, e.g. ``PandaActiveSearch-Lookalike-v1``) with ManiSkill and gymnasium,
and ``PandaActiveSearchBank-v1`` (the same task replayed from a view bank) with gymnasium.
``gymnasium.make("PandaActiveSearch-v1")`` gives one environment in NumPy form with
``Discrete`` actions; ``gymnasium.make("PandaActiveSearch-v1", batched=True)`` gives
ManiSkill's raw batched torch form. Both carry ManiSkill's own ``TimeLimitWrapper`` (batched
``truncated``), at ``max_episode_steps`` when ``gymnasium.make`` is given it, as stock
ManiSkill ids do.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
from mani_skill.utils.registration import REGISTERED_ENVS, register_env

from envs.active_search import ENV_ID, PandaActiveSearchEnv
from envs.config import COLOURS, SearchConfig, colour_index
from envs.levels import LEVELS, get_level
from envs.scene import SceneSpec, camera_poses, goal_indices, grid_xy, sample_scene
from envs.splits import SPLITS, parse_seeds, split_of, target_for
from envs.views import observation_space
from envs.wrappers import REGISTERED_WRAPPERS, SingleEnvNumpy, time_limited

# register_env gave gymnasium ManiSkill's raw form under each level's id; keep those specs
# (ManiSkill's own registry, ``REGISTERED_ENVS``, still builds the bare task) and register
# the NumPy single-env form as the default.
MANISKILL_SPECS: dict[str, Any] = {}
for _level in LEVELS.values():
    if _level.env_id != ENV_ID:  # the paper task is registered by its class decorator
        register_env(
            _level.env_id,
            max_episode_steps=_level.config.max_steps,
            search_config=_level.config.to_dict(),
        )(PandaActiveSearchEnv)
    MANISKILL_SPECS[_level.name] = gym.registry.pop(_level.env_id)
MANISKILL_SPEC = MANISKILL_SPECS["paper"]


def _bare_env(level: str, kwargs: dict[str, Any]) -> PandaActiveSearchEnv:
    """The level's task with no wrapper, from ManiSkill's registry (its default kwargs:
    the level's ``search_config``, replaced by one in ``kwargs``)."""
    env: PandaActiveSearchEnv = REGISTERED_ENVS[get_level(level).env_id].make(**kwargs)
    return env


def make_env(
    batched: bool = False, level: str = "paper", max_episode_steps: int | None = None, **kwargs: Any
) -> gym.Env:
    """Build the live task of ``level``; NumPy single-env form unless ``batched``.

    Both forms carry ManiSkill's ``TimeLimitWrapper`` (batched ``truncated``) at
    ``max_episode_steps``, by default the configuration's ``max_steps``, as
    ``gym.make(level id, max_episode_steps=...)`` does. ``search_config`` replaces the
    level's configuration.
    """
    env = _bare_env(level, kwargs)
    registered = gym.spec(get_level(level).env_id)
    env.spec = dataclasses.replace(
        registered, kwargs={**registered.kwargs, "batched": batched, **kwargs}
    )
    return time_limited(env, max_episode_steps, batched)


def _registered_env(level: str, batched: bool = False, **kwargs: Any) -> gym.Env:
    """Entry point of each level's gymnasium id: the bare task, which the id's
    ``REGISTERED_WRAPPERS`` wrap (reading ``batched`` from the spec)."""
    return _bare_env(level, kwargs)


# ManiSkill disables gymnasium's passive checker for its torch form; the tests run the full
# checkers (gymnasium's and SB3's) on the NumPy form instead. The raw form inside already
# enforces reset-before-step, so the NumPy form is the outermost layer and its own methods
# (``action_masks``) are reachable as ``env.action_masks()``.
for _level in LEVELS.values():
    gym.register(
        _level.env_id,
        entry_point="envs:_registered_env",
        kwargs={"level": _level.name},
        max_episode_steps=None,
        disable_env_checker=True,
        order_enforce=False,
        additional_wrappers=(REGISTERED_WRAPPERS,),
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
