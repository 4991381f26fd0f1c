"""The shipped checkpoints' training records in one table, read from their JSON files.

    python -m analysis.checkpoints            # writes docs/results/checkpoints.{csv,md}
    python -m analysis.checkpoints --check    # changes nothing; exit 1 if they are stale

One row per shipped checkpoint of the registry's learned agents, per level and training
seed (agents sharing a checkpoint, as ``aif`` and ``aif-no-memory`` do, share its row):
what its training recorded beside it, so that a seed's numbers are read, not copied by
hand. Generative models (``aif.train``) give their dev SSE (an unseen view's summed
squared error at 64 x 64, predicted from 3-10 context views; the GECO tolerance beside it),
the latent's variance after 3 dev views (``dev_latent_var_k3``: a ``zoom`` model stuck near
0.59 never learned to read a high view, docs/scale.md) and their training time; PPO policies
(``baselines.ppo``) their mean steps on the 40 dev scenes as their training evaluated them
(greedy actions; ``ppo-lstm`` runs sampled in the comparisons) and their training time.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import pandas as pd

from analysis.agents import AGENTS
from envs.errors import UserError
from envs.io import write_generated
from envs.levels import LEVELS
from envs.runs import parse_args, run_cli

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "docs" / "results"


class CheckpointRow(NamedTuple):
    """What one shipped checkpoint's JSON records of its training."""

    checkpoint: str
    """Its path in the repository (a model stem, or a PPO zip)."""
    agents: str
    """The registry's agents that load it, space-separated."""
    level: str
    training_seed: int
    budget: int
    """GECO iterations (models) or environment steps (PPO)."""
    train_time_s: float
    """Training wall time recorded beside it (upper bounds where other jobs shared the cores)."""
    dev_sse: float | None
    """Models: mean dev SSE of an unseen view at 64 x 64, over contexts of 3-10 views."""
    tolerance_sse: float | None
    """Models: the GECO tolerance on that SSE."""
    dev_latent_var_k3: float | None
    """Models: the latent's mean variance after 3 dev views."""
    dev_mean_steps: float | None
    """PPO policies: mean steps on the dev scenes, greedy, as their training evaluated them."""
    curve_change: float | None
    """PPO policies: the relative change of the mean training episode length from the
    next-to-last to the last ``WINDOW_STEPS`` of training (``curve_change``); flat within
    ``FLAT_CHANGE``."""


WINDOW_STEPS = 100_000
"""The training windows a learning curve's flatness is judged on (issue #46)."""
FLAT_CHANGE = 0.02
"""A curve whose last two windows' mean episode lengths differ by less than this is flat."""


def curve_change(log: Path) -> float:
    """``(last - previous) / previous`` of the mean ``ep_len_mean`` over the last two
    ``WINDOW_STEPS``-step windows of a PPO training log (negative: still falling)."""
    table = pd.read_csv(log)
    end = int(table["timesteps"].max())
    last = table[table["timesteps"] > end - WINDOW_STEPS]["ep_len_mean"].mean()
    window = (table["timesteps"] > end - 2 * WINDOW_STEPS) & (
        table["timesteps"] <= end - WINDOW_STEPS
    )
    previous = table[window]["ep_len_mean"].mean()
    return float((last - previous) / previous)


def _json_of(path: Path) -> Path:
    """The JSON written beside a checkpoint: ``stem.json`` for a model, ``x.json`` for ``x.zip``."""
    return path.with_suffix(".json") if path.suffix == ".zip" else Path(f"{path}.json")


def read_row(path: Path, agents: list[str], level: str, seed: int) -> CheckpointRow:
    """One checkpoint's row from its JSON; a JSON with neither a model's ``metrics`` nor a
    policy's ``dev_eval`` is refused, naming it."""
    meta: dict[str, Any] = json.loads(_json_of(path).read_text())
    common = dict(
        checkpoint=path.relative_to(REPO).as_posix() if path.is_relative_to(REPO) else str(path),
        agents=" ".join(agents),
        level=level,
        training_seed=seed,
    )
    if "metrics" in meta:
        m = meta["metrics"]
        return CheckpointRow(
            **common,  # type: ignore[arg-type]
            budget=int(m["iterations"]),
            train_time_s=float(m["train_time_s"]),
            dev_sse=float(m["dev_sse"]),
            tolerance_sse=float(m["tolerance_sse"]),
            dev_latent_var_k3=float(m["dev_latent_var_k3"]) if "dev_latent_var_k3" in m else None,
            dev_mean_steps=None,
            curve_change=None,
        )
    if "dev_eval" in meta:
        return CheckpointRow(
            **common,  # type: ignore[arg-type]
            budget=int(meta["timesteps"]),
            train_time_s=float(meta["training_wall_s"]),
            dev_sse=None,
            tolerance_sse=None,
            dev_latent_var_k3=None,
            dev_mean_steps=float(meta["dev_eval"]["ppo"]["mean_steps"]),  # the trained policy
            curve_change=curve_change(path.with_name(f"{path.stem}_train_log.csv")),
        )
    raise UserError(f"{_json_of(path)}: records neither a model's metrics nor a policy's dev_eval")


