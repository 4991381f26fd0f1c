"""The single-environment NumPy form of the task, which gymnasium and SB3 accept."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from envs.scene import validate_action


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
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        base: Any = env.unwrapped
        if base.num_envs != 1:
            raise ValueError(
                f"SingleEnvNumpy wraps exactly one environment, got num_envs={base.num_envs}"
            )
        self.observation_space = base.single_observation_space
        self.num_poses: int = base.num_poses
        self.action_space = gym.spaces.Discrete(self.num_poses)
        self.metadata = {**base.metadata, "render_modes": ["rgb_array"]}
        self.metadata.setdefault("render_fps", base.control_freq)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        base: Any = self.env.unwrapped
        return self._obs(obs), self._info(base.get_info())

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        index = validate_action(action, self.num_poses)
        obs, reward, terminated, truncated, info = self.env.step(np.array([index]))
        return (
            self._obs(obs),
            float(to_numpy_unbatched(reward)),
            bool(to_numpy_unbatched(terminated)),
            bool(to_numpy_unbatched(truncated)),
            self._info(info),
        )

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
