"""The active-inference agent: belief bookkeeping around ``aif.efe`` (a ``Policy``).

After each real observation the belief is updated with the encoder (Kalman-style
product of Gaussians). Each decision scores every candidate pose at once: sample
the belief, decode every (candidate, sample) pair, re-encode the imagined views,
and evaluate epistemic and instrumental values, all batched.

With ``reuse_unchanged`` (on for ``aif``) a decision decodes only the poses whose view can
have changed: a spatial model's view reads only its own cells, so after a real view the
predictions of poses that share none of its cells are the same distribution as before,
and their last imagined views are kept. The opening decision, from the prior alone, decodes
every pose from the episode's own draws, as an uncached decision does: one draw kept for
every episode fixed every first pose (``docs/experiments.md``). Every draw an episode makes
comes from the generator ``reset`` seeds with the episode seed.

Modes:
* ``explore``: epistemic term only (paper, Section 4.1).
* ``paper``: Eq. 2 with the paper's uniform pixel likelihood (Section 4.2, Appendix A).
* ``centre``: Eq. 2 with a centre-weighted pixel likelihood (the suite's default ``aif``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
import torch

from aif.belief import Belief, fuse, prior, sample
from aif.efe import (
    centre_window,
    epistemic_value,
    expected_free_energy,
    log_likelihood_centred,
    log_likelihood_uniform,
)
from aif.model import GenerativeModel, check_map_fits_task, images_to_tensor, model_footprints
from envs.config import COLOURS, SearchConfig
from envs.errors import UserError
from envs.scene import camera_poses


@dataclass(frozen=True)
class AgentConfig:
    """How the agent scores candidate poses."""

    mode: Literal["explore", "paper", "centre"] = "centre"
    """Which terms of G: epistemic only, paper's Eq. 2, or Eq. 2 with a centred likelihood."""
    num_samples: int = 8
    """Belief samples per candidate (paper: 125)."""
    min_var: float = 0.25
    """Variance clamp of the posteriors in the epistemic term (paper: 0.25)."""
    epistemic_weight: float = 1.0
    """Weight of the epistemic value in G."""
    instrumental_weight: float = 1.0
    """Weight of the instrumental value in G."""
    pixel_var: float = 1.0
    """Variance of each pixel's Gaussian in log P(o) (paper: 1)."""
    window_sigma_px: float = 6.0
    """Width of the centre window of the 'centre' likelihood, pixels at 64 x 64."""
    remember_views: bool = True
    """Static-scene memory: a visited pose's predicted view is the one recorded there, so its
    epistemic value is 0 and its instrumental value is that of the real view. The paper
    predicts every pose from the belief alone (off: ``aif-no-memory``, ``aif-paper``)."""
    visited_not_goal: bool = False
    """The episode went on after each view, so no visited pose is the goal: it cannot satisfy
    the preference (G = +inf there until every pose has been visited). Without it a same-coloured
    look-alike whose real view matches the preferred image holds the agent at its pose
    for good (measured on the large level: 15 of 30 episodes at the step limit)."""
    reuse_unchanged: bool = False
    """Decode only the poses whose cells got evidence since the last decision (and no pose
    already seen, whose terms the recorded view gives), keeping the others' imagined views;
    the opening decision decodes every pose from the episode's own draws, so it is the
    uncached decision itself. The same distribution of scores at a fraction of the decoding on
    large grids (module doc). Off: every decision redraws every pose (the paper's way). A GQN
    model's single latent is read by every view, so there every pose changes with each view."""
    threads: int | None = None
    """torch CPU threads for its decisions; None: the process's count
    (``envs.threads.configure_threads``, from the cores free when the command started)."""


class DecisionTerms(NamedTuple):
    """What one decision computed, per candidate pose (for figures and tests)."""

    imagined: np.ndarray
    """(N, H, W, 3) uint8 mean imagined observation per pose (with view memory, the recorded
    view at a pose already seen)."""
    epistemic: np.ndarray
    """(N,) epistemic value (nats)."""
    instrumental: np.ndarray
    """(N,) instrumental value (log-likelihood, nats; zeros in 'explore' mode)."""
    free_energy: np.ndarray
    """(N,) expected free energy G; the agent picks the lowest."""
    action: int


