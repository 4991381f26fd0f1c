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
from typing import Any, NamedTuple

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
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from baselines.ppo.config import TrainConfig
from baselines.ppo.memory import (
    MemoryCanvas,
    SearchMemory,
    check_cell_px,
    downsample,
    high_pose_cells,
)
from baselines.ppo.network import GridActorCriticPolicy, cell_head, grid_defaults
from baselines.ppo.network import policy_kwargs as grid_policy_kwargs
from envs.config import COLOURS, SearchConfig
from envs.errors import UserError

__all__ = [
    "VARIANTS",
    "MaskableGridPolicy",
    "TaskView",
    "TaskViewExtractor",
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
            raise UserError(f"target must be a colour index 0..{len(COLOURS) - 1}, got {target}")
        for value in self._obs.values():
            value.fill(0)
        self._obs["target"][int(target)] = 1.0
        self._obs["pose"][self.num_poses] = 1.0
        self._visited.fill(False)

    def update(self, obs: dict[str, Any]) -> None:
        index = int(obs["pose_index"])
        if not 0 <= index <= self.num_poses:
            raise UserError(f"pose_index {index} is outside 0..{self.num_poses}")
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
    raise UserError(f"{num_poses} poses are not a square grid (plus a centred high grid)")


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


class TaskViewLstmPolicy(RecurrentMultiInputActorCriticPolicy):
    """``ppo-lstm``'s network: ``TaskViewExtractor``, the LSTM, a 64-unit policy layer, and
    an action head aligned with what the view shows.

    Pose ``p``'s logit is an absolute term (SB3's dense head on the LSTM's latent, one logit
    per pose) plus a pose-relative one: the offset of ``p`` from the cell of the latest
    view (``offset_classes``: 9 offsets a low view shows, 25 a high one, one "elsewhere"),
    scored from the LSTM's latent and the latest view's features. "The cube is at the top
    of this view, look one cell up" is then one logit for every pose, as ``ppo``'s per-cell
    head has it; with the absolute head alone it is 25 separate pose-offset pairs, and the
    policy stayed uniform over 1 M steps (``docs/experiments.md``). The LSTM is still its
    only memory: the latest view is what the task shows now, not what was seen before.

    Unset arguments are the training command's defaults (``TrainConfig``), so rl-zoo can
    name it as a class (``baselines/zoo/ppo_lstm.yml``).
    """

    offset_class: torch.Tensor
    """(N + 1, N): ``offset_classes`` of the task, a buffer."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        defaults = VARIANTS["ppo-lstm"].policy_kwargs(TrainConfig())
        super().__init__(*args, **{**defaults, **kwargs})

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        side, high_side = square_layout(int(self.action_space.n))  # type: ignore[attr-defined]
        classes = torch.as_tensor(offset_classes(side, high_side))
        # derived from the task's layout, so not saved: a checkpoint holds only weights
        self.register_buffer("offset_class", classes, persistent=False)
        width = self.mlp_extractor.latent_dim_pi + self.features_dim
        self.offset_net = nn.Linear(width, int(classes.max()) + 1)
        if self.ortho_init:  # SB3's small output gain: a near-uniform policy at start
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
            raise RuntimeError("the pose-relative head needs the observations of its latent")
        # BaseModel's extract_features: SB3's preprocessing, then the view extractor
        view = super(ActorCriticPolicy, self).extract_features(obs, self.pi_features_extractor)
        offsets = self.offset_class[obs["pose"].argmax(dim=1)]
        relative = self.offset_net(torch.cat([latent_pi, view], dim=1)).gather(1, offsets)
        logits = self.action_net(latent_pi) + relative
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
        raise UserError(f"unknown PPO variant {name!r}; choose from {list(VARIANTS)}")
    return VARIANTS[name]
