"""Is `ppo-lstm`'s failure on a level its action head? The same head, with and without the LSTM.

    python benchmarks/lstm_head_check.py --level large --arm memoryless [--steps 1000000]
    python benchmarks/lstm_head_check.py --level large --arm recurrent --steps 2000000

Both arms train on `ppo-lstm`'s own observation (``TaskView``: the latest view at 8 x 8 px,
its pose and the target colour; no canvas) with `ppo`'s hyperparameters
(``TrainConfig``'s defaults) and `ppo-lstm`'s pose-relative action head:

* ``recurrent``: the shipped `ppo-lstm` (sb3-contrib ``RecurrentPPO``,
  ``TaskViewLstmPolicy``), for as many steps as asked;
* ``memoryless``: SB3 ``PPO`` with the same extractor, the same 64-unit policy layer and
  the same pose-relative head (``TaskViewRelativePolicy`` below), and no LSTM: it can
  reach a cube it sees, and cannot remember where it looked.

* ``rule``: no learning; a hand-written rule on the same observation reads the target's
  colour in the 8 x 8 view and takes the pose-relative offset of its centroid (the one
  logit the head would need), else a random unvisited pose: what the view carries.

``--head`` picks the memoryless arm's head: ``relative`` (`ppo-lstm`'s), ``pooled`` (that
plus one detector shared by the 9 offsets of a low view), ``regions`` (SB3's absolute
head plus that detector), ``cells`` (`ppo`'s per-cell head read from the latest view
only) or ``cells-visited`` (that plus `ppo`'s visited mask in the observation: the one
memory `ppo` has and this observation lacks). With ``--arm recurrent``, ``--head`` is
``relative`` (shipped) or ``cells`` (``TaskViewLstmCellsPolicy``: ``LatestViewCells``,
the per-cell head whose grid also gets a per-cell projection of the LSTM's latent, the
recurrent counterpart of the visited mask; the LSTM stays the only memory). ``--steps 0``
evaluates the untrained policy; ``--set`` changes ``TrainConfig``'s float settings.
Besides the search / reach split, it reports the policy's probability on the poses the
latest low view shows, with and without the target in that view, and on the goal
(``in_view_mass``).

If the memoryless arm learns to reach a cube in view where the recurrent one does not, the
head is not what fails: the recurrent training is. Each arm prints its training curve
(sampled episode length and entropy every 100k steps) and, on the level's dev scenes with
sampled actions, mean steps, success, and the search / reach split of
``benchmarks/search_phases.py``. Nothing here is in the core: the shipped ``ppo-lstm`` is
the recurrent arm at 1 M steps.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import time
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.policies import RecurrentMultiInputActorCriticPolicy
from search_phases import split_phases
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn
from torch.nn import functional as F

from baselines.ppo.config import TrainConfig
from baselines.ppo.memory import high_pose_cells
from baselines.ppo.network import cell_encoder_layers, grid_mixer_layers
from baselines.ppo.train import RandomSceneTarget, ScaleReward, build_ppo, training_envs
from baselines.ppo.variants import (
    TaskView,
    TaskViewExtractor,
    TaskViewLstmPolicy,
    TaskViewObservation,
    get_variant,
    offset_classes,
    square_layout,
)
from envs.levels import LEVELS, bank_path
from envs.policy import episode_seed, run_episode
from envs.scene import validate_action
from envs.splits import parse_seeds
from envs.view_bank import ViewBank, ViewBankSearchEnv


class TaskViewRelativePolicy(MultiInputActorCriticPolicy):
    """`ppo-lstm`'s network less its LSTM: ``TaskViewExtractor``, a 64-unit policy layer
    and the pose-relative head of ``TaskViewLstmPolicy`` (scored from the policy latent and
    the latest view's features), computed the same way."""

    offset_class: torch.Tensor

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        side, high_side = square_layout(int(self.action_space.n))  # type: ignore[attr-defined]
        classes = torch.as_tensor(offset_classes(side, high_side))
        self.register_buffer("offset_class", classes, persistent=False)
        width = self.mlp_extractor.latent_dim_pi + self.features_dim
        self.offset_net = nn.Linear(width, int(classes.max()) + 1)
        if self.ortho_init:
            self.offset_net.apply(partial(self.init_weights, gain=0.01))
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )
        self._obs: Any = None

    def forward(self, obs: Any, *args: Any, **kwargs: Any) -> Any:
        self._obs = obs
        return super().forward(obs, *args, **kwargs)

    def get_distribution(self, obs: Any) -> Any:
        self._obs = obs
        return super().get_distribution(obs)

    def evaluate_actions(self, obs: Any, actions: torch.Tensor) -> Any:
        self._obs = obs
        return super().evaluate_actions(obs, actions)

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Any:
        obs, self._obs = self._obs, None
        if obs is None or obs["pose"].shape[0] != latent_pi.shape[0]:
            raise RuntimeError("the pose-relative head needs the observations of its latent")
        view = super(ActorCriticPolicy, self).extract_features(obs, self.pi_features_extractor)
        offsets = self.offset_class[obs["pose"].argmax(dim=1)]
        relative = self._offset_logits(latent_pi, view).gather(1, offsets)
        logits = self.action_net(latent_pi) + relative
        return self.action_dist.proba_distribution(action_logits=logits)

    def _offset_logits(self, latent_pi: torch.Tensor, view: torch.Tensor) -> torch.Tensor:
        """(B, offsets + 1): the logit of each offset class."""
        return self.offset_net(torch.cat([latent_pi, view], dim=1))


