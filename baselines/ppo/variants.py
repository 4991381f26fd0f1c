"""The sb3-contrib variants of PPO: ``ppo-mask`` (MaskablePPO) and ``ppo-lstm`` (RecurrentPPO).

- ``ppo``: SB3 PPO on the memory canvas (``memory.MemoryCanvas``), per-cell action head.
- ``ppo-mask``: sb3-contrib ``MaskablePPO``, the same canvas and network, with the env's
  ``action_masks()`` (poses not yet visited) applied to the policy's logits in training
  and evaluation, so it never spends a step on a pose it has seen.
- ``ppo-lstm``: sb3-contrib ``RecurrentPPO`` on the task's own per-step observation
  (``TaskView``: the latest image, which pose it came from, the target colour) with no
  memory canvas: its LSTM must learn its own memory of what was seen where.

``Variant`` holds what differs between them: the algorithm class, the policy class, the
observation each sees, and the rollout buffer (needed to load a checkpoint without
unpickling it, ``policy.load_ppo``).
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple, cast

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import MaskablePPO, RecurrentPPO
from sb3_contrib.common.maskable.buffers import MaskableDictRolloutBuffer
from sb3_contrib.common.maskable.policies import MaskableMultiInputActorCriticPolicy
from sb3_contrib.common.recurrent.buffers import RecurrentDictRolloutBuffer
from sb3_contrib.common.recurrent.policies import RecurrentMultiInputActorCriticPolicy
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn
from torch.nn import functional as F

from baselines.ppo.config import LSTM_HEADS, TrainConfig
from baselines.ppo.memory import (
    MemoryCanvas,
    SearchMemory,
    check_cell_px,
    downsample,
    high_pose_cells,
)
from baselines.ppo.network import (
    GridActorCriticPolicy,
    cell_encoder_layers,
    cell_head,
    grid_defaults,
    grid_mixer_layers,
)
from baselines.ppo.network import policy_kwargs as grid_policy_kwargs
from envs.config import COLOURS, SearchConfig

__all__ = [
    "VARIANTS",
    "MaskableGridPolicy",
    "TaskView",
    "TaskViewExtractor",
    "LSTM_HEADS",
    "LatestViewCells",
    "TaskViewLstmPolicy",
    "TaskViewObservation",
    "Variant",
    "offset_classes",
    "square_layout",
]


class TaskView:
    """The task's observation of one step as ``ppo-lstm`` sees it (no memory of its own).

    - ``image``: (3, cell_px, cell_px) uint8, the latest view block-averaged to the
      resolution of one memory-canvas cell (``memory.downsample``), channels first (zeros
      before the first view): what ``ppo`` keeps of each view, without the keeping.
    - ``pose``: (N + 1,) float32 one-hot pose index of that view (N: none yet).
    - ``target``: (3,) float32 one-hot colour to find. The preferred image is left out:
      it is a function of the colour alone, and ``ppo`` is told the colour the same way.
    """

    def __init__(self, config: SearchConfig, cell_px: int = 8) -> None:
        check_cell_px(config, cell_px)
        self.config = config
        self.cell_px = cell_px
        self.num_poses = config.num_poses
        self._obs: dict[str, np.ndarray] = dict(
            image=np.zeros((3, cell_px, cell_px), np.uint8),
            pose=np.zeros(self.num_poses + 1, np.float32),
            target=np.zeros(len(COLOURS), np.float32),
        )
        self._visited = np.zeros(self.num_poses, bool)

    @property
    def space(self) -> gym.spaces.Dict:
        px = self.cell_px
        return gym.spaces.Dict(
            image=gym.spaces.Box(0, 255, (3, px, px), dtype=np.uint8),
            pose=gym.spaces.Box(0.0, 1.0, (self.num_poses + 1,), dtype=np.float32),
            target=gym.spaces.Box(0.0, 1.0, (len(COLOURS),), dtype=np.float32),
        )

    def reset(self, target: int) -> None:
        if not 0 <= int(target) < len(COLOURS):
            raise ValueError(f"target must be a colour index 0..{len(COLOURS) - 1}, got {target}")
        for value in self._obs.values():
            value.fill(0)
        self._obs["target"][int(target)] = 1.0
        self._obs["pose"][self.num_poses] = 1.0
        self._visited.fill(False)

    def update(self, obs: dict[str, Any]) -> None:
        index = int(obs["pose_index"])
        if not 0 <= index <= self.num_poses:
            raise ValueError(f"pose_index {index} is outside 0..{self.num_poses}")
        self._obs["image"][:] = downsample(np.asarray(obs["image"]), self.cell_px).transpose(
            2, 0, 1
        )
        self._obs["pose"].fill(0.0)
        self._obs["pose"][index] = 1.0
        if index < self.num_poses:
            self._visited[index] = True

    def observation(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self._obs.items()}

    @property
    def visited(self) -> np.ndarray:
        return self._visited.copy()


class TaskViewObservation(SearchMemory):
    """Gives an env with the task's spaces the ``TaskView`` observation (``ppo-lstm``)."""

    builder = TaskView


