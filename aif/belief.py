"""Gaussian beliefs over the scene latent: the Kalman-style update and KL divergences.

Pure functions over tensors with the literature's symbols. A belief is a
diagonal Gaussian ``N(mu, sigma^2)`` stored as (``mu``, ``var``) with shape
(..., D). Observations are fused like the Kalman filter's update step with no
prediction step (the scene is static): precisions add, means are precision-weighted.
"""

from __future__ import annotations

from typing import NamedTuple

import torch


class Belief(NamedTuple):
    """Diagonal Gaussian ``Q(s) = N(mu, diag(var))``."""

    mu: torch.Tensor
    var: torch.Tensor


def prior(
    latent_dim: int, batch_shape: tuple[int, ...] = (), device: str | torch.device = "cpu"
) -> Belief:
    """The prior ``P(s) = N(0, I)``: the belief before any observation."""
    shape = (*batch_shape, latent_dim)
    return Belief(torch.zeros(shape, device=device), torch.ones(shape, device=device))


def fuse(belief: Belief, obs_mu: torch.Tensor, obs_var: torch.Tensor) -> Belief:
    """Kalman update of ``belief`` with one observation's Gaussian ``N(obs_mu, obs_var)``.

    Precision ``lambda' = lambda + lambda_o``; mean ``mu' = (lambda mu + lambda_o mu_o) / lambda'``.
    Commutative and associative, so the order of observations does not matter, and
    since ``lambda_o > 0`` no variance can grow.
    """
    prec = 1.0 / belief.var
    obs_prec = 1.0 / obs_var
    new_prec = prec + obs_prec
    mu = (prec * belief.mu + obs_prec * obs_mu) / new_prec
    return Belief(mu, 1.0 / new_prec)


def fuse_many(
    obs_mu: torch.Tensor, obs_var: torch.Tensor, mask: torch.Tensor | None = None
) -> Belief:
    """Belief after fusing K observations into the prior in closed form.

    ``obs_mu``, ``obs_var``: (B, K, D); ``mask`` (B, K) selects the observations
    that count (others are ignored). Returns (B, D).
    """
    obs_prec = 1.0 / obs_var
    if mask is not None:
        obs_prec = obs_prec * mask.unsqueeze(-1).to(obs_prec.dtype)
    prec = 1.0 + obs_prec.sum(dim=1)  # the prior N(0, I) contributes precision 1, mean 0
    mu = (obs_prec * obs_mu).sum(dim=1) / prec
    return Belief(mu, 1.0 / prec)


def kl_divergence(q: Belief, p: Belief) -> torch.Tensor:
    """``D_KL[q || p]`` of diagonal Gaussians, summed over the last dimension (nats).

    ``0.5 * sum(var_q/var_p + (mu_p - mu_q)^2/var_p - 1 + log var_p - log var_q)``.
    """
    ratio = q.var / p.var
    return 0.5 * (ratio + (p.mu - q.mu) ** 2 / p.var - 1.0 - torch.log(ratio)).sum(dim=-1)


def kl_to_standard_normal(q: Belief) -> torch.Tensor:
    """``D_KL[q || N(0, I)]``, summed over the last dimension (nats)."""
    return 0.5 * (q.var + q.mu**2 - 1.0 - torch.log(q.var)).sum(dim=-1)


def sample(
    belief: Belief, num_samples: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """(num_samples, ..., D) reparameterised samples ``mu + sigma * eps``."""
    eps = torch.randn((num_samples, *belief.mu.shape), generator=generator, device=belief.mu.device)
    return belief.mu + belief.var.sqrt() * eps
