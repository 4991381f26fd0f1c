"""The generative model's architecture (``ModelConfig``), its constants, and the normalisation
of the task's viewpoints it is built with (``aif.model`` builds the networks from them)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from envs.errors import UserError

__all__ = [
    "FAST_LAYOUT",
    "OUT_OF_VIEW_VAR",
    "VIEWPOINT_DIM",
    "ModelConfig",
    "viewpoint_normalisation",
]

VIEWPOINT_DIM = 7
FAST_LAYOUT = torch.channels_last
"""Memory layout of the evaluation forms' feature maps: oneDNN's convolutions over these
few-channel maps run 1.1-1.5x faster with the channels innermost (``docs/scale.md``)."""
OUT_OF_VIEW_VAR = 1e8
"""Variance a spatial encoder gives the cells a view does not show: precision ~0, no evidence."""


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of the generative model."""

    image_size: int = 64
    """Side of the square RGB images, pixels (must be divisible by 16)."""
    latent_dim: int = 32
    """Dimension of the scene latent ``s`` (the paper: 32)."""
    encoder_channels: tuple[int, int, int, int] = (16, 32, 64, 64)
    """Channels of the four encoder convolutions."""
    decoder_channels: tuple[int, int, int, int] = (64, 64, 32, 16)
    """Channels of the four decoder cubes (coarse to fine)."""
    init_var: float = 0.05
    """Each observation's latent variance at initialisation."""
    min_var: float = 1e-4
    """Floor of each observation's latent variance, for numerical safety."""
    view_half_width: float = 0.0
    """Half the table width one view covers, in normalised viewpoint units (0: plain
    image coordinates). With it, coordinate channels hold each pixel's world position."""
    viewpoint_center: tuple[float, ...] = (0.0,) * VIEWPOINT_DIM
    """Subtracted from the 7-D viewpoint before the network sees it."""
    viewpoint_scale: tuple[float, ...] = (1.0,) * VIEWPOINT_DIM
    """Divides the centred viewpoint: the grid spans only +-0.2 m, which FiLM layers
    fed raw metres learn from slowly; scaled to about +-1 they learn it quickly."""

    architecture: Literal["gqn", "spatial"] = "gqn"
    """'gqn': one scene latent (the paper). 'spatial': a map of ``cell_dim`` latents per grid
    cell, each view reading and writing the 3 x 3 cells around its pose (module doc)."""
    map_rows: int = 0
    """Spatial map: cells along x (the task's grid rows); 0 for 'gqn'."""
    map_cols: int = 0
    """Spatial map: cells along y (the task's grid columns); 0 for 'gqn'."""
    cell_dim: int = 0
    """Spatial map: latent numbers per cell; ``latent_dim`` must be rows x cols x this."""
    high_side: int = 0
    """Spatial map: side of the square of cells a high view reads and writes (odd; 0: the
    model has no high branch and reads low views only)."""
    high_above_m: float = 0.0
    """Spatial map: views from a camera height (raw viewpoint z, metres) above this are high
    views; set from the task by ``aif.train`` (halfway between the two heights)."""
    high_view_half_width: float = 0.0
    """Like ``view_half_width``, for the high views (set from the task by ``aif.train``)."""

    def __post_init__(self) -> None:
        if self.image_size % 16:
            raise UserError(f"image_size must be divisible by 16, got {self.image_size}")
        if self.architecture not in ("gqn", "spatial"):
            raise UserError(f"architecture must be 'gqn' or 'spatial', got {self.architecture!r}")
        if self.architecture == "spatial":
            cells = self.map_rows * self.map_cols * self.cell_dim
            if min(self.map_rows, self.map_cols, self.cell_dim) < 1 or cells != self.latent_dim:
                raise UserError(
                    "a spatial model needs map_rows, map_cols, cell_dim >= 1 and latent_dim = "
                    f"map_rows * map_cols * cell_dim; got {self.map_rows} x {self.map_cols} x "
                    f"{self.cell_dim} = {cells} and latent_dim {self.latent_dim}"
                )
        if self.high_side and (self.architecture != "spatial" or self.high_side % 2 == 0):
            raise UserError(
                f"high_side needs a spatial model and an odd side, got {self.high_side}"
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """From ``to_dict`` or JSON output (``envs.runs.from_json``; unknown fields refused)."""
        from envs.runs import from_json

        return from_json(cls, data)


def viewpoint_normalisation(poses: np.ndarray, view_half_width_m: float = 0.0) -> dict[str, Any]:
    """Centre and scale of the task's grid viewpoints (constant dimensions keep scale 1),
    and the view's half width on the table in those units (x and y share one scale)."""
    center = poses.mean(axis=0)
    spread = np.abs(poses - center).max(axis=0)
    spread[:2] = spread[:2].max()
    scale = np.where(spread > 1e-6, spread, 1.0)
    return dict(
        viewpoint_center=tuple(float(x) for x in center),
        viewpoint_scale=tuple(float(x) for x in scale),
        view_half_width=float(view_half_width_m / scale[0]),
    )
