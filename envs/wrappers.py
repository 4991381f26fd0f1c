"""The single-environment NumPy form of the task, which gymnasium and SB3 accept."""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.envs.registration import EnvSpec, WrapperSpec
from mani_skill.utils.registration import TimeLimitWrapper

from envs.errors import UserError
from envs.scene import validate_action


def episode_over(steps: int) -> gym.error.ResetNeeded:
    """The refusal of a step after the episode ended (terminated or truncated).

    Stepping on would return ``terminated=False`` at another pose and count past the
    goal, so a client that missed the end would score a finished episode wrongly.
    """
    return gym.error.ResetNeeded(
        f"the episode ended at step {steps} (terminated or truncated): call reset() before "
        "stepping again"
    )


def to_numpy_unbatched(value: Any) -> Any:
    """Strip the batch dimension of one environment and convert tensors to NumPy."""
    if isinstance(value, dict):
        return {k: to_numpy_unbatched(v) for k, v in value.items()}
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()[0]
    return value


class SingleEnvNumpy(gym.Wrapper):
    """One ManiSkill ``PandaActiveSearchEnv`` as a plain gymnasium environment.

    Actions are ``int`` pose indices (``Discrete(N)``); observations, rewards,
    infos and ``render()`` frames are NumPy / Python values without the batch
    dimension, so gymnasium's wrappers (``RecordVideo``, ``Monitor``) and SB3 work on it.
    A step after the episode ended is refused (``episode_over``) until ``reset()``; the raw
    batched form keeps ManiSkill's convention (stepping on, e.g. under
    ``ManiSkillVectorEnv(ignore_terminations=True)``).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        base: Any = env.unwrapped
        if base.num_envs != 1:
            raise UserError(
                f"SingleEnvNumpy wraps exactly one environment, got num_envs={base.num_envs}"
            )
        self.observation_space = base.single_observation_space
        self.num_poses: int = base.num_poses
        self.action_space = gym.spaces.Discrete(self.num_poses)
        self.metadata = {**base.metadata, "render_modes": ["rgb_array"]}
        self.metadata.setdefault("render_fps", base.control_freq)
        self._ended_at_step: int | None = None
        """The step the episode ended at (None: running, or not reset yet)."""

    @property
    def spec(self) -> EnvSpec | None:  # type: ignore[override]  # as gymnasium's Wrapper.spec
        """The spec of the form inside: the level's id makes this form itself (``batched``
        in its kwargs), so ``gym.make(env.spec)`` builds this env again."""
        return self.env.spec

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._ended_at_step = None
        base: Any = self.env.unwrapped
        return self._obs(obs), self._info(base.get_info())

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._ended_at_step is not None:
            raise episode_over(self._ended_at_step)
        index = validate_action(action, self.num_poses)
        obs, reward, terminated, truncated, info = self.env.step(np.array([index]))
        ended = bool(to_numpy_unbatched(terminated)), bool(to_numpy_unbatched(truncated))
        out_info = self._info(info)
        if any(ended):
            self._ended_at_step = out_info["steps"]
        return self._obs(obs), float(to_numpy_unbatched(reward)), *ended, out_info

    def render(self) -> np.ndarray:  # type: ignore[override]
        """The overview camera's frame as NumPy uint8 (H, W, 3)."""
        frame: Any = self.env.render()
        if isinstance(frame, torch.Tensor):
            frame = frame.detach().cpu().numpy()
        array = np.asarray(frame, dtype=np.uint8)
        return array.reshape(array.shape[-3:])

    def action_masks(self) -> np.ndarray:
        """(N,) bool: poses not yet visited this episode (MaskablePPO's convention)."""
        base: Any = self.env.unwrapped
        return base.action_masks()[0].cpu().numpy()

    def _obs(self, obs: dict) -> dict[str, np.ndarray]:
        out = to_numpy_unbatched(obs)
        out["pose"] = out["pose"].astype(np.float32)
        out["pose_index"] = np.int64(out["pose_index"])
        out["target"] = np.int64(out["target"])
        return out

    def _info(self, info: dict) -> dict[str, Any]:
        raw = to_numpy_unbatched(info)
        base: Any = self.env.unwrapped
        return dict(
            success=bool(raw["success"]),
            goal_index=int(raw["goal_index"]),
            pose_index=int(raw["pose_index"]),
            target=int(raw["target"]),
            cube_xyz=np.asarray(raw["cube_xyz"], dtype=np.float64),
            steps=int(raw["steps"]),
            scene_seed=int(base._episode_seed[0]),
        )


REGISTERED_WRAPPERS = WrapperSpec("SearchTimeLimit", "envs.wrappers:registered_wrappers", {})
"""The one additional wrapper of each level's gymnasium id (``registered_wrappers``)."""


class SearchTimeLimit(TimeLimitWrapper):
    """ManiSkill's ``TimeLimitWrapper`` (batched ``truncated`` tensor), whose spec makes the
    whole form again: the level's id at this limit (``spec.max_episode_steps``)."""

    @property
    def spec(self) -> EnvSpec | None:
        spec: EnvSpec | None = self.env.unwrapped.spec
        if spec is None:
            return None
        return dataclasses.replace(
            spec,
            max_episode_steps=self._max_episode_steps,
            additional_wrappers=(REGISTERED_WRAPPERS,),
        )


def time_limited(env: gym.Env, max_episode_steps: Any, batched: bool) -> gym.Env:
    """The bare task ``env`` under ``OrderEnforcing`` and ManiSkill's time limit at
    ``max_episode_steps`` (None: the configuration's ``max_steps``), as ManiSkill's own
    registration wraps a task, then in NumPy form unless ``batched``."""
    base: Any = env.unwrapped
    if max_episode_steps is None:
        max_episode_steps = base.search_config.max_steps
    if isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, int | np.integer):
        raise TypeError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
    if max_episode_steps < 1:
        raise UserError(f"max_episode_steps must be a positive integer, got {max_episode_steps}")
    limited = SearchTimeLimit(gym.wrappers.OrderEnforcing(env), int(max_episode_steps))
    return limited if batched else SingleEnvNumpy(limited)


def registered_wrappers(env: gym.Env) -> gym.Env:
    """The wrappers of each level's gymnasium id, applied after gymnasium's own.

    ``gym.make(id, max_episode_steps=N)`` puts gymnasium's ``TimeLimit`` on the bare task,
    whose ``truncated`` is a Python bool and whose N the task's own limit (``max_steps``)
    would cap. As stock ManiSkill ids do (``mani_skill.utils.registration.TimeLimitWrapper``),
    the limit moves into ManiSkill's wrapper instead: N steps, a batched tensor in the raw
    form, and ``spec.max_episode_steps`` N.
    """
    limit = None
    if isinstance(env, gym.wrappers.TimeLimit):
        limit, env = env._max_episode_steps, env.env
    spec: Any = env.unwrapped.spec
    return time_limited(env, limit, bool(spec.kwargs.get("batched", False)))
