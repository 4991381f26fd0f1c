"""PPO's network: a per-cell CNN over the memory canvas and a per-cell action head.

``GridActorCriticPolicy`` is SB3's multi-input actor-critic with
``GridMemoryExtractor`` features and ``CellLogits`` as its action head;
``policy_kwargs`` gives its settings for a training configuration.

SB3 pickles the policy class into a checkpoint (cloudpickle); ``load_ppo`` does not
unpickle it but rebuilds these classes from code and ``model.json``.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.policies import MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from baselines.ppo.memory import high_pose_cells
from envs.errors import UserError


class NetworkSettings(Protocol):
    """The fields of PPO's ``TrainConfig`` that shape the network (also read from a
    checkpoint's ``model.json``)."""

    cell_px: int
    channels: int
    value_hidden: int


__all__ = [
    "CellLogits",
    "GridActorCriticPolicy",
    "GridMemoryExtractor",
    "cell_head",
    "policy_kwargs",
]


def cell_encoder_layers(cell_px: int, channels: int) -> list[nn.Module]:
    """The cell encoder: two strided convolutions (ReLU after each) whose strides multiply to
    ``cell_px``, so each ``cell_px``-pixel cell of a view becomes one ``channels``-vector,
    with the same weights for every cell (``cell_px`` a multiple of 4, or 2 x an odd one:
    ``MemoryCanvas`` and ``TaskView`` check it)."""
    first = 4 if cell_px % 4 == 0 else 2
    second = cell_px // first
    return [
        nn.Conv2d(3, channels // 2, kernel_size=first, stride=first),
        nn.ReLU(),
        nn.Conv2d(channels // 2, channels, kernel_size=second, stride=second),
        nn.ReLU(),
    ]


def grid_mixer_layers(in_channels: int, channels: int) -> list[nn.Module]:
    """Two 3 x 3 convolutions over the grid of cells (ReLU after each), so a cube seen near a
    view's edge can point at the neighbouring cell (one view covers about 3 x 3 cells)."""
    return [
        nn.Conv2d(in_channels, channels, kernel_size=3, padding=1),
        nn.ReLU(),
        nn.Conv2d(channels, channels, kernel_size=3, padding=1),
        nn.ReLU(),
    ]


class GridMemoryExtractor(BaseFeaturesExtractor):
    """A small CNN that encodes each canvas cell, then mixes neighbouring cells.

    Two strided convolutions whose strides multiply to ``cell_px`` reduce each
    cell's view to one feature vector on the grid (the same weights for every
    cell, so a cube is recognised alike from any pose). The visited mask and the
    target colour join as extra grid channels, and two 3 x 3 convolutions let a
    cube seen near a view's edge point at the neighbouring cell (one view covers
    about 3 x 3 cells). The output is one ``channels``-vector per grid cell,
    flattened channel-major, for ``GridActorCriticPolicy``'s per-cell logits.
    About 23 k parameters (74 k with both heads) and 0.5 M multiply-adds per
    observation at 8 px cells, so PPO's update costs ~60 us per sample and epoch
    on one CPU thread; a 16 px canvas through the same design cost ~110 us for the
    cell encoder alone, and SB3's NatureCNN (~7 M multiply-adds) far more.
    """

    def __init__(
        self, observation_space: gym.spaces.Dict, cell_px: int = 8, channels: int = 32
    ) -> None:
        canvas_shape = tuple(observation_space["canvas"].shape or ())
        n_poses = int(np.prod(observation_space["visited"].shape or ()))
        n_colours = int(np.prod(observation_space["target"].shape or ()))
        if len(canvas_shape) != 3 or canvas_shape[1] % cell_px or canvas_shape[2] % cell_px:
            raise UserError(f"canvas shape {canvas_shape} is not a grid of {cell_px} px cells")
        self.rows, self.cols = canvas_shape[1] // cell_px, canvas_shape[2] // cell_px
        self.num_high = n_poses - self.rows * self.cols
        self.above = "above" in observation_space.spaces
        if self.num_high < 0 or bool(self.num_high) != self.above:
            raise UserError(
                f"canvas grid {self.rows}x{self.cols} does not match {n_poses} poses "
                f"({'with' if self.above else 'without'} high views)"
            )
        self.high_cells = high_pose_cells(self.rows, self.cols, self.num_high)
        super().__init__(observation_space, channels * self.rows * self.cols)
        self.channels = channels
        self.cells = nn.Sequential(*cell_encoder_layers(cell_px, channels))
        in_channels = channels + 1 + 2 * self.above + n_colours
        self.grid = nn.Sequential(*grid_mixer_layers(in_channels, channels), nn.Flatten())

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        cells = self.cells(observations["canvas"])  # SB3 already scaled uint8 to [0, 1]
        batch = cells.shape[0]
        low = observations["visited"][:, : self.rows * self.cols]
        grid = [cells, low.reshape(batch, 1, self.rows, self.cols)]
        if self.above:  # the zoom level: which cells a high view has shown, and which high
            # poses were visited, each at the cell under it
            grid.append(observations["above"].reshape(batch, 1, self.rows, self.cols))
            high = low.new_zeros(batch, self.rows * self.cols)
            high[:, self.high_cells] = observations["visited"][:, self.rows * self.cols :]
            grid.append(high.reshape(batch, 1, self.rows, self.cols))
        target = observations["target"][:, :, None, None].expand(-1, -1, self.rows, self.cols)
        return self.grid(torch.cat([*grid, target], dim=1))


class CellLogits(nn.Module):
    """One logit per grid cell from that cell's feature vector (a 1 x 1 convolution).

    With ``num_high`` high poses (a square grid centred over the table, one above each of
    the centre cells, as on the zoom level) each also gets a logit, from a second 1 x 1
    convolution read at the cell under it: its features already see the 5 x 5 cells a high
    view shows.
    """

    def __init__(self, channels: int, rows: int, cols: int, num_high: int = 0) -> None:
        super().__init__()
        self.channels, self.rows, self.cols = channels, rows, cols
        self.score = nn.Conv2d(channels, 1, kernel_size=1)
        self.high_score = nn.Conv2d(channels, 1, kernel_size=1) if num_high else None
        self.high_cells = high_pose_cells(rows, cols, num_high)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        grid = latent.reshape(-1, self.channels, self.rows, self.cols)
        logits = self.score(grid).flatten(1)
        if self.high_score is None:
            return logits
        return torch.cat([logits, self.high_score(grid).flatten(1)[:, self.high_cells]], dim=1)


class GridActorCriticPolicy(MultiInputActorCriticPolicy):
    """SB3's actor-critic with the action head replaced by per-cell logits.

    Pose ``i``'s logit depends on the features of cell ``i`` (which already see
    their 5 x 5-cell neighbourhood), not on a dense layer over the whole grid, so
    "the cube is in the top of this view, look one cell up" is learnt once for
    every cell. Measured (4 cm cubes, same settings otherwise): with this head
    the dev mean reached ~4 steps by 300 k env steps; with SB3's dense MLP head
    the policy was still near uniform (entropy 3.11 of ln 25 = 3.22, dev mean
    ~39 steps) at 400 k. The value head is SB3's MLP.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **grid_defaults(kwargs))

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        cell_head(self, lr_schedule)


def grid_defaults(kwargs: dict[str, Any]) -> dict[str, Any]:
    """A grid policy's arguments with its unset ones filled in: the canvas CNN, no policy
    layers before the per-cell head, a 64-unit value layer (``ppo`` and ``ppo-mask``)."""
    return {
        "features_extractor_class": GridMemoryExtractor,
        "net_arch": dict(pi=[], vf=[64]),
    } | kwargs


def cell_head(policy: Any, lr_schedule: Schedule) -> None:
    """Replace a built SB3 actor-critic's action head by ``CellLogits`` (shared by
    ``GridActorCriticPolicy`` and MaskablePPO's ``MaskableGridPolicy``)."""
    extractor = policy.features_extractor
    if not isinstance(extractor, GridMemoryExtractor) or policy.mlp_extractor.policy_net:
        raise UserError("the per-cell head needs GridMemoryExtractor features and net_arch pi=[]")
    policy.action_net = CellLogits(
        extractor.channels, extractor.rows, extractor.cols, extractor.num_high
    )
    if policy.ortho_init:  # SB3's small output gain: a near-uniform policy at start
        policy.action_net.apply(partial(policy.init_weights, gain=0.01))
    # rebuilt because the optimizer was created over the replaced head
    policy.optimizer = policy.optimizer_class(
        policy.parameters(), lr=lr_schedule(1), **policy.optimizer_kwargs
    )


def policy_kwargs(config: NetworkSettings) -> dict[str, Any]:
    """Network settings of ``GridActorCriticPolicy`` for a training config."""
    return dict(
        features_extractor_class=GridMemoryExtractor,
        features_extractor_kwargs=dict(cell_px=config.cell_px, channels=config.channels),
        net_arch=dict(pi=[], vf=[config.value_hidden]),
    )