class TaskViewPooledPolicy(TaskViewRelativePolicy):
    """``TaskViewRelativePolicy`` plus one detector shared by the 9 offsets of a low view:
    the view average-pooled to 3 x 3 regions (one per cell it shows), each region's colour
    and the target one-hot through the same small MLP, added to its offset's logit (as
    ``ppo``'s one convolution scores every canvas cell). Low-pose grids only."""

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        if int(self.offset_class.max()) + 1 != 10:
            raise ValueError("the pooled heads work on low-pose grids only (no high views)")
        self.region_net = nn.Sequential(nn.Linear(6, 16), nn.ReLU(), nn.Linear(16, 1))
        if self.ortho_init:
            self.region_net[-1].apply(partial(self.init_weights, gain=0.01))
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Any:
        obs = self._obs
        if obs is None or obs["pose"].shape[0] != latent_pi.shape[0]:
            raise RuntimeError("the pose-relative head needs the observations of its latent")
        regions = F.adaptive_avg_pool2d(obs["image"].float() / 255.0, 3)  # (B, 3, 3, 3)
        regions = regions.flatten(2).transpose(1, 2)  # (B, 9, 3): offset 3 (dr + 1) + dc + 1
        target = obs["target"].float().unsqueeze(1).expand(-1, 9, -1)
        score = self.region_net(torch.cat([regions, target], dim=2)).squeeze(2)  # (B, 9)
        self._region = torch.cat([score, torch.zeros_like(score[:, :1])], dim=1)  # + elsewhere
        return super()._get_action_dist_from_latent(latent_pi)

    def _offset_logits(self, latent_pi: torch.Tensor, view: torch.Tensor) -> torch.Tensor:
        return super()._offset_logits(latent_pi, view) + self._region


class TaskViewRegionsPolicy(TaskViewPooledPolicy):
    """``TaskViewPooledPolicy`` without the learnt per-offset term: besides the absolute
    logits (SB3's head on the latent), an offset's logit comes from what its region of the
    view shows only, as a canvas cell's from its content (``offset_net`` is left unused)."""

    def _offset_logits(self, latent_pi: torch.Tensor, view: torch.Tensor) -> torch.Tensor:
        return self._region


def build_cells_head(policy: Any) -> None:
    """Give a built policy ``ppo``'s per-cell head on the latest view (``cells_logits``):
    ``GridMemoryExtractor``'s cell encoder (two strided convolutions, one feature vector per
    view) and two 3 x 3 convolutions over the grid ending in a 1 x 1 score per cell, as
    ``CellLogits`` scores the canvas. Low-pose grids only (the recurrent arm's cells head,
    ``LatestViewCells``, also takes high views)."""
    if int(policy.offset_class.max()) + 1 != 10:
        raise ValueError("the cells head works on low-pose grids only (no high views)")
    policy.side = square_layout(int(policy.action_space.n))[0]
    channels = 32
    policy.cell_encoder = nn.Sequential(*cell_encoder_layers(8, channels), nn.Flatten())
    policy.with_visited = "visited" in policy.observation_space.spaces
    in_channels = channels + 1 + policy.with_visited + 3
    policy.grid_net = nn.Sequential(
        *grid_mixer_layers(in_channels, channels), nn.Conv2d(channels, 1, kernel_size=1)
    )
    if policy.ortho_init:
        policy.grid_net[-1].apply(partial(policy.init_weights, gain=0.01))
    policy.optimizer = policy.optimizer_class(
        policy.parameters(), lr=policy.lr_schedule_start, **policy.optimizer_kwargs
    )


