"""PPO's training configuration (``python -m baselines.ppo``'s options): one dataclass
whose defaults are the shipped runs' settings, with a docstring per field.

It lives apart from ``train.py`` so that the policy and network modules, which read
the training defaults (``load_zoo``, ``TaskViewLstmPolicy``), import it without
importing the training loop: every module of ``baselines/ppo`` imports only downwards.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from envs.errors import UserError


@dataclass
class TrainConfig:
    """Train PPO on the train view bank, evaluating on dev scenes along the way."""

    algorithm: str = "ppo"
    """ppo (SB3 PPO, memory canvas), ppo-mask (sb3-contrib MaskablePPO: the same, with
    visited poses masked) or ppo-lstm (sb3-contrib RecurrentPPO on the task's own
    observation, no canvas); ``baselines.ppo.variants``."""
    seed: int = 0
    """Seed of PPO (torch, action sampling) and of each env's scene/target draws (seed + rank)."""
    total_timesteps: int = 1_000_000
    """Environment steps to train for, over all vectorised envs."""
    n_envs: int = 32
    """Vectorised view-bank envs (DummyVecEnv, one process)."""
    n_steps: int = 64
    """Steps per env per rollout; a rollout holds n_envs * n_steps transitions."""
    batch_size: int = 512
    """Minibatch size of each PPO gradient step."""
    n_epochs: int = 4
    """Passes over each rollout."""
    learning_rate: float = 3e-4
    """Adam learning rate (constant)."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO clipping of the probability ratio."""
    ent_coef: float = 0.01
    """Entropy bonus coefficient (keeps exploring cells early in training)."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    reward_scale: float = 0.1
    """Training reward = task reward (-1 per step) times this (keeps the value loss near 1)."""
    max_grad_norm: float = 0.5
    """Gradient norm clipping."""
    cell_px: int = 8
    """Side of each view in the memory canvas, pixels (must divide the 64 px image; >= 4)."""
    channels: int = 32
    """Feature channels per grid cell in the CNN."""
    value_hidden: int = 64
    """Hidden units of the value head's MLP."""
    lstm_hidden: int = 128
    """ppo-lstm: hidden units of its LSTM (one for the actor, one for the critic)."""
    eval_freq: int = 50_000
    """Environment steps between dev evaluations (also evaluated at start and end)."""
    eval_scenes: str = "dev"
    """Scenes of the dev bank to evaluate on: 'dev', a range 'a-b' or a list 'a,b,c'."""
    train_scenes: str = "train"
    """Scenes of the train bank to train on: 'train', a range 'a-b' or a list 'a,b,c'."""
    train_bank: Path = Path("data/banks/train.npz")
    """View bank of the training scenes."""
    dev_bank: Path = Path("data/banks/dev.npz")
    """View bank of the evaluation scenes."""
    output_dir: Path = Path("runs")
    """Parent folder of the run folder <task>__ppo__<seed>__<unix time>."""
    torch_threads: int = 1
    """torch.set_num_threads for training (the small CNN gains little from more)."""
    progress_bar: bool = True
    """Show a tqdm progress bar."""

    def check(self) -> None:
        """Refuse settings that cannot train (before any file is written)."""
        positive = (
            "total_timesteps",
            "n_envs",
            "n_steps",
            "batch_size",
            "n_epochs",
            "channels",
            "value_hidden",
            "eval_freq",
            "torch_threads",
            "lstm_hidden",
        )
        bad = [
            f"--{name.replace('_', '-')} {getattr(self, name)}"
            for name in positive
            if getattr(self, name) < 1
        ]
        if bad:
            raise UserError(f"these options must be at least 1: {', '.join(bad)}")
        # a NaN or infinite setting trains without complaint and ends in a NaN model
        non_finite = [
            f"--{f.name.replace('_', '-')} {getattr(self, f.name)}"
            for f in dataclasses.fields(self)
            if isinstance(getattr(self, f.name), float) and not math.isfinite(getattr(self, f.name))
        ]
        if non_finite:
            raise UserError(f"these options must be finite numbers: {', '.join(non_finite)}")
        if self.max_grad_norm <= 0:
            raise UserError(f"--max-grad-norm must be above 0, got {self.max_grad_norm}")
        negative = [
            f"--{name.replace('_', '-')} {getattr(self, name)}"
            for name in ("clip_range", "reward_scale", "ent_coef", "vf_coef")
            if getattr(self, name) < 0
            or (name in ("clip_range", "reward_scale") and not getattr(self, name))
        ]
        if negative:
            raise UserError(
                "need --clip-range and --reward-scale above 0, --ent-coef and --vf-coef at "
                f"least 0, got {', '.join(negative)}"
            )
        if self.learning_rate <= 0 or not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
            raise UserError(
                f"need --learning-rate > 0, 0 < --gamma <= 1 and 0 <= --gae-lambda <= 1, got "
                f"{self.learning_rate}, {self.gamma} and {self.gae_lambda}"
            )