class ActiveInferenceAgent:
    """Policy that minimises expected free energy over the grid poses."""

    def __init__(
        self,
        model: GenerativeModel,
        search_config: SearchConfig,
        config: AgentConfig,
        name: str,
    ) -> None:
        self.model = model.eval()
        self.config = config
        self.search_config = search_config
        if model.config.image_size != search_config.image_size:
            raise UserError(
                f"model works at {model.config.image_size} px but the task renders {search_config.image_size} px"
            )
        check_map_fits_task(model.config, search_config)
        self.name = name
        """Given by whoever builds the agent (e.g. a name of ``analysis.agents.AGENTS``)."""
        self.viewpoints = torch.from_numpy(camera_poses(search_config))
        self.num_poses = search_config.num_poses
        scale = search_config.image_size / 64
        self.window = centre_window(search_config.image_size, self.config.window_sigma_px * scale)
        self.belief: Belief = prior(model.config.latent_dim)
        self.visited: list[int] = []
        self.recorded: dict[int, torch.Tensor] = {}
        self.preferred = torch.zeros(3, search_config.image_size, search_config.image_size)
        self.generator = torch.Generator().manual_seed(0)
        self.last: DecisionTerms | None = None
        if model.config.architecture == "spatial":
            cells = torch.from_numpy(model_footprints(model.config, self.viewpoints))
            self.shares_cells = (cells.float() @ cells.float().T) > 0  # (N, N)
        else:
            self.shares_cells = torch.ones(self.num_poses, self.num_poses, dtype=torch.bool)
        self._views = torch.zeros(0)  # (N, K, 3, H, W) imagined views kept by reuse_unchanged
        self._epistemic = torch.zeros(0)  # (N,) their epistemic values (mean over the K)
        self._stale = torch.ones(self.num_poses, dtype=torch.bool)

    def with_config(self, name: str, **changes: Any) -> ActiveInferenceAgent:
        """A copy of this agent named ``name``, with some configuration fields changed."""
        config = dataclasses.replace(self.config, **changes)
        return ActiveInferenceAgent(self.model, self.search_config, config, name)

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        if not 0 <= int(target) < len(COLOURS):
            raise UserError(f"unknown target colour index {target}; expected 0..{len(COLOURS) - 1}")
        size = self.search_config.image_size
        if preferred.shape != (size, size, 3) or preferred.dtype != np.uint8:
            raise UserError(
                f"preferred observation must be uint8 ({size}, {size}, 3), got {preferred.dtype} {preferred.shape}"
            )
        self.belief = prior(self.model.config.latent_dim)
        self.visited = []
        self.recorded = {}
        self.preferred = images_to_tensor(torch.from_numpy(preferred))
        self.generator = torch.Generator().manual_seed(int(seed))
        self.last = None
        # every pose is decoded at the opening from this episode's draws: views kept from
        # another episode (or one draw kept for all, as before) would fix its first pose
        self._stale.fill_(True)

    def _imagine(
        self, belief: Belief, latents: torch.Tensor, poses: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Imagined views (P, K, 3, H, W) at ``poses`` from belief samples ``latents`` (K, D),
        and the epistemic value (P, K) of each view."""
        p, k = len(poses), len(latents)
        z = latents.unsqueeze(0).expand(p, k, -1).reshape(p * k, -1)
        v = self.viewpoints[poses].unsqueeze(1).expand(p, k, -1).reshape(p * k, -1)
        imagined = self.model.decoder(z, v)  # (P*K, 3, H, W)
        obs_mu, obs_var = self.model.encoder(imagined, v)
        epistemic = epistemic_value(belief, obs_mu, obs_var, self.config.min_var)
        return imagined.view(p, k, *imagined.shape[1:]), epistemic.view(p, k)

    def _imagine_unseen(self, latents: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every pose's imagined views (N, K, 3, H, W) and epistemic values (N,), decoding
        only the poses not yet seen when ``remember_views`` gives a seen pose's terms from its
        recorded view (placed at all K samples; its epistemic value is set to 0 by the caller).
        A view depends only on its own (sample, pose) pair, so the others' views are the ones
        a decode of every pose gives, to the bit (``tests/test_agent.py``)."""
        n = self.num_poses
        if not (self.config.remember_views and self.recorded):
            views, per_view = self._imagine(self.belief, latents, torch.arange(n))
            return views, per_view.mean(1)
        seen = sorted(self.recorded)
        unseen = torch.ones(n, dtype=torch.bool)
        unseen[seen] = False
        poses = torch.nonzero(unseen).flatten()
        size = self.search_config.image_size
        views = torch.empty(n, len(latents), 3, size, size)
        epistemic = torch.zeros(n)
        if len(poses):
            views[poses], per_view = self._imagine(self.belief, latents, poses)
            epistemic[poses] = per_view.mean(1)
        views[seen] = torch.stack([self.recorded[i] for i in seen]).unsqueeze(1)
        return views, epistemic

    @torch.inference_mode()
    def observe(self, image: np.ndarray, pose_index: int) -> None:
        """Fuse one real observation into the belief.

        With ``remember_views`` a revisit adds nothing: the scene is static, so the view
        is the one already fused, and fusing it again would count one piece of evidence
        twice (the belief would grow more confident by looking at the same thing).
        """
        view = images_to_tensor(torch.from_numpy(image))
        self.visited.append(int(pose_index))
        if self.config.remember_views and int(pose_index) in self.recorded:
            return
        mu, var = self.model.encoder(view[None], self.viewpoints[pose_index][None])
        self.recorded[int(pose_index)] = view
        self.belief = fuse(self.belief, mu[0], var[0])
        self._stale |= self.shares_cells[int(pose_index)]

    @torch.inference_mode()
    def score_poses(self) -> DecisionTerms:
        """Score every candidate pose under the current belief (batched, no Python loop)."""
        if self.config.threads is not None:
            torch.set_num_threads(self.config.threads)
        cfg = self.config
        n, k = self.num_poses, cfg.num_samples
        latents = sample(self.belief, k, self.generator)  # (K, D)
        if cfg.reuse_unchanged:
            if not self._views.numel():  # the agent's first decision: nothing kept yet
                size = self.search_config.image_size
                self._views = torch.zeros(n, k, 3, size, size)
                self._epistemic = torch.zeros(n)
                self._stale.fill_(True)
            todo = self._stale.clone()
            if cfg.remember_views:
                todo[sorted(self.recorded)] = False  # the recorded view gives their terms
            poses = torch.nonzero(todo).flatten()
            if len(poses):
                views, epistemic = self._imagine(self.belief, latents, poses)
                self._views[poses], self._epistemic[poses] = views, epistemic.mean(1)
            self._stale.fill_(False)
            views, epistemic = self._views, self._epistemic.clone()
        else:
            views, epistemic = self._imagine_unseen(latents)
        instrumental = self._instrumental(views.flatten(0, 1)).view(n, k).mean(1)
        seen = sorted(self.recorded)
        if cfg.remember_views and seen:
            epistemic[seen] = 0.0
            instrumental[seen] = self._instrumental(torch.stack([self.recorded[i] for i in seen]))
        g = expected_free_energy(
            epistemic, instrumental, cfg.epistemic_weight, cfg.instrumental_weight
        )
        if cfg.visited_not_goal and seen and len(seen) < n:
            g[seen] = torch.inf  # log P(o) = -inf, kept out of the 0 * inf
        action = int(torch.argmin(g))
        mean_view = views.mean(1)
        if cfg.remember_views and seen:  # a seen pose's view is the recorded one
            mean_view[seen] = torch.stack([self.recorded[i] for i in seen])
        uint8 = (mean_view.movedim(1, -1) * 255).round().clamp(0, 255).to(torch.uint8).numpy()
        return DecisionTerms(uint8, epistemic.numpy(), instrumental.numpy(), g.numpy(), action)

    def _instrumental(self, views: torch.Tensor) -> torch.Tensor:
        """``log P(o)`` of each view (..., 3, H, W) under the mode's preference (nats)."""
        cfg = self.config
        if cfg.mode == "explore":
            return torch.zeros(views.shape[:-3])
        if cfg.mode == "paper":
            return log_likelihood_uniform(views, self.preferred, cfg.pixel_var)
        return log_likelihood_centred(views, self.preferred, self.window, cfg.pixel_var)

    def act(self, obs: dict[str, np.ndarray]) -> int:
        index = int(obs["pose_index"])
        if not 0 <= index <= self.num_poses:
            raise UserError(f"observation pose_index {index} is outside 0..{self.num_poses}")
        if index < self.num_poses:
            self.observe(obs["image"], index)
        self.last = self.score_poses()
        return self.last.action
