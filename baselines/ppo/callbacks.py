"""SB3 callbacks of a PPO training run: progress bar, clock, dev evaluation, training log,
and the check that stops a run whose loss or weights became NaN or infinite.

``DevEvalCallback`` writes ``eval.csv`` (one row per dev evaluation) and
``TrainLogCallback`` writes ``train_log.csv`` (one row per rollout); both rewrite
their file atomically after every row, so a killed run keeps what it logged.
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from baselines.ppo.evaluation import EvalSummary, evaluate_on_bank
from baselines.ppo.policy import PPOPolicy
from envs.errors import TrainingDivergedError
from envs.io import atomic_write_text, non_finite_counts
from envs.view_bank import ViewBank

__all__ = [
    "DevEvalCallback",
    "FiniteTrainingCallback",
    "ProgressBar",
    "TrainClock",
    "TrainLogCallback",
    "TrainingDivergedError",
    "check_finite_training",
    "write_csv",
]


class ProgressBar(BaseCallback):
    """tqdm progress bar (SB3's own needs ``rich``, which this project does not ship)."""

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = total
        self.bar: tqdm | None = None

    def _on_training_start(self) -> None:
        # a bar redrawn twice a second floods a nohup log; every 10 s is enough there
        interval = 0.5 if sys.stderr.isatty() else 10.0
        self.bar = tqdm(total=self.total, unit="step", desc="ppo", mininterval=interval)

    def _on_step(self) -> bool:
        assert self.bar is not None
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


class TrainClock(BaseCallback):
    """Wall time of training, with time spent in dev evaluation kept apart."""

    def __init__(self) -> None:
        super().__init__()
        self.start_s = time.perf_counter()
        self.eval_s = 0.0

    def _on_training_start(self) -> None:
        self.start_s = time.perf_counter()

    def _on_step(self) -> bool:
        return True

    def wall_s(self) -> float:
        return time.perf_counter() - self.start_s

    def train_s(self) -> float:
        """Wall time minus evaluation: what env steps per second are measured over."""
        return self.wall_s() - self.eval_s


class DevEvalCallback(BaseCallback):
    """Evaluates the current model on the dev scenes every ``eval_freq`` env steps."""

    def __init__(
        self,
        bank: ViewBank,
        seeds: list[int],
        cell_px: int,
        algorithm: str,
        eval_freq: int,
        csv_path: Path,
        clock: TrainClock,
    ) -> None:
        super().__init__()
        self.bank, self.seeds, self.cell_px = bank, seeds, cell_px
        self.algorithm = algorithm
        self.eval_freq = eval_freq
        self.csv_path = csv_path
        self.clock = clock
        self.last_eval_step = -1
        self.last: EvalSummary | None = None
        self.history: list[dict[str, Any]] = []

    def evaluate_now(self) -> EvalSummary:
        t0 = time.perf_counter()
        policy = PPOPolicy(self.model, self.bank.config, self.cell_px, self.algorithm)
        summary = evaluate_on_bank(policy, self.bank, self.seeds)
        self.clock.eval_s += time.perf_counter() - t0
        self.last_eval_step = self.num_timesteps
        self.last = summary
        row = dict(
            timesteps=self.num_timesteps,
            wall_s=round(self.clock.wall_s(), 2),
            mean_steps=summary.mean_steps,
            median_steps=summary.median_steps,
            success_rate=summary.success_rate,
            mean_decision_ms=round(summary.mean_decision_ms, 4),
        )
        self.history.append(row)
        write_csv(self.csv_path, self.history)
        self.logger.record("eval/dev_mean_steps", summary.mean_steps)
        self.logger.record("eval/dev_success_rate", summary.success_rate)
        return summary

    def _on_training_start(self) -> None:
        self.evaluate_now()

    def _on_step(self) -> bool:
        if self.num_timesteps - self.last_eval_step >= self.eval_freq:
            self.evaluate_now()
        return True


class TrainLogCallback(BaseCallback):
    """One CSV row per rollout: throughput, training episode lengths, latest PPO losses.

    SB3 logs an update's losses after the rollout that follows it is collected,
    so each row's ``train_*`` values belong to the update before that rollout.
    """

    LOSSES = (
        "entropy_loss",
        "policy_gradient_loss",
        "value_loss",
        "approx_kl",
        "clip_fraction",
        "explained_variance",
    )

    def __init__(self, csv_path: Path, clock: TrainClock) -> None:
        super().__init__()
        self.csv_path = csv_path
        self.clock = clock
        self.rows: list[dict[str, Any]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        episodes = list(self.model.ep_info_buffer or [])
        values = self.logger.name_to_value
        train_s = self.clock.train_s()
        row: dict[str, Any] = dict(
            timesteps=self.num_timesteps,
            wall_s=round(self.clock.wall_s(), 2),
            env_steps_per_s=round(self.num_timesteps / max(train_s, 1e-9), 1),
            ep_len_mean=float(np.mean([e["l"] for e in episodes])) if episodes else float("nan"),
            ep_rew_mean=float(np.mean([e["r"] for e in episodes])) if episodes else float("nan"),
        )
        for name in self.LOSSES:
            row[f"train_{name}"] = values.get(f"train/{name}", float("nan"))
        self.rows.append(row)
        write_csv(self.csv_path, self.rows)


def check_finite_training(model: Any) -> None:
    """Refuse to go on training, or to save, a model whose last update left a NaN or
    infinite loss or weight (SB3 itself trains on: a NaN policy still picks actions)."""
    losses = {
        name: value
        for name, value in model.logger.name_to_value.items()
        if name.startswith("train/") and name.endswith("loss")
    }
    bad_losses = [f"{name} {value}" for name, value in losses.items() if not np.isfinite(value)]
    weights = model.policy.state_dict()
    bad = non_finite_counts(weights)
    if bad or bad_losses:
        total = sum(int(w.numel()) for w in weights.values())
        found = f"{sum(bad.values())} of {total} policy weights are NaN or infinite"
        if bad_losses:
            found = f"{', '.join(bad_losses)}; {found}"
        raise TrainingDivergedError(
            f"PPO training diverged after {model.num_timesteps} env steps ({found}): lower "
            "--learning-rate or --max-grad-norm; no model was saved"
        )


class FiniteTrainingCallback(BaseCallback):
    """``check_finite_training`` after every PPO update (SB3 updates between rollouts)."""

    def _on_rollout_start(self) -> None:
        check_finite_training(self.model)

    def _on_step(self) -> bool:
        return True


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    buffer: list[str] = []

    class _Sink:
        def write(self, text: str) -> None:
            buffer.append(text)

    writer = csv.DictWriter(_Sink(), fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, "".join(buffer))