def cells_logits(policy: Any, obs: Any, latent_pi: torch.Tensor) -> torch.Tensor:
    """(B, N): each pose's logit, SB3's absolute head on the latent plus the per-cell head
    of ``build_cells_head`` over a grid holding the latest view's features at its pose's
    cell (no view yet: an empty grid), where that is, the visited mask if the observation
    has one, and the target one-hot."""
    if obs is None or obs["pose"].shape[0] != latent_pi.shape[0]:
        raise RuntimeError("the cells head needs the observations of its latent")
    batch, cells = latent_pi.shape[0], policy.side * policy.side
    features = policy.cell_encoder(obs["image"].float() / 255.0)  # (B, C)
    pose = obs["pose"].argmax(dim=1)
    placed = (pose < cells).float()
    where = F.one_hot(pose.clamp(max=cells - 1), cells).float() * placed[:, None]
    grid = features[:, :, None] * where[:, None, :]  # (B, C, cells)
    target = obs["target"].float()[:, :, None].expand(-1, -1, cells)
    marks = [where[:, None, :]]
    if policy.with_visited:  # ppo's visited channel: a memory of where it looked
        marks.append(obs["visited"].float()[:, None, :cells])
    grid = torch.cat([grid, *marks, target], dim=1).reshape(batch, -1, policy.side, policy.side)
    return policy.action_net(latent_pi) + policy.grid_net(grid).flatten(1)


class TaskViewCellsPolicy(TaskViewRelativePolicy):
    """``ppo``'s per-cell head read from the latest view only (``build_cells_head`` without
    a memory: earlier views are not in the grid). Pose ``p``'s logit is that plus the
    absolute one (SB3's head on the latent); the learnt per-offset term is left out."""

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        self.lr_schedule_start = lr_schedule(1)
        build_cells_head(self)

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Any:
        obs, self._obs = self._obs, None
        logits = cells_logits(self, obs, latent_pi)
        return self.action_dist.proba_distribution(action_logits=logits)


class LatestViewCells(nn.Module):
    """The recurrent arm's per-cell scores (``--arm recurrent --head cells``): ``ppo``'s
    per-cell head on the latest view and the LSTM's latent, with no canvas.

    The latest view goes through ``ppo``'s cell encoder (``cell_encoder_layers``: one
    feature vector per view) and is placed at its pose's cell of an otherwise empty grid (a
    high pose: the cell under it, marked apart); the LSTM's latent is projected to
    ``memory_width`` channels per cell, so what it holds about a cell reaches that cell's
    score as ``ppo``'s visited channel does; the target colour joins every cell.
    Two 3 x 3 convolutions and a 1 x 1 score per cell give the low poses' logits, a second
    1 x 1 score read at the cell under each the high poses', as ``CellLogits`` scores the
    canvas. The LSTM is still the only memory: the grid holds only the latest view.

    Measured on ``large`` (``docs/experiments.md``): it collapses as the pose-relative head
    did (two training seeds), where the same head with ``ppo``'s visited mask in place of
    the latent's projection learns: the LSTM's memory, not the head, is what fails.
    """

    under: torch.Tensor
    """(N + 1,): the grid cell of each pose (a high pose: the cell under it; row N: none)."""
    kind: torch.Tensor
    """(N + 1,): each pose's kind, 1 low, 2 high, 0 "no view yet"."""

    def __init__(
        self,
        num_poses: int,
        n_colours: int,
        latent_dim: int,
        cell_px: int = 8,
        channels: int = 32,
        memory_width: int = 8,
    ) -> None:
        super().__init__()
        side, high_side = square_layout(num_poses)
        self.side, self.cells = side, side * side
        self.high_cells = high_pose_cells(side, side, high_side * high_side)
        # each pose's cell and kind, with a last row for "no view yet" (an empty grid)
        under = list(range(self.cells)) + self.high_cells + [0]
        kind = [1] * self.cells + [2] * len(self.high_cells) + [0]
        self.register_buffer("under", torch.as_tensor(under), persistent=False)
        self.register_buffer("kind", torch.as_tensor(kind), persistent=False)
        self.encoder = nn.Sequential(*cell_encoder_layers(cell_px, channels), nn.Flatten())
        self.memory_width = memory_width
        self.memory = nn.Linear(latent_dim, memory_width * self.cells)
        marks = 1 + bool(self.high_cells)  # where a low view is, where a high one is
        in_channels = channels + marks + memory_width + n_colours
        self.grid = nn.Sequential(*grid_mixer_layers(in_channels, channels))
        self.score = nn.Conv2d(channels, 1, kernel_size=1)
        self.high_score = nn.Conv2d(channels, 1, kernel_size=1) if self.high_cells else None

    def forward(
        self, image: torch.Tensor, pose: torch.Tensor, target: torch.Tensor, latent: torch.Tensor
    ) -> torch.Tensor:
        """(B, N) logits from the latest view (B, 3, px, px) in [0, 1], its pose one-hot
        (B, N + 1), the target one-hot (B, colours) and the LSTM's policy latent (B, L)."""
        batch = image.shape[0]
        index = pose.argmax(dim=1)
        cell = F.one_hot(self.under[index], self.cells).float()  # (B, cells)
        kind = self.kind[index]
        low, high = cell * (kind == 1).float()[:, None], cell * (kind == 2).float()[:, None]
        features = self.encoder(image)[:, :, None] * (low + high)[:, None, :]  # (B, C, cells)
        planes = [features, low[:, None]] + ([high[:, None]] if self.high_cells else [])
        planes.append(self.memory(latent).reshape(batch, self.memory_width, self.cells))
        planes.append(target[:, :, None].expand(-1, -1, self.cells))
        hidden = self.grid(torch.cat(planes, dim=1).reshape(batch, -1, self.side, self.side))
        logits = self.score(hidden).flatten(1)
        if self.high_score is None:
            return logits
        return torch.cat([logits, self.high_score(hidden).flatten(1)[:, self.high_cells]], dim=1)


