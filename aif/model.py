"""The GQN-like generative model: FiLM-conditioned encoder and decoder (paper, Appendix A).

* Encoder ``Q(s | o, v)``: one (image, viewpoint) pair to a diagonal Gaussian over a
  32-D scene latent; four strided convolutions, each followed by a FiLM layer
  conditioned on the 7-D viewpoint ``v`` (position + quaternion), LeakyReLU.
* Decoder ``P(o | s, v)``: [latent sample, query viewpoint] to the mean of a
  pixel-wise Gaussian image; four "convolutional cubes" (upsample, two
  convolutions) each followed by a FiLM layer conditioned on that vector, from
  2 x 2 to 32 x 32, and a sub-pixel convolution to the full 64 x 64. Each cube
  also sees pixel-coordinate channels (CoordConv), without which the decoder
  could not learn where to draw a cube.

The decoder is kept narrow at high resolution because the agent decodes every
candidate pose for every belief sample at each decision.

``architecture='spatial'`` (the suite's map model, not the paper's) keeps the same
encoder and decoder but gives the scene latent a layout: ``cell_dim`` numbers per
grid cell of the table, a ``map_rows x map_cols`` map. A view from a pose writes
(encoder) and reads (decoder) only the 3 x 3 cells around it; the other cells get
no evidence from it (variance ``OUT_OF_VIEW_VAR``). The belief then knows, cell by
cell, what it has not seen, which the paper's single 32-D latent does not learn
(README, "The generative model of ``aif``").

With ``high_side`` > 0 (the zoom level) a second encoder/decoder pair serves the views
from above ``high_above_m``: each reads and writes the ``high_side x high_side`` cells
around its pose, into the same map, so one belief fuses evidence seen at two
resolutions (a high view's cells are coarse: its encoder learns to give shape little
precision). Which cells each view covers is checked against the camera's geometry
(``check_map_fits_task``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch import nn

from aif.belief import Belief, fuse_many
from aif.layers import (
    Decoder,
    Encoder,
)
from aif.model_config import (
    OUT_OF_VIEW_VAR,
    ModelConfig,
)
from envs.config import SearchConfig
from envs.errors import UserError
from envs.scene import camera_poses, footprints, view_reach_m


def neighbourhood_cells(
    viewpoint: torch.Tensor, config: ModelConfig, side: int = 3
) -> torch.Tensor:
    """(B, side**2) flat map index of the side x side cells around each (B, 7) raw viewpoint;
    -1 off the map.

    Cells are laid out like the poses (``envs.scene.grid_xy``: row 0 at the largest x,
    column 0 at the largest y), so cell ``p`` lies under pose ``p``. With ``h = side // 2``,
    slot ``side * (di + h) + (dj + h)`` holds the cell at offset (di, dj). The cell under a
    viewpoint comes from its normalised xy, which spans [-1, 1] over the grid
    (``viewpoint_normalisation``), so the map needs normalised viewpoints.
    """
    rows, cols = config.map_rows, config.map_cols
    centre = torch.tensor(config.viewpoint_center[:2], dtype=viewpoint.dtype)
    scale = torch.tensor(config.viewpoint_scale[:2], dtype=viewpoint.dtype)
    xy = (viewpoint[:, :2] - centre) / scale
    i = torch.round((1 - xy[:, 0]) / 2 * (rows - 1)).long().clamp(0, rows - 1)
    j = torch.round((1 - xy[:, 1]) / 2 * (cols - 1)).long().clamp(0, cols - 1)
    offsets = torch.arange(side) - side // 2
    ni = i[:, None, None] + offsets[None, :, None]
    nj = j[:, None, None] + offsets[None, None, :]
    inside = (ni >= 0) & (ni < rows) & (nj >= 0) & (nj < cols)
    return torch.where(inside, ni * cols + nj, -1).flatten(1)


def is_high(viewpoint: torch.Tensor, config: ModelConfig) -> torch.Tensor:
    """(B,) bool: which (B, 7) raw viewpoints the high branch serves (none without one)."""
    if not config.high_side:
        return torch.zeros(len(viewpoint), dtype=torch.bool)
    return viewpoint[:, 2] > config.high_above_m


def model_footprints(config: ModelConfig, viewpoints: torch.Tensor) -> np.ndarray:
    """(B, map cells) bool: which cells the model reads and writes for each raw viewpoint."""
    high = is_high(viewpoints, config)
    out = np.zeros((len(viewpoints), config.map_rows * config.map_cols), dtype=bool)
    for b in range(len(viewpoints)):
        side = config.high_side if bool(high[b]) else 3
        cells = neighbourhood_cells(viewpoints[b : b + 1], config, side)[0]
        out[b, cells[cells >= 0].numpy()] = True
    return out


def check_map_fits_task(config: ModelConfig, task: SearchConfig) -> None:
    """Refuse a spatial model whose map does not match the task's grid and camera.

    The map has one cell per low grid pose; for every pose of the task, the cells the
    model reads and writes must be the cells whose objects its view shows, from the
    camera's geometry alone (``envs.scene.footprints``): a low view's 3 x 3 cells and,
    with a high branch, a high view's ``high_side x high_side`` cells cut at the table's
    edge (``baselines.search.ColourHeuristic.covers`` reads the same footprints).
    """
    if config.architecture != "spatial":
        return
    if (config.map_rows, config.map_cols) != (task.grid_rows, task.grid_cols):
        raise UserError(
            f"spatial model map is {config.map_rows} x {config.map_cols} cells but the task's "
            f"grid is {task.grid_rows} x {task.grid_cols}"
        )
    if task.high_grid and not config.high_side:
        raise UserError(
            "this spatial model reads low views of 3 x 3 cells only; this task has high poses "
            "(the zoom level), whose views show more cells at a lower resolution: train one "
            "with --model.high-side"
        )
    viewpoints = torch.from_numpy(camera_poses(task))
    model_cells = model_footprints(config, viewpoints)
    wrong = np.flatnonzero((model_cells != footprints(task)).any(1))
    if len(wrong):
        pose = int(wrong[0])
        side = config.high_side if bool(is_high(viewpoints[pose : pose + 1], config)[0]) else 3
        raise UserError(
            f"a spatial model reads and writes the {side} x {side} cells around a view's pose; "
            f"for pose {pose} (camera {float(viewpoints[pose, 2]):.3f} m up) that is "
            f"{int(model_cells[pose].sum())} cells, but its view shows "
            f"{int(footprints(task)[pose].sum())} (camera reach "
            f"{view_reach_m(task, float(viewpoints[pose, 2])):.3f} m, cells {task.spacing_m} m apart)"
        )


def slot_index(viewpoint: torch.Tensor, config: ModelConfig, side: int = 3) -> torch.Tensor:
    """(B, side**2, cell_dim) map index of each view's slots; off-map slots point at a spare
    cell ``map_rows * map_cols`` that the encoder drops and the decoder reads as zeros."""
    cells = config.map_rows * config.map_cols
    index = neighbourhood_cells(viewpoint, config, side)
    index = torch.where(index < 0, cells, index)
    return index[:, :, None].expand(len(viewpoint), side * side, config.cell_dim)


def local_config(config: ModelConfig, side: int = 3) -> ModelConfig:
    """The plain encoder/decoder config behind a spatial model's branch: one latent for the
    side x side cells a view reads (3: low views; ``high_side``: high views)."""
    return dataclasses.replace(
        config,
        architecture="gqn",
        map_rows=0,
        map_cols=0,
        cell_dim=0,
        high_side=0,
        latent_dim=side * side * config.cell_dim,
        view_half_width=config.view_half_width if side == 3 else config.high_view_half_width,
    )


class SpatialEncoder(nn.Module):
    """(image, viewpoint) -> (mu, var) over the whole map; cells out of view get no evidence."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.local = Encoder(local_config(config))
        self.high = Encoder(local_config(config, config.high_side)) if config.high_side else None

    def _branch(
        self, encoder: Encoder, side: int, image: torch.Tensor, viewpoint: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        cfg = self.config
        b, cells = len(image), cfg.map_rows * cfg.map_cols
        mu_local, var_local = encoder(image, viewpoint)
        index = slot_index(viewpoint, cfg, side)
        mu = mu_local.new_zeros(b, cells + 1, cfg.cell_dim)
        var = var_local.new_full((b, cells + 1, cfg.cell_dim), OUT_OF_VIEW_VAR)
        mu = mu.scatter(1, index, mu_local.view(b, side * side, -1))[:, :cells]
        var = var.scatter(1, index, var_local.view(b, side * side, -1))[:, :cells]
        return mu.flatten(1), var.flatten(1)

    def forward(
        self, image: torch.Tensor, viewpoint: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.high is None:
            return self._branch(self.local, 3, image, viewpoint)
        high = is_high(viewpoint, self.config)
        mu = image.new_zeros(len(image), self.config.latent_dim)
        var = image.new_full((len(image), self.config.latent_dim), OUT_OF_VIEW_VAR)
        for encoder, side, rows in (
            (self.local, 3, ~high),
            (self.high, self.config.high_side, high),
        ):
            if rows.any():
                mu[rows], var[rows] = self._branch(encoder, side, image[rows], viewpoint[rows])
        return mu, var


class SpatialDecoder(nn.Module):
    """(map latent, viewpoint) -> image, from the cells around the viewpoint only (3 x 3 for a
    low view, ``high_side`` squared for a high one)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.local = Decoder(local_config(config))
        self.high = Decoder(local_config(config, config.high_side)) if config.high_side else None

    def _branch(
        self, decoder: Decoder, side: int, latent: torch.Tensor, viewpoint: torch.Tensor
    ) -> torch.Tensor:
        cfg = self.config
        b, cells = len(latent), cfg.map_rows * cfg.map_cols
        grid = latent.view(b, cells, cfg.cell_dim)
        grid = torch.cat([grid, grid.new_zeros(b, 1, cfg.cell_dim)], dim=1)  # off-map: zeros
        return decoder(grid.gather(1, slot_index(viewpoint, cfg, side)).flatten(1), viewpoint)

    def forward(self, latent: torch.Tensor, viewpoint: torch.Tensor) -> torch.Tensor:
        if self.high is None:
            return self._branch(self.local, 3, latent, viewpoint)
        high = is_high(viewpoint, self.config)
        size = self.config.image_size
        out = latent.new_zeros(len(latent), 3, size, size)
        for decoder, side, rows in (
            (self.local, 3, ~high),
            (self.high, self.config.high_side, high),
        ):
            if rows.any():
                out[rows] = self._branch(decoder, side, latent[rows], viewpoint[rows])
        return out


class GenerativeModel(nn.Module):
    """Encoder + decoder; the belief maths lives in ``aif.belief``."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder: Encoder | SpatialEncoder
        self.decoder: Decoder | SpatialDecoder
        if config.architecture == "spatial":
            self.encoder = SpatialEncoder(config)
            self.decoder = SpatialDecoder(config)
        else:
            self.encoder = Encoder(config)
            self.decoder = Decoder(config)


def images_to_tensor(images: torch.Tensor) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float (..., 3, H, W) in [0, 1]."""
    return images.movedim(-1, -3).float() / 255.0


def encode_views(
    model: GenerativeModel, images: torch.Tensor, viewpoints: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-view Gaussians (B, K, D) from (B, K, H, W, 3) uint8 images and (B, K, 7) viewpoints."""
    b, k = images.shape[:2]
    mu, var = model.encoder(images_to_tensor(images.flatten(0, 1)), viewpoints.flatten(0, 1))
    return mu.view(b, k, -1), var.view(b, k, -1)


def encode_context(
    model: GenerativeModel,
    images: torch.Tensor,
    viewpoints: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> Belief:
    """Scene beliefs from (B, K, H, W, 3) uint8 images and (B, K, 7) viewpoints."""
    return fuse_many(*encode_views(model, images, viewpoints), mask)