class TaskViewExtractor(BaseFeaturesExtractor):
    """The latest (cell_px-sized) view through a small MLP, joined with the pose and target
    one-hots; the LSTM after it is the only memory. At 8 px a view is 192 numbers, the
    same a canvas cell holds (measured: a CNN over the full 64 px view trained at about
    210 env steps per second here, too slow for the 1 M-step budget)."""

    def __init__(self, observation_space: gym.spaces.Dict, channels: int = 32) -> None:
        pixels = int(np.prod(observation_space["image"].shape or ()))
        extra = int(
            np.prod(observation_space["pose"].shape or ())
            + np.prod(observation_space["target"].shape or ())
        )
        hidden = 4 * channels
        super().__init__(observation_space, hidden + extra)
        self.view = nn.Sequential(nn.Flatten(), nn.Linear(pixels, hidden), nn.ReLU())

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        features = self.view(observations["image"])  # SB3 already scaled uint8 to [0, 1]
        return torch.cat([features, observations["pose"], observations["target"]], dim=1)


def square_layout(num_poses: int) -> tuple[int, int]:
    """(grid side, high-grid side) of a task with ``num_poses`` poses: a square grid of low
    poses plus, on the zoom level, a smaller square grid of high ones (the largest grid that
    fits wins, so 34 poses are 5 x 5 + 3 x 3, not 3 x 3 + 5 x 5)."""
    for side in range(int(num_poses**0.5), 0, -1):
        high = int(round((num_poses - side * side) ** 0.5))
        if high * high == num_poses - side * side and (high == 0 or (side - high) % 2 == 0):
            return side, high
    raise ValueError(f"{num_poses} poses are not a square grid (plus a centred high grid)")


def offset_classes(side: int, high_side: int) -> np.ndarray:
    """(N + 1, N) int64: which pose-relative logit each target pose takes, for each pose the
    latest view came from (row N: no view yet).

    From a low pose at cell (r, c) the view shows the 3 x 3 cells around it, so a target
    cell at offset (dr, dc) with |dr|, |dc| <= 1 gets logit 3 (dr + 1) + (dc + 1); from a
    high pose the 5 x 5 cells around the cell under it get 9 + 5 (dr + 2) + (dc + 2). Every
    other (view, target) pair, high targets and the first decision take the last logit,
    "elsewhere", and only their absolute logits tell them apart.
    """
    cells = side * side
    num_poses = cells + high_side * high_side
    elsewhere = 9 + (25 if high_side else 0)
    classes = np.full((num_poses + 1, num_poses), elsewhere, np.int64)
    under = list(range(cells)) + high_pose_cells(side, side, high_side * high_side)
    for current, cell in enumerate(under):
        reach, first = (1, 0) if current < cells else (2, 9)
        r, c = divmod(cell, side)
        for target in range(cells):
            dr, dc = target // side - r, target % side - c
            if abs(dr) <= reach and abs(dc) <= reach:
                width = 2 * reach + 1
                classes[current, target] = first + width * (dr + reach) + dc + reach
    return classes