class TaskViewLstmCellsPolicy(TaskViewLstmPolicy):
    """`ppo-lstm`'s network (extractor, LSTM, 64-unit policy layer, SB3's absolute head) with
    ``LatestViewCells`` in place of its pose-relative term: pose ``p``'s logit is SB3's
    absolute one plus the cell scores of the latest view and the LSTM's latent. The LSTM
    stays the only memory."""

    def _build(self, lr_schedule: Any) -> None:
        # SB3's recurrent network alone: the pose-relative head is not built
        RecurrentMultiInputActorCriticPolicy._build(self, lr_schedule)
        self.cell_net = LatestViewCells(
            int(self.action_space.n),
            int(np.prod(self.observation_space["target"].shape or ())),
            self.mlp_extractor.latent_dim_pi,
        )
        if self.ortho_init:  # SB3's small output gain: a near-uniform policy at start
            for score in (self.cell_net.score, self.cell_net.high_score):
                if score is not None:
                    score.apply(partial(self.init_weights, gain=0.01))
        self.optimizer = self.optimizer_class(
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )
        self._obs = None

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Any:
        obs, self._obs = self._obs, None  # one latent, one batch: never reuse a stale one
        if obs is None or obs["pose"].shape[0] != latent_pi.shape[0]:
            raise RuntimeError("the cells head needs the observations of its latent")
        image = preprocess_obs(obs, self.observation_space, self.normalize_images)["image"]
        cells = self.cell_net(image, obs["pose"], obs["target"], latent_pi)
        logits = self.action_net(latent_pi) + cells
        return self.action_dist.proba_distribution(action_logits=logits)


class TaskViewVisited(TaskView):
    """``TaskView`` plus ``ppo``'s visited mask (N,): which poses were looked from. Not
    `ppo-lstm`'s observation: the ``cells-visited`` arm tests whether that memory is what
    lets PPO learn a level."""

    @property
    def space(self) -> Any:
        space = super().space
        space.spaces["visited"] = gym.spaces.Box(0.0, 1.0, (self.num_poses,), np.float32)
        return space

    def observation(self) -> dict[str, np.ndarray]:
        return {**super().observation(), "visited": self._visited.astype(np.float32)}


class VisitedObservation(TaskViewObservation):
    builder = TaskViewVisited


