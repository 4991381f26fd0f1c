"""``python -m baselines.ppo train|eval|export``: train PPO, evaluate or ship a checkpoint.

Options are parsed by ``tyro`` from ``TrainConfig`` and ``EvalConfig`` (every option
has ``--help``). A user error, a bad option value included, prints one line and
exits with status 2; ``--debug`` shows the traceback instead (``envs.runs.run_cli``).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Annotated

import torch
import tyro

from baselines.ppo.evaluation import EvalConfig, evaluate_checkpoint
from baselines.ppo.policy import load_ppo
from baselines.ppo.train import CLI_MODULE, TrainConfig, TrainResult, train
from envs.errors import MissingFileError
from envs.io import atomic_write
from envs.runs import parse_args

__all__ = ["main", "parse_command"]


@dataclass
class ExportConfig:
    """Copy a finished training run's model, its JSON, log, learning curve and command
    beside a checkpoint stem (e.g. ``baselines/checkpoints/lookalike/ppo_default``)."""

    run: Path
    """The run folder (``runs/<task>__ppo__<seed>__<time>``)."""
    to: Path
    """Checkpoint stem to write ``<stem>.zip``, ``<stem>.json`` and ``<stem>_*`` beside."""


EXPORTED = {
    "model.zip": ".zip",
    "model.json": ".json",
    "train_log.csv": "_train_log.csv",
    "learning_curve.png": "_learning_curve.png",
    "command.txt": "_command.txt",
}
"""Run file -> suffix of the exported file."""


def _copy(source: Path, target: Path) -> None:
    target.write_bytes(source.read_bytes())


def export_run(config: ExportConfig) -> list[Path]:
    """Copy a run's files beside ``config.to`` (atomically, each one); refuses a run
    that has not finished (no model) or a model that does not load."""
    missing = [name for name in EXPORTED if not (config.run / name).exists()]
    if missing:
        raise MissingFileError(f"{config.run} is not a finished PPO run: it lacks {missing}")
    load_ppo(config.run / "model.zip")  # verified before anything is written
    written = []
    for name, suffix in EXPORTED.items():
        target = config.to.with_name(config.to.name + suffix)
        written.append(atomic_write(target, partial(_copy, config.run / name)))
    return written


def parse_command(args: Sequence[str]) -> TrainConfig | EvalConfig | ExportConfig:
    """The ``train`` or ``eval`` configuration of a command line; ``ValueError`` if it is bad."""
    spec = (
        Annotated[TrainConfig, tyro.conf.subcommand("train")]  # type: ignore[arg-type]
        | Annotated[EvalConfig, tyro.conf.subcommand("eval")]
        | Annotated[ExportConfig, tyro.conf.subcommand("export")]
    )
    return parse_args(spec, args, CLI_MODULE)


def _print_training(result: TrainResult) -> None:
    s = result.summary
    dev = s["dev_eval"]
    print(
        f"run folder {result.run_dir}\n"
        f"{s['timesteps']} steps in {s['training_wall_s']} s "
        f"({s['env_steps_per_s']} env steps/s excluding {s['eval_wall_s']} s of evaluation)\n"
        f"dev mean steps to goal: {s.get('agent', 'ppo')} {dev['ppo']['mean_steps']:.2f} "
        f"(success {dev['ppo']['success_rate']:.2f}), "
        f"random {dev['random']['mean_steps']:.2f}, "
        f"grid {dev['grid']['mean_steps']:.2f}, "
        f"colour heuristic {dev['heuristic']['mean_steps']:.2f}"
    )


def main(argv: Sequence[str] | None = None) -> None:
    """Run one command; ``argv`` defaults to the process arguments (recorded in the run)."""
    args = list(sys.argv[1:] if argv is None else argv)
    command = parse_command(args)
    if isinstance(command, TrainConfig):
        _print_training(train(command, argv=args))
        return
    if isinstance(command, ExportConfig):
        print("\n".join(str(p) for p in export_run(command)))
        return
    torch.set_num_threads(1)
    for name, res in evaluate_checkpoint(command).items():
        print(
            f"{name}: mean steps {res.mean_steps:.2f}, median {res.median_steps:.1f}, "
            f"success {res.success_rate:.2f} over {len(res.steps)} scenes"
        )
