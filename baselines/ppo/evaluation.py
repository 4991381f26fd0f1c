"""Evaluating PPO: running a policy over the scenes of a view bank, and which scenes may be used.

In this package "evaluate" means one thing: run a policy once on each of a list of
scenes (their fixed targets) and summarise the steps to goal (``evaluate_on_bank``).
Training does it on dev scenes along the way; ``evaluate_checkpoint`` does it for a
saved checkpoint and for ``RandomSearch`` on the same scenes (``python -m
baselines.ppo eval``). Train and validation scenes are refused (``check_eval_seeds``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from baselines.ppo.policy import DEFAULT_CHECKPOINT, load_ppo
from envs.policy import EpisodeResult, Policy, episode_seed, run_episode
from envs.splits import HELD_OUT_SPLITS, TRAINING_SPLITS, parse_seeds, refuse_splits
from envs.view_bank import ViewBank, ViewBankSearchEnv

__all__ = [
    "EvalConfig",
    "EvalSummary",
    "check_eval_seeds",
    "evaluate_checkpoint",
    "evaluate_on_bank",
]


class EvalSummary(NamedTuple):
    """Steps-to-goal of one policy over a list of scenes (their fixed targets)."""

    mean_steps: float
    median_steps: float
    success_rate: float
    mean_decision_ms: float
    steps: list[int]

    def as_dict(self) -> dict[str, Any]:
        return self._asdict()


def evaluate_on_bank(policy: Policy, bank: ViewBank, seeds: Sequence[int]) -> EvalSummary:
    """Run ``policy`` once on each scene of ``bank`` with the scene's fixed target.

    Truncated episodes count as ``max_steps`` (they did not find the cube).
    """
    env = ViewBankSearchEnv(bank)
    results: list[EpisodeResult] = [
        run_episode(env, policy, int(s), target=None, policy_seed=episode_seed(int(s)))
        for s in seeds
    ]
    steps = [r.steps for r in results]
    return EvalSummary(
        mean_steps=float(np.mean(steps)),
        median_steps=float(np.median(steps)),
        success_rate=float(np.mean([r.success for r in results])),
        mean_decision_ms=float(np.mean([r.decision_s for r in results]) * 1000),
        steps=steps,
    )


def check_eval_seeds(seeds: Sequence[int]) -> None:
    """Refuse evaluation scenes from the training splits or the held-out ones (they score
    the tables; PPO's evaluation during training chooses its checkpoint)."""
    refuse_splits(
        seeds,
        [*TRAINING_SPLITS, *HELD_OUT_SPLITS],
        "PPO evaluation during training (held-out scenes are for the final tables)",
    )


@dataclass
class EvalConfig:
    """Evaluate a saved PPO checkpoint on dev scenes, next to RandomSearch."""

    checkpoint: Path = DEFAULT_CHECKPOINT
    """The model .zip (with its .json beside it)."""
    bank: Path = Path("data/banks/dev.npz")
    """View bank holding the scenes."""
    scenes: str = "dev"
    """Scenes to evaluate: 'dev', a range 'a-b' or a list 'a,b,c' (never train or validation)."""


def evaluate_checkpoint(config: EvalConfig) -> dict[str, EvalSummary]:
    """Steps-to-goal of a checkpoint and of RandomSearch on the same scenes."""
    from baselines.search import RandomSearch

    seeds = parse_seeds(config.scenes)
    check_eval_seeds(seeds)
    bank = ViewBank.load(config.bank)
    policy = load_ppo(config.checkpoint, expect=bank.config)
    return dict(
        ppo=evaluate_on_bank(policy, bank, seeds),
        random=evaluate_on_bank(RandomSearch(policy.config), bank, seeds),
    )