class TaskViewVisitedExtractor(TaskViewExtractor):
    """``TaskViewExtractor``'s features plus the visited mask, for the ``relative-visited``
    arm: `ppo-lstm`'s head and network with the memory handed to them (policy and value)."""

    def __init__(self, observation_space: gym.spaces.Dict, channels: int = 32) -> None:
        super().__init__(observation_space, channels)
        self._features_dim += int(np.prod(observation_space["visited"].shape or ()))

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([super().forward(observations), observations["visited"]], dim=1)


HEADS = dict(
    relative=TaskViewRelativePolicy,
    pooled=TaskViewPooledPolicy,
    regions=TaskViewRegionsPolicy,
    cells=TaskViewCellsPolicy,
    **{"cells-visited": TaskViewCellsPolicy, "relative-visited": TaskViewRelativePolicy},
)
"""The memoryless arm's heads, by ``--head``."""

VISITED_HEADS = ("cells-visited", "relative-visited")
"""The arms whose observation adds the visited mask (``TaskViewVisited``)."""


class SampledTaskViewPolicy:
    """A trained memoryless model as an ``envs.policy.Policy``, sampling its actions from
    a torch stream seeded by the episode seed (as ``PPOPolicy.sample`` does)."""

    def __init__(self, model: Any, view: TaskView, name: str = "memoryless") -> None:
        self.model, self.view, self.name = model, view, name
        self._generator = torch.Generator()
        self.classes = offset_classes(*square_layout(view.num_poses))
        self.trace: list[tuple[int, np.ndarray]] = []
        """(pose of the latest view, the policy's probabilities) of this episode's decisions."""

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self.view.reset(int(target))
        self._generator.manual_seed(int(seed))
        self.trace = []

    def act(self, obs: dict[str, np.ndarray]) -> int:
        self.view.update(obs)
        tensors, _ = self.model.policy.obs_to_tensor(self.view.observation())
        with torch.no_grad():
            probs = self.model.policy.get_distribution(tensors).distribution.probs[0]
        self.trace.append((int(obs["pose_index"]), probs.numpy().copy()))
        action = torch.multinomial(probs, 1, generator=self._generator)
        return validate_action(action.numpy(), self.view.num_poses)


def in_view_mass(
    classes: np.ndarray, trace: list[tuple[int, np.ndarray]], goal: int
) -> tuple[list[float], list[float], list[float]]:
    """From the decisions after a low view: the policy's probability on the poses that view
    shows, when it does not show the target (they cannot be the goal) and when it does; and
    then its probability on the goal."""
    elsewhere = int(classes.max())
    without, with_target, on_goal = [], [], []
    for pose, probs in trace:
        if pose >= classes.shape[1] or classes[pose, pose] == elsewhere:
            continue  # no view yet, or a high view
        shown = classes[pose] != elsewhere
        if shown[goal]:
            with_target.append(float(probs[shown].sum()))
            on_goal.append(float(probs[goal]))
        else:
            without.append(float(probs[shown].sum()))
    return without, with_target, on_goal