class LatestViewCells(nn.Module):
    """``ppo-lstm``'s per-cell scores: ``ppo``'s per-cell head on the latest view and the
    LSTM's latent, with no canvas.

    The latest view goes through ``ppo``'s cell encoder (``cell_encoder_layers``: one
    feature vector per view) and is placed at its pose's cell of an otherwise empty grid (a high pose: the cell under it, marked apart); the LSTM's latent
    is projected to ``memory_width`` channels per cell, so what it holds about a cell reaches
    that cell's score as ``ppo``'s visited channel does; the target colour joins every cell.
    Two 3 x 3 convolutions and a 1 x 1 score per cell give the low poses' logits, a second
    1 x 1 score read at the cell under each the high poses', as ``CellLogits`` scores the
    canvas. The LSTM is still the only memory: the grid holds only the latest view.

    Measured on ``large`` (``benchmarks/lstm_head_check.py``, ``docs/experiments.md``): the
    same head without the latent's projection collapses as the pose-relative head did;
    with ``ppo``'s visited mask in its place it learns.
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


class TaskViewLstmPolicy(RecurrentMultiInputActorCriticPolicy):
    """``ppo-lstm``'s network: ``TaskViewExtractor``, the LSTM, a 64-unit policy layer, and
    an action head aligned with what the view shows.

    Pose ``p``'s logit is an absolute term (SB3's dense head on the LSTM's latent, one logit
    per pose) plus, by ``head``:

    - ``cells``: ``LatestViewCells``, ``ppo``'s per-cell head on the latest view, its grid
      also holding a per-cell projection of the LSTM's latent;
    - ``relative``: a pose-relative term, the offset of ``p`` from the cell of the latest
      view (``offset_classes``: 9 offsets a low view shows, 25 a high one, one "elsewhere"),
      scored from the LSTM's latent and the latest view's features.

    Either way "the cube is at the top of this view, look one cell up" is learnt once for
    every pose, as ``ppo``'s per-cell head has it; with the absolute head alone it is 25
    separate pose-offset pairs, and the policy stayed uniform over 1 M steps. On ``large``
    the relative head collapsed (it stops looking next to a view, the goal included) and
    the cells head learns (``docs/experiments.md``). The LSTM is still its only memory:
    the latest view is what the task shows now, not what was seen before.

    Unset arguments are the training command's defaults (``TrainConfig``), so rl-zoo can
    name it as a class (``baselines/zoo/ppo_lstm.yml``).
    """

    offset_class: torch.Tensor
    """(N + 1, N): ``offset_classes`` of the task, a buffer (the relative head)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        defaults = VARIANTS["ppo-lstm"].policy_kwargs(TrainConfig())
        kwargs = {**defaults, **kwargs}
        self.head = str(kwargs.pop("head"))
        self.cell_px = int(kwargs.pop("cell_px"))
        if self.head not in LSTM_HEADS:
            raise ValueError(f"unknown ppo-lstm head {self.head!r}; choose from {LSTM_HEADS}")
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        num_poses = int(self.action_space.n)  # type: ignore[attr-defined]
        if self.head == "cells":
            self.cell_net = LatestViewCells(
                num_poses,
                int(np.prod(self.observation_space["target"].shape or ())),  # type: ignore[index]
                self.mlp_extractor.latent_dim_pi,
                cell_px=self.cell_px,
            )
            if self.ortho_init:  # SB3's small output gain: a near-uniform policy at start
                for score in (self.cell_net.score, self.cell_net.high_score):
                    if score is not None:
                        score.apply(partial(self.init_weights, gain=0.01))
        else:
            side, high_side = square_layout(num_poses)
            classes = torch.as_tensor(offset_classes(side, high_side))
            # derived from the task's layout, so not saved: a checkpoint holds only weights
            self.register_buffer("offset_class", classes, persistent=False)
            width = self.mlp_extractor.latent_dim_pi + self.features_dim
            self.offset_net = nn.Linear(width, int(classes.max()) + 1)
            if self.ortho_init:
                self.offset_net.apply(partial(self.init_weights, gain=0.01))
        # rebuilt because the optimizer was created before the head existed
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )
        self._obs: Any = None

    # SB3 hands the action head the LSTM's latent only; the three ways in to it keep the
    # observations first (``predict`` goes through get_distribution).
    def forward(self, obs: Any, *args: Any, **kwargs: Any) -> Any:
        self._obs = obs
        return super().forward(obs, *args, **kwargs)

    def get_distribution(self, obs: Any, *args: Any, **kwargs: Any) -> Any:
        self._obs = obs
        return super().get_distribution(obs, *args, **kwargs)

    def evaluate_actions(self, obs: Any, *args: Any, **kwargs: Any) -> Any:
        self._obs = obs
        return super().evaluate_actions(obs, *args, **kwargs)

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Any:
        obs, self._obs = self._obs, None  # one latent, one batch: never reuse a stale one
        if obs is None or obs["pose"].shape[0] != latent_pi.shape[0]:
            raise RuntimeError(f"the {self.head} head needs the observations of its latent")
        logits = self.action_net(latent_pi)
        if self.head == "cells":
            scaled = preprocess_obs(obs, self.observation_space, self.normalize_images)
            image = cast(dict[str, torch.Tensor], scaled)["image"]  # a Dict space's: a dict
            logits = logits + self.cell_net(image, obs["pose"], obs["target"], latent_pi)
        else:
            # BaseModel's extract_features: SB3's preprocessing, then the view extractor
            view = super(ActorCriticPolicy, self).extract_features(obs, self.pi_features_extractor)
            offsets = self.offset_class[obs["pose"].argmax(dim=1)]
            logits = logits + self.offset_net(torch.cat([latent_pi, view], dim=1)).gather(
                1, offsets
            )
        return self.action_dist.proba_distribution(action_logits=logits)


