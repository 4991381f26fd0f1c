"""``python -m baselines.ppo train|eval``: train PPO, or evaluate a saved checkpoint.

Options are parsed by ``tyro`` from ``TrainConfig`` and ``EvalConfig`` (every option
has ``--help``). A user error, a bad option value included, prints one line and
exits with status 2; ``--debug`` shows the traceback instead (``envs.runs.run_cli``).
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
from collections.abc import Sequence
from typing import Annotated

import torch
import tyro

from baselines.ppo.evaluation import EvalConfig, evaluate_checkpoint
from baselines.ppo.train import CLI_MODULE, TrainConfig, TrainResult, train

__all__ = ["main", "parse_command"]

_BOX = re.compile(r"[\u2500-\u257f]+")  # the box-drawing characters of tyro's error panel


def _one_line(panel: str) -> str:
    """The message of tyro's error panel, on one line (the help text under it left out)."""
    words: list[str] = []
    for line in panel.splitlines():
        if line.lstrip().startswith("\u256d"):  # the panel's top edge, with its title
            continue
        if "\u2500\u2500\u2500" in line and words:  # the rule between message and help text
            break
        text = _BOX.sub(" ", line).strip()
        if text:
            words.append(text)
    return " ".join(" ".join(words).split()) or "could not parse the command line"


def parse_command(args: Sequence[str]) -> TrainConfig | EvalConfig:
    """The ``train`` or ``eval`` configuration of a command line; ``ValueError`` if it is bad."""
    panel = io.StringIO()
    try:
        with contextlib.redirect_stderr(panel):
            return tyro.cli(
                Annotated[TrainConfig, tyro.conf.subcommand("train")]  # type: ignore[arg-type]
                | Annotated[EvalConfig, tyro.conf.subcommand("eval")],
                args=list(args),
                prog=f"python -m {CLI_MODULE}",
            )
    except SystemExit as exc:
        if exc.code in (0, None):  # --help, printed on stdout
            raise
        raise ValueError(_one_line(panel.getvalue())) from None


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