class ViewRule:
    """The ``rule`` arm: on ``TaskView``'s 8 x 8 view, pixels whose target channel exceeds
    the other two by ``margin`` are the target; go to the pose at the offset (``offset_classes``)
    of their centroid's third of the view, if unvisited; else a random unvisited pose."""

    name = "rule"

    def __init__(self, view: TaskView, margin: int = 80) -> None:
        self.view, self.margin = view, margin
        self.classes = offset_classes(*square_layout(view.num_poses))
        self._rng = np.random.default_rng(0)
        self._target = 0

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self.view.reset(int(target))
        self._target, self._rng = int(target), np.random.default_rng(seed)

    def act(self, obs: dict[str, np.ndarray]) -> int:
        self.view.update(obs)
        pose, visited = int(obs["pose_index"]), self.view.visited
        image = self.view.observation()["image"].astype(np.int64)  # (3, 8, 8)
        others = np.delete(image, self._target, axis=0).max(axis=0)
        rows, cols = np.nonzero(image[self._target] - others > self.margin)
        if pose < self.view.num_poses and len(rows):
            side = image.shape[-1]
            offset = 3 * int(rows.mean() * 3 // side) + int(cols.mean() * 3 // side)
            there = np.flatnonzero((self.classes[pose] == offset) & ~visited)
            if len(there):
                return int(there[0])
        return int(self._rng.choice(np.flatnonzero(~visited)))


class Curve(BaseCallback):
    """Sampled training episode length and policy entropy, one row per rollout."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[dict[str, float]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        episodes = list(self.model.ep_info_buffer or [])
        self.rows.append(
            dict(
                timesteps=self.num_timesteps,
                ep_len=float(np.mean([e["l"] for e in episodes])) if episodes else float("nan"),
                entropy=-self.logger.name_to_value.get("train/entropy_loss", float("nan")),
                explained_variance=self.logger.name_to_value.get(
                    "train/explained_variance", float("nan")
                ),
            )
        )


def ppo_settings(config: TrainConfig) -> dict[str, Any]:
    """``build_ppo``'s hyperparameters of ``config`` (``ppo``'s), for the arms it does not build."""
    names = (
        "learning_rate n_steps batch_size n_epochs gamma gae_lambda clip_range ent_coef "
        "vf_coef max_grad_norm"
    )
    return {name: getattr(config, name) for name in names.split()}


def train(
    level: str, arm: str, steps: int, seed: int, changes: dict[str, float], head: str = "relative"
) -> tuple[Any, Curve, float]:
    """The arm's model trained for ``steps`` env steps on the level's train bank, with
    ``changes`` to ``TrainConfig``'s (``ppo``'s) float settings."""
    config = TrainConfig(
        algorithm="ppo-lstm",
        seed=seed,
        total_timesteps=steps,
        **changes,  # type: ignore[arg-type]
        train_bank=bank_path(level, "train"),
        dev_bank=bank_path(level, "dev"),
    )
    bank = ViewBank.load(config.train_bank)
    indices = [bank.index_of(s) for s in parse_seeds(config.train_scenes)]
    venv = training_envs(config, bank, indices)  # TaskView observations, as ppo-lstm's
    if head in VISITED_HEADS:

        def make_env() -> Any:
            scenes = RandomSceneTarget(ViewBankSearchEnv(bank), indices)
            env = VisitedObservation(scenes, config.cell_px)
            return ScaleReward(Monitor(env), config.reward_scale)

        venv = DummyVecEnv([make_env for _ in range(config.n_envs)])
    model: Any
    if arm == "recurrent" and head == "cells":
        model = RecurrentPPO(
            TaskViewLstmCellsPolicy,
            venv,
            **ppo_settings(config),
            policy_kwargs=get_variant("ppo-lstm").policy_kwargs(config),
            seed=seed,
            device="cpu",
            verbose=0,
        )
    elif arm == "recurrent":  # the shipped network
        model = build_ppo(config, venv, seed=seed)
    else:
        model = PPO(
            HEADS[head],
            venv,
            **ppo_settings(config),
            policy_kwargs=dict(
                features_extractor_class=(
                    TaskViewVisitedExtractor if head == "relative-visited" else TaskViewExtractor
                ),
                features_extractor_kwargs=dict(channels=config.channels),
                net_arch=dict(pi=[64], vf=[config.value_hidden]),
            ),
            seed=seed,
            device="cpu",
            verbose=0,
        )
    curve = Curve()
    start = time.perf_counter()
    if steps:  # 0: the freshly built (untrained) policy
        model.learn(steps, callback=curve)
    return model, curve, time.perf_counter() - start


def evaluate(level: str, arm: str, model: Any, head: str = "relative") -> dict[str, float]:
    """Sampled actions on the level's dev scenes (their fixed targets, policy seed 0)."""
    from baselines.ppo.policy import PPOPolicy

    bank = ViewBank.load(bank_path(level, "dev"))
    config = bank.config
    policy: Any
    if arm == "rule":
        policy = ViewRule(TaskView(config))
    elif arm == "recurrent":
        policy = PPOPolicy(model, config, algorithm="ppo-lstm", sample=True)
    else:
        view = (TaskViewVisited if head in VISITED_HEADS else TaskView)(config)
        policy = SampledTaskViewPolicy(model, view, f"memoryless-{head}")
    env = ViewBankSearchEnv(bank)
    seeds = parse_seeds("dev")
    results: list[Any] = []
    masses: tuple[list[float], list[float], list[float]] = ([], [], [])
    for s in seeds:
        results.append(run_episode(env, policy, s, policy_seed=episode_seed(s)))
        if isinstance(policy, SampledTaskViewPolicy):
            found = in_view_mass(policy.classes, policy.trace, results[-1].goal_index)
            for kept, new in zip(masses, found, strict=True):
                kept.extend(new)
    search, revisits, reach, reached = split_phases(
        level, [(s, r.target, r.success, r.poses) for s, r in zip(seeds, results, strict=True)]
    )
    return dict(
        steps=float(np.mean([r.steps for r in results])),
        success=float(np.mean([r.success for r in results])),
        search=search,
        revisits=revisits,
        reach=reach,
        reached=reached,
        mass_without=float(np.mean(masses[0])) if masses[0] else float("nan"),
        mass_with=float(np.mean(masses[1])) if masses[1] else float("nan"),
        goal_prob=float(np.mean(masses[2])) if masses[2] else float("nan"),
        shows_target=len(masses[1]) / max(len(masses[0]) + len(masses[1]), 1),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--level", default="large", choices=list(LEVELS))
    parser.add_argument("--arm", default="memoryless", choices=["memoryless", "recurrent", "rule"])
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--head",
        default="relative",
        choices=list(HEADS),
        help="memoryless arm: relative (ppo-lstm's head); pooled (it plus a detector shared "
        "by the offsets); regions (SB3's absolute head plus that detector); cells (ppo's "
        "per-cell head on the latest view, plus the absolute head); cells-visited and "
        "relative-visited (those with ppo's visited mask in the observation). Recurrent "
        "arm: relative (shipped) or cells (the per-cell head with a per-cell projection of "
        "the LSTM's latent)",
    )
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="NAME=VALUE",
        help="change TrainConfig's float settings, e.g. ent_coef=0.001 max_grad_norm=5",
    )
    parser.add_argument("--csv", type=Path, help="write the training curve here")
    args = parser.parse_args()
    if args.steps < 0 or args.threads < 1:
        raise SystemExit("--steps must be at least 0 (0: untrained) and --threads at least 1")
    if args.arm == "recurrent" and args.head not in ("relative", "cells"):
        raise SystemExit(f"--arm recurrent takes --head relative or cells, not {args.head}")
    floats = {f.name for f in dataclasses.fields(TrainConfig) if f.type in (float, "float")}
    changes: dict[str, float] = {}
    for item in args.set:
        name, _, value = item.partition("=")
        if name not in floats:
            raise SystemExit(
                f"--set {item}: choose a float setting of TrainConfig: {sorted(floats)}"
            )
        changes[name] = float(value)
    torch.set_num_threads(args.threads)
    if args.arm == "rule":
        print(f"rule on {args.level}: {describe(evaluate(args.level, 'rule', None))}")
        return
    model, curve, wall_s = train(args.level, args.arm, args.steps, args.seed, changes, args.head)
    if args.csv and curve.rows:
        with open(args.csv, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(curve.rows[0]))
            writer.writeheader()
            writer.writerows(curve.rows)
    arm = f"{args.arm} ({args.head} head)" if args.arm != "rule" else args.arm
    print(
        f"{arm} on {args.level}, seed {args.seed}, "
        f"changes {changes or 'none'}: "
        f"{args.steps} steps in {wall_s:.0f} s"
    )
    print("| steps | training episode length | entropy | explained variance |")
    print("|---:|---:|---:|---:|")
    marks = list(range(100_000, args.steps + 1, 100_000)) or [args.steps] * bool(args.steps)
    for mark in marks:
        near = [r for r in curve.rows if mark - 20_000 < r["timesteps"] <= mark]
        if near:
            mean = {k: float(np.nanmean([r[k] for r in near])) for k in near[0]}
            print(
                f"| {mark:,} | {mean['ep_len']:.1f} | {mean['entropy']:.2f} | "
                f"{mean['explained_variance']:.2f} |"
            )
    print(f"sampled: {describe(evaluate(args.level, args.arm, model, args.head))}")


def describe(result: dict[str, float]) -> str:
    text = (
        f"dev {result['steps']:.2f} steps, {result['success']:.0%} success; "
        f"search {result['search']:.2f} (revisits {result['revisits']:.0%}), "
        f"reach {result['reach']:.2f} ({result['reached']:.0%} reached once seen)"
    )
    if np.isnan(result["mass_without"]):  # the rule draws no probabilities
        return text
    return text + (
        f"; probability on the poses a low view shows: {result['mass_without']:.3f} without "
        f"the target in it, {result['mass_with']:.3f} with it, {result['goal_prob']:.3f} "
        f"on its goal (means over the decisions after a low view; {result['shows_target']:.0%} "
        "of those views show the target)"
    )


if __name__ == "__main__":
    main()
