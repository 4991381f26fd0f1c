"""How the draws behind ``aif``'s opening decision shape its first pose: fresh draws at every
episode against one pool of prior draws shared by all episodes (what a cached opening reads).

    .venv/bin/python benchmarks/opening_draws.py --level paper --draws 2048 --values /tmp/paper_draws.npz

Decodes ``--draws`` prior draws at every pose once, keeping only each draw's epistemic value
and its instrumental value under each colour's preferred image, so that the opening decision
of any set of ``K = num_samples`` draws is cheap to recompute:
``G = -mean epistemic - mean instrumental`` over the set (at the opening nothing is seen, so
no view memory or visited pose enters). Prints, per target colour, the distribution of the
first pose

* with fresh draws: the disjoint blocks of K draws, each the opening of one uncached episode;
* with a pool of M draws shared by every episode, each episode taking K of them without
  replacement by its own seed (``--pool``, in multiples of K): the distribution over
  episodes is estimated from 20,000 such subsets of each of up to 8 disjoint blocks of M;
* with one shared draw of K (M = K: every episode opens alike), and with all the draws
  as one pool,

and the total-variation distance of each from the fresh one (with two halves of the fresh
blocks against each other for the noise of that estimate). The largest pool holds the
fresh openings' own draws, so it is not independent of them. ``--values`` keeps the decoded
values for another analysis (decoding 2,048 draws is 256 full decisions).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import envs  # noqa: F401  (registers the levels' tasks)
from aif.agent import ActiveInferenceAgent
from aif.belief import prior, sample
from aif.checkpoint import load_model
from aif.model import images_to_tensor
from analysis.agents import AGENTS
from envs.config import COLOURS
from envs.levels import get_level


def per_draw_values(
    agent: ActiveInferenceAgent, preferred: torch.Tensor, draws: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Epistemic (N, D) and instrumental (C, N, D) value of each of ``draws`` prior draws at
    every pose (``preferred``: (C, 3, H, W), one image per colour), decoded K at a time."""
    belief = prior(agent.model.config.latent_dim)
    latents = sample(belief, draws, torch.Generator().manual_seed(seed))
    poses = torch.arange(agent.num_poses)
    epistemic, instrumental = [], []
    with torch.inference_mode():
        for z in latents.split(agent.config.num_samples):
            views, values = agent._imagine(belief, z, poses)  # (N, K, 3, H, W), (N, K)
            epistemic.append(values)
            scores = []
            for image in preferred:
                agent.preferred = image
                scores.append(agent._instrumental(views))
            instrumental.append(torch.stack(scores))
    return torch.cat(epistemic, 1).numpy(), torch.cat(instrumental, 2).numpy()


def first_poses(epistemic: np.ndarray, instrumental: np.ndarray, sets: np.ndarray) -> np.ndarray:
    """The opening pose of each set of draws (``sets``: (S, K) draw indices)."""
    g = -epistemic[:, sets].mean(-1) - instrumental[:, sets].mean(-1)  # (N, S)
    return g.argmin(0)


def distribution(poses: np.ndarray, n: int) -> np.ndarray:
    """The share of each of ``n`` poses among ``poses``."""
    return np.bincount(poses, minlength=n) / len(poses)


def total_variation(p: np.ndarray, q: np.ndarray) -> float:
    """Total-variation distance of two distributions over poses (0: equal, 1: disjoint)."""
    return float(0.5 * np.abs(p - q).sum())


def show(p: np.ndarray) -> str:
    """The poses a distribution gives at least 1% to, most likely first."""
    return " ".join(f"{i}:{p[i]:.2f}" for i in np.argsort(-p) if p[i] >= 0.01)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--level", default="paper")
    parser.add_argument("--agent", default="aif", choices=[n for n, s in AGENTS.items() if s.aif])
    parser.add_argument("--draws", type=int, default=2048, help="prior draws decoded in all")
    parser.add_argument("--pool", type=int, nargs="+", default=[16, 64], help="pool sizes / K")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--values", type=Path, help="npz of the decoded values (reused if there)")
    args = parser.parse_args()
    level = get_level(args.level)
    spec = AGENTS[args.agent]
    assert spec.aif is not None
    stem = spec.checkpoint_for(args.level)
    if stem is None or not spec.runs_on(args.level):
        raise SystemExit(f"{args.agent} has no model on level {args.level}")
    model, _ = load_model(stem, expect=level.config)
    scoring = dataclasses.replace(spec.aif, threads=args.threads)
    agent = ActiveInferenceAgent(model, level.config, scoring, args.agent)
    env = gym.make(level.env_id)
    env.reset(seed=0)
    base: Any = env.unwrapped
    preferred = images_to_tensor(base.preferred_images())  # (C, 3, H, W)
    env.close()
    k, n = scoring.num_samples, level.config.num_poses
    if args.values is not None and args.values.exists():  # decoded before: analyse again
        saved = np.load(args.values)
        epistemic, instrumental = saved["epistemic"], saved["instrumental"]
    else:
        epistemic, instrumental = per_draw_values(agent, preferred, args.draws, args.seed)
        if args.values is not None:
            np.savez(args.values, epistemic=epistemic, instrumental=instrumental)
    rng = np.random.default_rng(args.seed)
    blocks = np.arange(args.draws - args.draws % k).reshape(-1, k)
    print(f"level {args.level}, {args.agent}, K = {k}, {args.draws} prior draws")
    for colour, name in enumerate(COLOURS):
        e, i = epistemic, instrumental[colour]
        fresh = distribution(first_poses(e, i, blocks), n)
        half = len(blocks) // 2
        noise = total_variation(
            distribution(first_poses(e, i, blocks[:half]), n),
            distribution(first_poses(e, i, blocks[half:]), n),
        )
        print(f"{name}: fresh draws ({len(blocks)} openings): {show(fresh)}")
        print(f"{name}:   TV between its two halves: {noise:.3f}")
        for factor in [1, *args.pool, len(blocks)]:
            m = factor * k
            distances = []
            for start in range(0, min(args.draws - m + 1, 8 * m), m):  # up to 8 pools
                sets = start + rng.random((20_000, m)).argsort(1)[:, :k]  # K of M, no repeat
                p = distribution(first_poses(e, i, sets), n)
                distances.append(total_variation(p, fresh))
                if start == 0:
                    print(f"{name}:   pool of {m} (first): {show(p)}")
            print(
                f"{name}:   pool of {m}: TV from fresh {np.mean(distances):.3f} "
                f"(min {np.min(distances):.3f}, max {np.max(distances):.3f}, "
                f"{len(distances)} pools)"
            )


if __name__ == "__main__":
    main()
