"""A trained PPO model as an ``envs.policy.Policy``, and loading one from disk.

A checkpoint is ``<name>.zip`` (SB3's ``PPO.save``) with ``<name>.json`` beside it
(the task configuration, its fingerprint, the canvas cell size and
``CHECKPOINT_FORMAT``, and the variant, ``agent``); ``load_ppo`` refuses one that is
missing, damaged, made for another task configuration, whose weights hold NaN or
infinite values, or whose JSON names another variant than the zip holds.
"""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.utils import ConstantSchedule

from baselines.ppo.config import TrainConfig
from baselines.ppo.variants import Variant, get_variant
from envs.config import SearchConfig
from envs.errors import MissingFileError, UserError
from envs.io import refuse_non_finite
from envs.runs import check_format
from envs.scene import validate_action
from envs.threads import GLOBAL_RANDOM_STREAM

__all__ = ["CHECKPOINT_FORMAT", "DEFAULT_CHECKPOINT", "PPOCheckpointError", "PPOPolicy", "load_ppo"]

CHECKPOINT_FORMAT = 1
"""Bumped when the memory observation or the JSON beside a checkpoint changes meaning."""

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent.parent / "checkpoints" / "ppo_default.zip"
"""The shipped checkpoint (``baselines/checkpoints/ppo_default.zip``)."""


class PPOCheckpointError(UserError):
    """A PPO checkpoint that is missing, damaged, or made for another configuration."""


class PPOPolicy:
    """A trained PPO model (any ``variants.VARIANTS``) as an ``envs.policy.Policy``:
    the most probable action (SB3's ``deterministic=True``), or with ``sample`` an action
    drawn from the policy, from a torch stream of its own seeded by ``reset``'s seed (the
    episode seed), so the same seeds give the same episode and torch's global stream is
    left untouched.

    It keeps its own observation builder (the memory canvas, or ``TaskView`` and the
    LSTM state for ``ppo-lstm``), fed from the raw observations given to ``act``, so it
    runs on the unwrapped live task or view bank exactly as the hand-written baselines do.
    ``ppo-mask`` gets the unvisited-pose mask it was trained with.
    """

    def __init__(
        self,
        model: Any,
        config: SearchConfig,
        cell_px: int = 8,
        algorithm: str = "ppo",
        sample: bool = False,
    ) -> None:
        self.variant = get_variant(algorithm)
        self.sample = sample
        self._rng_state = torch.Generator().manual_seed(0).get_state()
        self.name = algorithm
        self.model = model
        self.config = config
        self.memory = self.variant.observation(config, cell_px)
        if model.observation_space != self.memory.space:
            raise PPOCheckpointError(
                f"the model was built for observations {model.observation_space}, but "
                f"this task configuration gives {self.memory.space}"
            )
        self._target = 0
        self._lstm_state: Any = None
        self._episode_start = np.ones(1, dtype=bool)

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        """Start an episode; ``preferred`` is implied by ``target``; ``seed`` seeds the
        sampled actions (unused when greedy)."""
        self._rng_state = torch.Generator().manual_seed(int(seed)).get_state()
        self._target = int(target)
        self.memory.reset(self._target)
        self._lstm_state = None
        self._episode_start = np.ones(1, dtype=bool)

    def act(self, obs: dict[str, np.ndarray]) -> int:
        if int(obs["target"]) != self._target:
            raise UserError(
                f"observation asks for colour {int(obs['target'])} but reset() was given "
                f"{self._target}: call reset() at the start of every episode"
            )
        self.memory.update(obs)
        observation = self.memory.observation()
        if not self.sample:  # the most probable action draws nothing
            action = self._predict(observation)
        else:
            # SB3 samples from torch's global stream, which every thread of the process
            # shares (analysis.compare's workers)
            with GLOBAL_RANDOM_STREAM, torch.random.fork_rng(devices=[]):
                torch.set_rng_state(self._rng_state)
                action = self._predict(observation)
                self._rng_state = torch.get_rng_state()
        # Discrete(N) makes an off-grid action impossible; still, never hand the env
        # anything but a valid int (validate_action raises a clear error otherwise).
        return validate_action(np.asarray(action), self.config.num_poses)

    def _predict(self, observation: dict[str, np.ndarray]) -> Any:
        greedy = not self.sample
        if self.variant.recurrent:
            action, self._lstm_state = self.model.predict(
                observation,
                state=self._lstm_state,
                episode_start=self._episode_start,
                deterministic=greedy,
            )
            self._episode_start = np.zeros(1, dtype=bool)
            return action
        if self.variant.masked:
            unvisited = ~np.asarray(self.memory.visited, dtype=bool)
            mask = unvisited if unvisited.any() else np.ones_like(unvisited)
            return self.model.predict(observation, action_masks=mask, deterministic=greedy)[0]
        return self.model.predict(observation, deterministic=greedy)[0]


