"""The encoder and decoder networks of the GQN-like model (paper, Appendix A; ``aif.model``'s
module doc): viewpoint normalisation, FiLM conditioning, coordinate channels, the strided
encoder and the convolutional-cube decoder with its sub-pixel output."""

from __future__ import annotations

from typing import cast

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from aif.model_config import FAST_LAYOUT, VIEWPOINT_DIM, ModelConfig

__all__ = [
    "Decoder",
    "Encoder",
    "FiLM",
    "ViewpointNorm",
    "add_coordinate_response",
    "coordinate_channels",
    "evaluating",
    "spatial_soft_argmax",
    "sub_pixel_image",
    "upsample2x",
    "upsampled_conv",
]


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