def checkpoint_rows() -> pd.DataFrame:
    """Every shipped checkpoint of every learned agent, level and training seed."""
    users: dict[tuple[Path, str, int], list[str]] = {}
    for spec in AGENTS.values():
        if not spec.learned:
            continue
        for level in spec.levels:
            for seed in spec.training_seeds(level):
                path = spec.checkpoint_for(level, seed)
                assert path is not None  # a learned agent has one
                users.setdefault((path, level, seed), []).append(spec.name)
    rows = [read_row(path, names, level, seed) for (path, level, seed), names in users.items()]
    table = pd.DataFrame(rows, columns=CheckpointRow._fields)
    table["level"] = pd.Categorical(table["level"], categories=list(LEVELS), ordered=True)
    table = table.sort_values(["level", "agents", "training_seed"], kind="stable")
    table["level"] = table["level"].astype(str)
    return table.reset_index(drop=True)


def _number(value: Any, digits: int) -> str:
    return "" if value is None or pd.isna(value) else f"{value:,.{digits}f}"


def _curve(change: Any) -> str:
    if change is None or pd.isna(change):
        return ""
    return f"{change:+.1%}" + (" flat" if abs(change) < FLAT_CHANGE else "")


def markdown(table: pd.DataFrame) -> str:
    """The table as Markdown, with its caption."""
    lines = [
        "| level | checkpoint | agents | seed | budget | training (s) | dev SSE (tolerance) "
        "| latent var, 3 views | dev mean steps | last 100k vs the 100k before |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in table.itertuples():
        sse = "" if pd.isna(r.dev_sse) else f"{r.dev_sse:.1f} ({r.tolerance_sse:.0f})"
        lines.append(
            f"| {r.level} | `{r.checkpoint}` | {r.agents} | {r.training_seed} | {r.budget:,} "
            f"| {_number(r.train_time_s, 0)} | {sse} | {_number(r.dev_latent_var_k3, 3)} "
            f"| {_number(r.dev_mean_steps, 2)} | {_curve(r.curve_change)} |"
        )
    caption = (
        "What each shipped checkpoint's JSON records of its training (made by python -m "
        "analysis.checkpoints from the files beside each checkpoint; their commands are in "
        "`<checkpoint>_command.txt`, their logs in `<checkpoint>_train_log.csv`). Budget: GECO "
        "iterations (models) or environment steps (PPO). Training time: wall seconds on the "
        "machine that trained it, an upper bound where other jobs shared its cores. Dev SSE: a "
        "model's mean summed squared error of an unseen view at 64 x 64, predicted from 3-10 "
        "context views of a dev scene, with its GECO tolerance. Latent var: the model latent's mean variance after "
        "3 dev views. Dev mean steps: the PPO policy's greedy actions on the 40 dev scenes, as its "
        "training evaluated it (ppo-lstm runs sampled in the comparisons). Last 100k vs the "
        "100k before: the change of the PPO policy's mean training episode length between its "
        f"last two {WINDOW_STEPS:,}-step windows, 'flat' within {FLAT_CHANGE:.0%} (issue #46's "
        "rule for a trained-to-convergence peer); a negative change is still learning. Seed 0 is the "
        "default checkpoint; seeds 1-4 live under `seeds/`."
    )
    return "\n".join(lines) + "\n\n" + caption + "\n"


@dataclass
class CheckpointsArgs:
    """The shipped checkpoints' training table (checkpoints.csv and checkpoints.md)."""

    out: Path = OUT
    """Folder of the two files."""
    check: bool = False
    """Change nothing; exit 1 if the files are out of date."""


def main(argv: list[str] | None = None) -> int:
    args = parse_args(CheckpointsArgs, argv, "analysis.checkpoints")
    table = checkpoint_rows()
    files = {
        args.out / "checkpoints.csv": table.to_csv(index=False, float_format="%.6g"),
        args.out / "checkpoints.md": markdown(table),
    }
    return write_generated(files, args.check, "python -m analysis.checkpoints")


if __name__ == "__main__":
    run_cli(main)