PICKLED_KEYS = (
    "_last_lstm_states",
    "policy_class",
    "policy_kwargs",
    "observation_space",
    "action_space",
    "rollout_buffer_class",
    "clip_range",
    "lr_schedule",
    "learning_rate",
    "_last_obs",
    "_last_episode_starts",
    "ep_info_buffer",
    "ep_success_buffer",
)
"""The entries SB3 pickles into a PPO zip; ``load_ppo`` supplies each one itself."""


def _custom_objects(
    path: Path, meta: dict[str, Any], config: SearchConfig, cell_px: int, variant: Variant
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
        cell_px=cell_px,
        channels=int(train["channels"]),
        value_hidden=int(train["value_hidden"]),
        lstm_hidden=int(train.get("lstm_hidden", 128)),
    )
    return dict(
        policy_class=variant.policy_class,
        policy_kwargs=variant.policy_kwargs(settings),
        observation_space=variant.observation(config, cell_px).space,
        action_space=gym.spaces.Discrete(config.num_poses),
        rollout_buffer_class=variant.rollout_buffer_class,
        _last_lstm_states=None,
        clip_range=ConstantSchedule(float(train["clip_range"])),
        lr_schedule=ConstantSchedule(float(train["learning_rate"])),
        learning_rate=float(train["learning_rate"]),  # rl-zoo pickles its (constant) rate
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
        raise MissingFileError(
            f"no PPO checkpoint at {path}; train one with `python -m baselines.ppo train`"
        )
    if not meta_path.is_file():
        raise MissingFileError(f"PPO checkpoint {path} has no {meta_path.name} beside it")
    try:
        meta = json.loads(meta_path.read_text())
        config = SearchConfig.from_dict(meta["search_config"])
        cell_px = int(meta["cell_px"])
        fmt = meta["format"]
        recorded = meta.get("agent")  # checkpoints from before variants record none
        if recorded is not None:
            get_variant(recorded)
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
    variant = saved_variant(path)
    if recorded is not None and recorded != variant.name:
        raise PPOCheckpointError(
            f"{meta_path} says its model is {recorded}, but {path} holds a {variant.name} "
            f"model ({variant.library}): the two files do not belong together"
        )
    try:
        custom = _custom_objects(path, meta, config, cell_px, variant)
        model = variant.algorithm.load(
            path, device="cpu", print_system_info=False, custom_objects=custom
        )
    except PPOCheckpointError:
        raise
    except Exception as exc:  # zip, pickle or tensor damage all mean the same to a user
        raise PPOCheckpointError(f"PPO checkpoint {path} is damaged or unreadable: {exc}") from exc
    # a NaN policy still picks actions (always the same ones): refuse it rather than measure it
    remedy = "the model is unusable (its training diverged): retrain it"
    refuse_non_finite(
        model.policy.state_dict(), f"PPO checkpoint {path}", remedy, PPOCheckpointError
    )
    return PPOPolicy(model, config, cell_px, variant.name)


def _weight_names(path: Path, what: str) -> list[str]:
    """The names of a model zip's policy weights (loaded ``weights_only``: nothing unpickled)."""
    try:
        with zipfile.ZipFile(path) as archive, archive.open("policy.pth") as fh:
            weights = torch.load(io.BytesIO(fh.read()), map_location="cpu", weights_only=True)
    except Exception as exc:
        raise PPOCheckpointError(f"{what} {path} is damaged or unreadable: {exc}") from exc
    return list(weights)


def _saved_class_names(path: Path) -> str:
    """What SB3's ``data`` entry of a zip says, in plain JSON, about its policy and rollout
    buffer classes: their modules and the names of their methods (nothing unpickled)."""
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except Exception as exc:
        raise PPOCheckpointError(f"PPO checkpoint {path} is damaged or unreadable: {exc}") from exc
    words: list[str] = []
    for key in ("policy_class", "rollout_buffer_class"):
        entry = data.get(key)
        if isinstance(entry, dict):  # e.g. '__init__': '<function MaskableGridPolicy.__init__ ...>'
            words += [str(v) for k, v in entry.items() if k not in (":serialized:", "__doc__")]
    return " ".join(words)


def saved_variant(path: Path) -> Variant:
    """The PPO variant a model zip holds, from the zip alone (nothing unpickled).

    Checkpoints from before ``model.json`` recorded its ``agent`` say it nowhere else, and
    a ``model.json`` may sit beside another variant's zip: the weights' names tell a
    recurrent policy (an actor LSTM) apart, and the saved policy and rollout buffer
    classes (``MaskableGridPolicy``, ``MaskableDictRolloutBuffer``) a maskable one, whose
    weights are ``ppo``'s.
    """
    if any(name.startswith("lstm_actor.") for name in _weight_names(path, "PPO checkpoint")):
        return get_variant("ppo-lstm")
    return get_variant("ppo-mask" if "Maskable" in _saved_class_names(path) else "ppo")


def zoo_variant(path: Path) -> Variant:
    """The variant of an rl-zoo model zip, from its weights' names (``weights_only``, nothing
    unpickled): RecurrentPPO (``ppo_lstm.yml``) has an actor LSTM, PPO (``ppo.yml``) none."""
    recurrent = any(name.startswith("lstm_actor.") for name in _weight_names(path, "rl-zoo model"))
    return get_variant("ppo-lstm" if recurrent else "ppo")


def load_zoo(path: str | Path, config: SearchConfig) -> PPOPolicy:
    """A model trained by rl-baselines3-zoo with ``baselines/zoo/ppo.yml`` (PPO) or
    ``ppo_lstm.yml`` (RecurrentPPO), its ``<env>.zip``, as a ``PPOPolicy``; nothing is
    unpickled, as in ``load_ppo``.

    A zoo model has no ``model.json``: the caller's task configuration is assumed, and only
    the observation shape is checked (a model for another grid is refused).
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"no rl-zoo model at {path} (logs/<algo>/<env>_<n>/<env>.zip)")
    # the zoo files hold the training command's defaults (network, view size, clip, rate)
    defaults = TrainConfig()
    meta = dict(train_config=dataclasses.asdict(defaults))
    variant = zoo_variant(path)
    try:
        custom = _custom_objects(path, meta, config, defaults.cell_px, variant)
        model = variant.algorithm.load(
            path, device="cpu", print_system_info=False, custom_objects=custom
        )
    except PPOCheckpointError:
        raise
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PPOCheckpointError(
            f"rl-zoo model {path} does not fit this task ({config.grid_rows} x "
            f"{config.grid_cols} poses) or is damaged: {first}"
        ) from exc
    policy = PPOPolicy(model, config, defaults.cell_px, variant.name)
    policy.name = "zoo"
    return policy
