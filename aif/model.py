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
from dataclasses import dataclass
from typing import Any, Literal, cast

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from aif.belief import Belief, fuse_many
from envs.config import SearchConfig
from envs.errors import UserError
from envs.scene import camera_poses, footprints, view_reach_m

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


class ViewpointNorm(nn.Module):
    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.register_buffer(
            "center", torch.tensor(config.viewpoint_center, dtype=torch.float32), persistent=False
        )
        self.register_buffer(
            "scale", torch.tensor(config.viewpoint_scale, dtype=torch.float32), persistent=False
        )

    center: torch.Tensor
    scale: torch.Tensor

    def forward(self, viewpoint: torch.Tensor) -> torch.Tensor:
        return (viewpoint - self.center) / self.scale


class FiLM(nn.Module):
    """Feature-wise linear modulation: ``x * (1 + gamma(c)) + beta(c)``."""

    def __init__(self, cond_dim: int, channels: int) -> None:
        super().__init__()
        self.proj = nn.Linear(cond_dim, 2 * channels)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor, inplace: bool = False) -> torch.Tensor:
        """``inplace`` overwrites ``x`` (same numbers; for a temporary, without autograd)."""
        gamma, beta = self.proj(cond).chunk(2, dim=-1)
        if inplace:
            return x.mul_(1 + gamma[..., None, None]).add_(beta[..., None, None])
        return x * (1 + gamma[..., None, None]) + beta[..., None, None]


