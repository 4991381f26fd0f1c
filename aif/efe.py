"""Expected free energy (paper, Eq. 2) as small pure functions with explicit signs.

For a candidate pose (policy) ``pi`` and imagined observations ``o ~ Q(o | pi)``:

    G(pi) = - E_Q(o|pi)[ D_KL[ Q(s | o, pi) || Q(s | pi) ] ]   (epistemic value, >= 0)
            - E_Q(o|pi)[ log P(o) ]                           (instrumental value, <= 0)

The agent moves to ``argmin_pi G(pi)``. Here ``epistemic`` and ``instrumental`` are
the *values* (bigger is better); ``G = -epistemic - instrumental``.
"""

from __future__ import annotations

import torch

from aif.belief import Belief, fuse, kl_divergence


def clamp_variance(belief: Belief, min_var: float) -> Belief:
    """Floor the variances (the paper clamps posterior variances at 0.25 for stability)."""
    return Belief(belief.mu, belief.var.clamp(min=min_var))


def epistemic_value(
    belief: Belief, obs_mu: torch.Tensor, obs_var: torch.Tensor, min_var: float
) -> torch.Tensor:
    """``D_KL[Q(s | o, pi) || Q(s | pi)]`` per imagined observation (nats, >= 0).

    ``belief``: the current belief, (D,) or broadcastable; ``obs_mu``, ``obs_var``:
    encoder outputs of imagined views, (..., D). Both beliefs are variance-clamped.
    """
    before = clamp_variance(belief, min_var)
    after = clamp_variance(fuse(belief, obs_mu, obs_var), min_var)
    mu_b = before.mu.expand_as(after.mu)
    var_b = before.var.expand_as(after.var)
    return kl_divergence(after, Belief(mu_b, var_b))


def log_likelihood_uniform(
    imagined: torch.Tensor, preferred: torch.Tensor, pixel_var: float = 1.0
) -> torch.Tensor:
    """The paper's ``log P(o)``: every pixel an independent Gaussian of variance ``pixel_var``.

    ``-0.5 * sum((o - o_pref)^2) / pixel_var`` over (3, H, W), dropping the constant
    normaliser (the same for every candidate). Images in [0, 1], shape (..., 3, H, W).
    """
    return -0.5 * ((imagined - preferred) ** 2).flatten(-3).sum(-1) / pixel_var


def centre_window(size: int, sigma_px: float) -> torch.Tensor:
    """(size, size) Gaussian precision window, 1 at the image centre."""
    coords = torch.arange(size, dtype=torch.float32) - (size - 1) / 2
    r2 = coords[:, None] ** 2 + coords[None, :] ** 2
    return torch.exp(-r2 / (2 * sigma_px**2))


def log_likelihood_centred(
    imagined: torch.Tensor, preferred: torch.Tensor, window: torch.Tensor, pixel_var: float = 1.0
) -> torch.Tensor:
    """``log P(o)`` with per-pixel precision ``window / pixel_var``, peaked at the centre.

    The preference is about what lies under the camera, not about the periphery,
    so another cube near the edge of the goal view no longer costs as much as a
    missing target (the paper's uniform likelihood picks the goal pose from
    perfect views in 422 of 750 train cases; this one with sigma 6 px in 750 of 750).
    """
    return -0.5 * (window * (imagined - preferred) ** 2).flatten(-3).sum(-1) / pixel_var


def expected_free_energy(
    epistemic: torch.Tensor,
    instrumental: torch.Tensor,
    epistemic_weight: float = 1.0,
    instrumental_weight: float = 1.0,
) -> torch.Tensor:
    """``G = -w_e * epistemic - w_i * instrumental``: lower is better."""
    return -epistemic_weight * epistemic - instrumental_weight * instrumental
