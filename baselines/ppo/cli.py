"""``python -m baselines.ppo train|eval``: train PPO, or evaluate a saved checkpoint.

Options are parsed by ``tyro`` from ``TrainConfig`` and ``EvalConfig`` (every option
has ``--help``). A user error, a bad option value included, prints one line and
exits with status 2; ``--debug`` shows the traceback instead (``envs.runs.run_cli``).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Annotated

import torch
import tyro

from baselines.ppo.evaluation import EvalConfig, evaluate_checkpoint
from baselines.ppo.train import CLI_MODULE, TrainConfig, TrainResult, train
from envs.runs import parse_args

__all__ = ["main", "parse_command"]


def parse_command(args: Sequence[str]) -> TrainConfig | EvalConfig:
    """The ``train`` or ``eval`` configuration of a command line; ``ValueError`` if it is bad."""
    spec = (
        Annotated[TrainConfig, tyro.conf.subcommand("train")]  # type: ignore[arg-type]
        | Annotated[EvalConfig, tyro.conf.subcommand("eval")]
    )
    return parse_args(spec, args, CLI_MODULE)


def _print_training(result: TrainResult) -> None:
    s = result.summary
    dev = s["dev_eval"]
    print(
        f"run folder {result.run_dir}\n"
        f"{s['timesteps']} steps in {s['training_wall_s']} s "
        f"({s['env_steps_per_s']} env steps/s excluding {s['eval_wall_s']} s of evaluation)\n"
        f"dev mean steps to goal: ppo {dev['ppo']['mean_steps']:.2f} "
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
    torch.set_num_threads(1)
    for name, res in evaluate_checkpoint(command).items():
        print(
            f"{name}: mean steps {res.mean_steps:.2f}, median {res.median_steps:.1f}, "
            f"success {res.success_rate:.2f} over {len(res.steps)} scenes"
        )
