"""A trained PPO model as an ``envs.policy.Policy``, and loading one from disk.

A checkpoint is ``<name>.zip`` (SB3's ``PPO.save``) with ``<name>.json`` beside it
(the task configuration, its fingerprint, the canvas cell size and
``CHECKPOINT_FORMAT``); ``load_ppo`` refuses one that is missing, damaged or made
for another task configuration.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer
from stable_baselines3.common.utils import ConstantSchedule

from baselines.ppo.memory import MemoryCanvas
from baselines.ppo.network import GridActorCriticPolicy, policy_kwargs
from envs.config import SearchConfig
from envs.runs import check_format
from envs.scene import validate_action

__all__ = ["CHECKPOINT_FORMAT", "DEFAULT_CHECKPOINT", "PPOCheckpointError", "PPOPolicy", "load_ppo"]

CHECKPOINT_FORMAT = 1
"""Bumped when the memory observation or the JSON beside a checkpoint changes meaning."""

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent.parent / "checkpoints" / "ppo_default.zip"
"""The shipped checkpoint (``baselines/checkpoints/ppo_default.zip``)."""


class PPOCheckpointError(ValueError):
    """A PPO checkpoint that is missing, damaged, or made for another configuration."""


class PPOPolicy:
    """A trained SB3 PPO model as an ``envs.policy.Policy`` (deterministic actions).

    It keeps its own ``MemoryCanvas``, built from the raw observations given to
    ``act``, so it runs on the unwrapped live task or view bank exactly as the
    hand-written baselines do.
    """

    name = "ppo"

    def __init__(self, model: PPO, config: SearchConfig, cell_px: int = 8) -> None:
        self.model = model
        self.config = config
        self.memory = MemoryCanvas(config, cell_px)
        if model.observation_space != self.memory.space:
            raise PPOCheckpointError(
                f"the model was built for observations {model.observation_space}, but "
                f"this task configuration gives {self.memory.space}"
            )
        self._target = 0

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        """Start an episode; ``preferred`` is implied by ``target``, ``seed`` unused (greedy)."""
        self._target = int(target)
        self.memory.reset(self._target)

    def act(self, obs: dict[str, np.ndarray]) -> int:
        if int(obs["target"]) != self._target:
            raise ValueError(
                f"observation asks for colour {int(obs['target'])} but reset() was given "
                f"{self._target}: call reset() at the start of every episode"
            )
        self.memory.update(obs)
        action, _ = self.model.predict(self.memory.observation(), deterministic=True)
        # Discrete(N) makes an off-grid action impossible; still, never hand the env
        # anything but a valid int (validate_action raises a clear error otherwise).
        return validate_action(np.asarray(action), self.config.num_poses)


PICKLED_KEYS = (
    "policy_class",
    "policy_kwargs",
    "observation_space",
    "action_space",
    "rollout_buffer_class",
    "clip_range",
    "lr_schedule",
    "_last_obs",
    "_last_episode_starts",
    "ep_info_buffer",
    "ep_success_buffer",
)
"""The entries SB3 pickles into a PPO zip; ``load_ppo`` supplies each one itself."""


def _custom_objects(
    path: Path, meta: dict[str, Any], config: SearchConfig, cell_px: int
) -> dict[str, Any]:
    """What SB3 would unpickle from the zip, rebuilt from code and ``model.json``."""
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    pickled = {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}
    unknown = sorted(pickled - set(PICKLED_KEYS))
    if unknown:
        raise PPOCheckpointError(
            f"PPO checkpoint {path} holds pickled objects this loader does not rebuild: {unknown}"
        )
    train = meta["train_config"]
    settings = SimpleNamespace(
        cell_px=cell_px, channels=int(train["channels"]), value_hidden=int(train["value_hidden"])
    )
    return dict(
        policy_class=GridActorCriticPolicy,
        policy_kwargs=policy_kwargs(settings),
        observation_space=MemoryCanvas(config, cell_px).space,
        action_space=gym.spaces.Discrete(config.num_poses),
        rollout_buffer_class=DictRolloutBuffer,
        clip_range=ConstantSchedule(float(train["clip_range"])),
        lr_schedule=ConstantSchedule(float(train["learning_rate"])),
        _last_obs=None,
        _last_episode_starts=None,
        ep_info_buffer=None,
        ep_success_buffer=None,
    )


def load_ppo(
    path: str | Path = DEFAULT_CHECKPOINT, expect: SearchConfig | None = None
) -> PPOPolicy:
    """Load ``<name>.zip`` and the ``<name>.json`` beside it into a ``PPOPolicy``.

    With ``expect``, refuse a checkpoint trained for another task configuration
    (the memory's shape alone cannot tell, e.g., 4 cm from 5 cm cubes). Nothing in
    the zip is unpickled: SB3 stores the policy class, its arguments, the spaces and
    schedules with cloudpickle (loading those runs code), so the suite gives every one
    of them itself (``custom_objects``, rebuilt from ``model.json``) and refuses a zip
    holding any other pickled object; the weights load with ``weights_only=True``.
    """
    path = Path(path)
    meta_path = path.with_suffix(".json")
    if not path.is_file():
        raise FileNotFoundError(
            f"no PPO checkpoint at {path}; train one with `python -m baselines.ppo train`"
        )
    if not meta_path.is_file():
        raise FileNotFoundError(f"PPO checkpoint {path} has no {meta_path.name} beside it")
    try:
        meta = json.loads(meta_path.read_text())
        config = SearchConfig.from_dict(meta["search_config"])
        cell_px = int(meta["cell_px"])
        fmt = meta["format"]
    except Exception as exc:  # bad JSON, missing keys, bad config: one message for the user
        raise PPOCheckpointError(f"{meta_path} is damaged or not a PPO checkpoint: {exc}") from exc
    check_format(fmt, CHECKPOINT_FORMAT, str(meta_path), "retrain", PPOCheckpointError)
    if meta.get("fingerprint") != config.fingerprint():
        raise PPOCheckpointError(
            f"{meta_path}: configuration fingerprint {meta.get('fingerprint')} does not match "
            f"its configuration ({config.fingerprint()}); the task version changed: retrain"
        )
    if expect is not None:
        remedy = "retrain with `python -m baselines.ppo train`"
        expect.require_same(config, f"PPO checkpoint {path}", remedy, PPOCheckpointError)
    try:
        custom = _custom_objects(path, meta, config, cell_px)
        model = PPO.load(path, device="cpu", print_system_info=False, custom_objects=custom)
    except PPOCheckpointError:
        raise
    except Exception as exc:  # zip, pickle or tensor damage all mean the same to a user
        raise PPOCheckpointError(f"PPO checkpoint {path} is damaged or unreadable: {exc}") from exc
    return PPOPolicy(model, config, cell_px)