def spatial_soft_argmax(x: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> (B, C, 3): expected (y, x) in [-1, 1] of each channel, and its peak.

    Position-linear features (deep spatial autoencoders, Finn et al. 2016): a cube's
    place in the image becomes a number the latent can shift by the viewpoint.
    """
    b, c, h, w = x.shape
    flat = x.flatten(2)
    weights = torch.softmax(flat, dim=-1).view(b, c, h, w)
    ys = torch.linspace(-1, 1, h, device=x.device)
    xs = torch.linspace(-1, 1, w, device=x.device)
    ey = (weights.sum(-1) * ys).sum(-1)
    ex = (weights.sum(-2) * xs).sum(-1)
    peak = flat.amax(-1)
    return torch.stack([ey, ex, peak], dim=-1)


class Encoder(nn.Module):
    """(image in [0, 1], viewpoint) -> (mu, var) of the per-observation latent Gaussian."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        chans = (3 + 2, *config.encoder_channels)  # RGB + each pixel's world xy
        self.convs = nn.ModuleList(
            nn.Conv2d(chans[i], chans[i + 1], 4, stride=2, padding=1) for i in range(4)
        )
        self.half_width = config.view_half_width
        self.films = nn.ModuleList(FiLM(VIEWPOINT_DIM, c) for c in config.encoder_channels)
        side = config.image_size // 16
        keypoints = 3 * config.encoder_channels[2]
        self.head = nn.Linear(
            config.encoder_channels[-1] * side * side + keypoints + VIEWPOINT_DIM,
            2 * config.latent_dim,
        )
        self.min_var = config.min_var
        self.norm = ViewpointNorm(config)
        # Start with confident observations (variance ~0.05): with softplus(0) = 0.69 the
        # sampling noise drowns the untrained means and learning sits on a plateau.
        nn.init.constant_(
            self.head.bias[config.latent_dim :], float(np.log(np.expm1(config.init_var)))
        )

    def forward(
        self, image: torch.Tensor, viewpoint: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        viewpoint = self.norm(viewpoint)
        x = (image - 0.5) * 2.0  # centred inputs: the grey table would otherwise bias every unit
        fast = evaluating(self)
        keypoints = None
        for i, (conv, film) in enumerate(zip(self.convs, self.films, strict=True)):
            if i > 0:
                x = conv(x)
            elif fast:
                first = cast(nn.Conv2d, conv)
                out = F.conv2d(x, first.weight[:, :-2], first.bias, first.stride, first.padding)
                x = add_coordinate_response(out, first, x.shape[-2:], viewpoint, self.half_width)
            else:
                x = conv(torch.cat([x, coordinate_channels(x, viewpoint, self.half_width)], 1))
            x = F.leaky_relu(film(x, viewpoint, inplace=fast), 0.2, inplace=fast)
            if i == 2:
                keypoints = spatial_soft_argmax(x).flatten(1)
        assert keypoints is not None
        features = torch.cat([x.flatten(1), keypoints, viewpoint], dim=1)
        mu, raw_var = self.head(features).chunk(2, dim=-1)
        return mu, F.softplus(raw_var) + self.min_var


def upsample2x(x: torch.Tensor) -> torch.Tensor:
    """Nearest-neighbour 2x upsampling; 2.7x faster on CPU than ``F.interpolate`` here."""
    b, c, h, w = x.shape
    return x[:, :, :, None, :, None].expand(b, c, h, 2, w, 2).reshape(b, c, 2 * h, 2 * w)


def coordinate_channels(
    x: torch.Tensor, viewpoint: torch.Tensor, half_width: float
) -> torch.Tensor:
    """(B, 2, H, W) world xy of every pixel (normalised units) for a downward camera.

    Image up is world +x and image left world +y (``envs.scene``), so pixel (row, col)
    at image coordinates (u, v) in [-1, 1] lies at ``viewpoint_xy - half_width * (u, v)``.
    With ``half_width`` 0 these are plain image coordinates (CoordConv).
    """
    b, _, h, w = x.shape
    us = torch.linspace(-1, 1, h, device=x.device).view(1, 1, h, 1).expand(b, 1, h, w)
    vs = torch.linspace(-1, 1, w, device=x.device).view(1, 1, 1, w).expand(b, 1, h, w)
    if half_width == 0.0:
        return torch.cat([us, vs], dim=1)
    vx = viewpoint[:, 0].view(b, 1, 1, 1)
    vy = viewpoint[:, 1].view(b, 1, 1, 1)
    return torch.cat([vx - half_width * us, vy - half_width * vs], dim=1)


def evaluating(module: nn.Module) -> bool:
    """Whether ``module`` runs for evaluation only: eval mode and no autograd (an agent's
    decisions). There the encoder and decoder take faster forms of the same sums
    (``add_coordinate_response``, ``upsampled_conv``, in-place activations, the decoder's
    maps channels-last and its output through ``sub_pixel_image``): the views differ
    from the training graph's by float rounding, under 3e-4 in [0, 1]
    (``tests/test_model.py``), and a decision costs about half (``docs/scale.md``). Training
    keeps the graph the shipped checkpoints were trained with."""
    return not (module.training or torch.is_grad_enabled())


def add_coordinate_response(
    out: torch.Tensor,
    conv: nn.Conv2d,
    size: tuple[int, ...],
    viewpoint: torch.Tensor,
    half_width: float,
) -> torch.Tensor:
    """``out`` plus (in place) what ``conv``'s last two input channels contribute when they hold
    ``coordinate_channels`` of an input of ``size`` (H, W) at ``viewpoint``, in closed form.

    The coordinates are affine in the viewpoint, ``(vx, vy) - half_width * (u, v)``, so their
    convolution is ``vx * A + vy * B - half_width * U`` for three maps that depend on the
    weights alone (A, B: a constant 1 in one channel, zero-padded like the features; U: the
    image coordinates). Added as one product ``[vx, vy, 1] @ [A; B; -half_width U]``: one
    pass over ``out``, where the concatenation copied every feature map and made the
    convolution read C + 2 channels (34 and 66 run at half the speed of 32 and 64 here).
    """
    b = len(out)
    us, vs = coordinate_channels(out.new_zeros(1, 1, *size), viewpoint[:1], 0.0)[0]
    ones, zeros = torch.ones_like(us), torch.zeros_like(us)
    basis = torch.stack(
        [torch.stack([ones, zeros]), torch.stack([zeros, ones]), torch.stack([us, vs])]
    )
    a, b_map, u_map = F.conv2d(basis, conv.weight[:, -2:], None, conv.stride, conv.padding)
    if half_width == 0.0:  # CoordConv: the image coordinates themselves
        return out.add_(u_map)
    coefficients = torch.cat([viewpoint[:, :2], viewpoint.new_ones(b, 1)], dim=1)
    maps = torch.stack([a, b_map, -half_width * u_map])  # (3, C, H, W)
    if out.is_contiguous(memory_format=torch.channels_last):  # in its own layout
        pixels_last = maps.permute(0, 2, 3, 1).flatten(1)  # (3, H * W * C)
        out.permute(0, 2, 3, 1).view(b, -1).addmm_(coefficients, pixels_last)
        return out
    out = out.contiguous()
    out.view(b, -1).addmm_(coefficients, maps.flatten(1))
    return out


_NEAREST_TAPS = torch.tensor([[0, 0, 1], [0, 1, 1], [1, 1, 0], [1, 0, 0]], dtype=torch.float32)
"""Which taps of a 3-tap kernel over a nearest-2x-upsampled row reach an input row at each
offset -1, 0, 1, 2 (rows) of a stride-2, 4-tap transposed convolution (``upsampled_conv``)."""


def upsampled_conv(
    x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None
) -> torch.Tensor:
    """``F.conv2d(upsample2x(x), weight, bias, padding=1)`` for a 3 x 3 ``weight``, as one
    stride-2 transposed convolution of ``x`` with a 4 x 4 kernel.

    An output pixel of the upsampled convolution reads 2 x 2 input pixels, each under a sum
    of the 3 x 3 taps (``_NEAREST_TAPS``): 16 products per output pixel and channel where the
    convolution of the upsampled map does 36, and the upsampled map is never written.
    """
    kernel = torch.einsum("ay,ocyx,bx->coab", _NEAREST_TAPS, weight, _NEAREST_TAPS)
    return F.conv_transpose2d(x, kernel.contiguous(), bias, stride=2, padding=1)


def sub_pixel_image(x: torch.Tensor, conv: nn.Conv2d) -> torch.Tensor:
    """``torch.sigmoid(F.pixel_shuffle(conv(x), 2))`` as a contiguous image, for a
    channels-last ``x``: the convolution's outputs are padded with zero filters to a multiple
    of 8 (oneDNN's AVX2 block: 12 outputs ran slower than 16), one permuted copy of the real
    ones writes the image (``F.pixel_shuffle`` of a channels-last map is a slow strided
    kernel), and the sigmoid runs over that in place."""
    out_channels = conv.out_channels
    padding = -out_channels % 8
    weight, bias = conv.weight, conv.bias
    if padding:
        weight = torch.cat([weight, weight.new_zeros(padding, *weight.shape[1:])])
        bias = None if bias is None else torch.cat([bias, bias.new_zeros(padding)])
    y = F.conv2d(x, weight, bias, conv.stride, conv.padding)
    b, _, h, w = y.shape
    pixels = y.permute(0, 2, 3, 1)[..., :out_channels]  # (B, H, W, 4C) as it lies in memory
    blocks = pixels.reshape(b, h, w, out_channels // 4, 2, 2).permute(0, 3, 1, 4, 2, 5)
    return blocks.reshape(b, out_channels // 4, 2 * h, 2 * w).sigmoid_()


class Decoder(nn.Module):
    """(latent sample, query viewpoint) -> mean image in [0, 1]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        cond = config.latent_dim + VIEWPOINT_DIM
        self.side = config.image_size // 32
        first = config.decoder_channels[0]
        self.stem = nn.Linear(cond, first * self.side * self.side)
        chans = (first, *config.decoder_channels)
        # +2 input channels: pixel coordinates (CoordConv). Upsampled from 2 x 2, features are
        # constant inside each block, and plain convolutions cannot place a small cube anywhere.
        self.conv_a = nn.ModuleList(
            nn.Conv2d(chans[i] + 2, chans[i + 1], 3, padding=1) for i in range(4)
        )
        self.conv_b = nn.ModuleList(
            nn.Conv2d(chans[i + 1], chans[i + 1], 3, padding=1) for i in range(4)
        )
        self.films = nn.ModuleList(FiLM(cond, c) for c in config.decoder_channels)
        # Sub-pixel output (ESPCN): 12 channels at half resolution, shuffled to 3 at full.
        # Convolutions at 64 x 64 with few channels cost 3x more on CPU than all the rest.
        self.out = nn.Conv2d(config.decoder_channels[-1], 12, 3, padding=1)
        self.norm = ViewpointNorm(config)
        self.half_width = config.view_half_width

    def forward(self, latent: torch.Tensor, viewpoint: torch.Tensor) -> torch.Tensor:
        query = self.norm(viewpoint)
        cond = torch.cat([latent, query], dim=-1)
        fast = evaluating(self)
        x = F.leaky_relu(self.stem(cond), 0.2).view(len(cond), -1, self.side, self.side)
        if fast:
            x = x.contiguous(memory_format=FAST_LAYOUT)
        for conv_a, conv_b, film in zip(self.conv_a, self.conv_b, self.films, strict=True):
            if fast:
                conv = cast(nn.Conv2d, conv_a)
                x = upsampled_conv(x, conv.weight[:, :-2], conv.bias)
                x = add_coordinate_response(x, conv, x.shape[-2:], query, self.half_width)
            else:
                x = upsample2x(x)
                x = conv_a(torch.cat([x, coordinate_channels(x, query, self.half_width)], 1))
            x = F.leaky_relu(x, 0.2, inplace=fast)
            x = F.leaky_relu(film(conv_b(x), cond, inplace=fast), 0.2, inplace=fast)
        if fast:
            return sub_pixel_image(x, cast(nn.Conv2d, self.out))
        return torch.sigmoid(F.pixel_shuffle(self.out(x), 2))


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