class MaskableGridPolicy(MaskableMultiInputActorCriticPolicy):
    """``GridActorCriticPolicy``'s network (canvas CNN, per-cell logits) for MaskablePPO."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **grid_defaults(kwargs))

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        cell_head(self, lr_schedule)


class Variant(NamedTuple):
    """What one PPO variant is made of."""

    name: str
    """The agent's name in the registry and run folders."""
    library: str
    """Where its algorithm comes from (stated in model.json and the tables)."""
    masked: bool
    """Whether actions are masked to unvisited poses."""
    recurrent: bool
    """Whether the policy carries an LSTM state (and sees ``TaskView``, not the canvas)."""
    algorithm: Any
    """Its SB3 algorithm class (``PPO``, ``MaskablePPO``, ``RecurrentPPO``)."""
    policy_class: type
    """Its policy network class."""
    rollout_buffer_class: type
    """Its rollout buffer (needed to load a checkpoint without unpickling it)."""

    def policy_kwargs(self, settings: Any) -> dict[str, Any]:
        if self.recurrent:
            return dict(
                features_extractor_class=TaskViewExtractor,
                features_extractor_kwargs=dict(channels=int(settings.channels)),
                net_arch=dict(pi=[64], vf=[int(settings.value_hidden)]),
                lstm_hidden_size=int(settings.lstm_hidden),
                head=str(settings.lstm_head),
                cell_px=int(settings.cell_px),
            )
        return grid_policy_kwargs(settings)

    def observation(self, config: SearchConfig, cell_px: int) -> MemoryCanvas | TaskView:
        """A fresh builder of the observation this variant's policy reads."""
        return TaskView(config, cell_px) if self.recurrent else MemoryCanvas(config, cell_px)


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant(
            name="ppo",
            library="stable-baselines3 PPO",
            masked=False,
            recurrent=False,
            algorithm=PPO,
            policy_class=GridActorCriticPolicy,
            rollout_buffer_class=DictRolloutBuffer,
        ),
        Variant(
            name="ppo-mask",
            library="sb3-contrib MaskablePPO",
            masked=True,
            recurrent=False,
            algorithm=MaskablePPO,
            policy_class=MaskableGridPolicy,
            rollout_buffer_class=MaskableDictRolloutBuffer,
        ),
        Variant(
            name="ppo-lstm",
            library="sb3-contrib RecurrentPPO",
            masked=False,
            recurrent=True,
            algorithm=RecurrentPPO,
            policy_class=TaskViewLstmPolicy,
            rollout_buffer_class=RecurrentDictRolloutBuffer,
        ),
    )
}
"""Every PPO variant the training command and ``load_ppo`` know, by agent name."""


def get_variant(name: str) -> Variant:
    if name not in VARIANTS:
        raise ValueError(f"unknown PPO variant {name!r}; choose from {list(VARIANTS)}")
    return VARIANTS[name]
