"""Train the generative model on the ``train`` view bank with GECO (paper, Appendix A).

    python -m aif.train                       # default config, new run folder under runs/
    python -m aif.train --resume runs/<run>   # continue a killed run from its last checkpoint
    python -m aif.train --resume runs/<run> --stop-at N --export STEM   # end early, export

The pieces: ``aif.train_config`` (the configuration and its checks),
``aif.train_data`` (view banks, batches, the loss, the dev error),
``aif.train_state`` (model, optimiser, GECO, both generators, iteration and time,
saved and restored as one file); this module runs the loop and the command line.

Each iteration draws ``batch_scenes`` train scenes, ``3..10`` context views per
scene (one count per batch, so the batch stays a tensor) and one other query
view, fuses the context into the scene belief, decodes a sample at the query
viewpoint and takes a GECO step. The ``dev`` scenes give the held-out error:
context views in, an unseen pose predicted. The ``validation`` scenes are never
touched here.

Tolerance reading: the paper's tolerance of 75 is taken as the summed squared
error of one image with pixels in [0, 1] at 64 x 64 x 3, i.e. 75 / 12288 = 0.0061
per value; ``tolerance_per_value`` keeps that fixed when the resolution changes.

Measured on the train bank, that reading only makes sense with cubes large
enough to matter: with 4 cm cubes an image-blind predictor (the mean of all train
views, a blurred empty table) already scored SSE 75.3, so the tolerance was met by
drawing no cubes. With the suite's 5 cm cubes the blind predictor scores 112, and
75 (0.0061 per value) is kept as the default.

Warm-up: trained on the paper's objective alone from the start, the model sat at
the blind predictor's error for all of 2,500+ iterations (its encoder output the
same latent for every scene). A short autoencoding warm-up (reconstruct the one
view seen, from the belief mean) lets it learn to draw cubes first; its share of
batches falls linearly to zero over ``warmup_iterations``, after which training
is the paper's objective only.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from aif.checkpoint import load_model, save_model
from aif.geco import geco_update
from aif.model import ModelConfig, check_map_fits_task
from aif.model_config import viewpoint_normalisation
from aif.train_config import (
    PRESETS,
    TrainConfig,
    check_config,
    config_from_json,
    config_to_json,
    tolerance_sse,
)
from aif.train_data import (
    Banks,
    batch_loss,
    check_bank_files,
    dev_error,
    load_banks,
    sample_batch,
)
from aif.train_state import CHECKPOINT_NAME, TrainingState, saved_iteration
from envs.active_search import ENV_ID
from envs.config import SearchConfig
from envs.errors import TrainingDivergedError, UserError
from envs.io import atomic_write_json, atomic_write_text, non_finite_counts
from envs.levels import task_id
from envs.runs import (
    append_command,
    exclusive_folder,
    new_run_dir,
    parse_args,
    read_run_config,
    run_cli,
    write_run_files,
)
from envs.threads import configure_threads
from envs.view_bank import ViewBank

__all__ = [
    "TrainConfig",
    "batch_loss",
    "dev_error",
    "main",
    "sample_batch",
    "tolerance_sse",
    "train",
]

MODULE = "aif.train"
LOG_FIELDS = [
    "iteration",
    "elapsed_s",
    "loss",
    "kl",
    "sse",
    "kl_window_max",
    "grad_norm_window_max",
    "lagrange",
    "constraint_ma",
    "dev_sse",
    "dev_sse_k3",
    "dev_sse_k10",
    "dev_latent_var_k3",
    "dev_latent_var_k10",
]


def normalised_model_config(
    model: ModelConfig, task: SearchConfig, poses: np.ndarray
) -> ModelConfig:
    """``model`` with viewpoints centred and scaled from the train grid's poses (and, with a
    high branch, where high views start and how wide they are, from the task's heights)."""
    tan = float(np.tan(task.fov_rad / 2))
    norm = viewpoint_normalisation(poses, task.height_m * tan)
    if model.high_side:
        if not task.high_grid:
            raise UserError("--model.high-side needs a task with high poses (the zoom level)")
        norm["high_above_m"] = (task.height_m + task.high_height_m) / 2
        norm["high_view_half_width"] = task.high_height_m * tan / norm["viewpoint_scale"][0]
    model = dataclasses.replace(model, **norm)
    check_map_fits_task(model, task)
    return model


def start_state(cfg: TrainConfig, run_dir: Path, task: SearchConfig) -> TrainingState:
    """A fresh state (from ``--init-from``'s weights if given), or the run's checkpoint."""
    start = load_model(cfg.init_from, expect=task)[0] if cfg.init_from is not None else None
    state = TrainingState.fresh(cfg, cfg.model, start)
    if saved_iteration(run_dir) > 0:
        state.restore(run_dir / CHECKPOINT_NAME)
        print(f"resuming {run_dir} from iteration {state.iteration}", file=sys.stderr)
    if state.iteration > cfg.iterations:
        raise UserError(
            f"{run_dir} is already at iteration {state.iteration}, past the budget {cfg.iterations}"
        )
    return state


def open_log(path: Path, start_iter: int) -> None:
    """Start the CSV log, or drop the rows written after the checkpoint resumed from."""
    kept: list[dict[str, str]] = []
    if start_iter > 0 and path.exists():
        with open(path, newline="") as fh:
            kept = [r for r in csv.DictReader(fh) if int(r["iteration"]) <= start_iter]
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, LOG_FIELDS)
        writer.writeheader()
        writer.writerows(kept)


DIVERGED_REMEDY = (
    "lower --learning-rate or set --max-grad-norm; nothing of a diverged run is saved "
    "(the run folder's last checkpoint, if any, is kept)"
)


def check_finite_weights(state: TrainingState) -> None:
    """Stop training once a weight is NaN or infinite (it never recovers, and would be saved)."""
    bad = non_finite_counts(state.model.state_dict())
    if bad:
        raise TrainingDivergedError(
            f"training diverged at iteration {state.iteration}: {sum(bad.values())} model "
            f"weights are NaN or infinite (first: {sorted(bad)[0]}); {DIVERGED_REMEDY}"
        )


def gradient_norm(model: torch.nn.Module) -> torch.Tensor:
    """The global 2-norm of the model's gradients, as ``clip_grad_norm_`` measures it, with
    no gradient changed (that function rescales even under an infinite limit)."""
    norms = [torch.linalg.vector_norm(p.grad) for p in model.parameters() if p.grad is not None]
    return torch.linalg.vector_norm(torch.stack(norms)) if norms else torch.zeros(())


def train_step(
    cfg: TrainConfig, state: TrainingState, bank: Any, poses: torch.Tensor, tol: float
) -> dict[str, float]:
    """One GECO step (or warm-up step) at ``state.iteration``; advances the iteration."""
    it = state.iteration
    scenes, context, query = sample_batch(
        bank, state.rng, cfg.batch_scenes, cfg.min_context, cfg.max_context
    )
    warm = it < cfg.warmup_iterations
    if warm and state.rng.random() < 1.0 - it / cfg.warmup_iterations:
        context, query = context[:, :1], context[:, 0]  # reconstruct the one view seen
    kl, sse = batch_loss(
        state.model, bank, poses, scenes, context, query, state.noise, sample=not warm
    )
    constraint = sse.mean() - tol
    loss = kl.mean() + state.geco.lagrange * constraint
    if not torch.isfinite(loss):  # a step on a NaN loss would make every weight NaN
        raise TrainingDivergedError(
            f"training diverged at iteration {it}: the loss is {loss.item()}; {DIVERGED_REMEDY}"
        )
    state.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = gradient_norm(state.model)  # before clipping: what a divergence shows
    if cfg.max_grad_norm is not None:
        torch.nn.utils.clip_grad_norm_(state.model.parameters(), cfg.max_grad_norm)
    state.optimizer.step()
    if not warm:  # the multiplier only tracks the paper's objective
        state.geco = geco_update(
            state.geco,
            constraint.item(),
            tol,
            cfg.geco_step,
            cfg.lagrange_min,
            cfg.lagrange_max,
            cfg.geco_ma_decay,
        )
    state.iteration = it + 1
    return dict(
        loss=loss.item(), kl=kl.mean().item(), sse=sse.mean().item(), grad_norm=grad_norm.item()
    )


class WindowMax:
    """The largest batch KL and gradient norm since the last log row.

    A divergence shows as one huge batch KL that the next rows no longer show (zoom's seed 2:
    1.1e7 at iteration 9,000, between two rows); the log keeps these maxima so it records it.
    A row is written exactly where the training checkpoint is saved, so a run resumed from
    a row on the ``eval_every`` grid starts a window where the uninterrupted run did and logs
    the same maxima (a ``--stop-at`` off that grid adds a row, and a window boundary).
    """

    def __init__(self) -> None:
        self.kl = self.grad_norm = -math.inf

    def update(self, losses: dict[str, float]) -> None:
        self.kl = max(self.kl, losses["kl"])
        self.grad_norm = max(self.grad_norm, losses["grad_norm"])

    def take(self) -> dict[str, float]:
        """The maxima of the window now ending, for its log row; starts the next window."""
        out = dict(kl_window_max=self.kl, grad_norm_window_max=self.grad_norm)
        self.kl = self.grad_norm = -math.inf
        return out


def record_dev_error(
    state: TrainingState,
    banks: Banks,
    run_dir: Path,
    tol: float,
    losses: dict[str, float],
    window: dict[str, float],
    writer: Any,
) -> dict[str, float]:
    """Dev error, one CSV row (with ``window``'s maxima since the last) and the training
    checkpoint at ``state.iteration``."""
    check_finite_weights(state)
    dev = dev_error(state.model, banks.dev)
    if state.time_to_tolerance_s is None and dev["dev_sse"] <= tol:
        state.time_to_tolerance_s = state.elapsed_s
    for k, v in dev.items():
        writer.add_scalar(f"dev/{k}", v, state.iteration)
    row = dict(
        iteration=state.iteration,
        elapsed_s=round(state.elapsed_s, 2),
        lagrange=state.geco.lagrange,
        constraint_ma=state.geco.constraint_ma,
        loss=losses["loss"],
        kl=losses["kl"],
        sse=losses["sse"],
        **window,
        **dev,
    )
    with open(run_dir / "train_log.csv", "a", newline="") as fh:
        csv.DictWriter(fh, LOG_FIELDS).writerow(row)
    state.save(run_dir / CHECKPOINT_NAME)
    return dev


SNAPSHOTS = "snapshots"


def snapshot_stem(run_dir: Path, iteration: int) -> Path:
    """Where a run keeps its model at ``iteration`` (``TrainConfig.snapshot_every``)."""
    return run_dir / SNAPSHOTS / f"model_{iteration:06d}"


def keep_snapshot(
    cfg: TrainConfig, state: TrainingState, task: SearchConfig, run_dir: Path, dev: dict[str, float]
) -> None:
    """Save the model as a selection candidate where ``snapshot_every`` asks for one: every
    N iterations past the warm-up, and at the end of the budget. Its metrics are those a
    finished run records, at its iteration (``dev``: the dev error just measured)."""
    it = state.iteration
    every = cfg.snapshot_every
    if every is None or it <= cfg.warmup_iterations:
        return
    if it % every == 0 or it == cfg.iterations:
        metrics = dict(
            iterations=it,
            train_time_s=round(state.elapsed_s, 1),
            tolerance_sse=tolerance_sse(cfg),
            time_to_tolerance_s=state.time_to_tolerance_s,
            final_lagrange=state.geco.lagrange,
            **dev,
        )
        extra = dict(train_config=config_to_json(cfg), metrics=metrics)
        stem = snapshot_stem(run_dir, it)
        stem.parent.mkdir(exist_ok=True)
        save_model(stem, state.model, task, extra)


def run_loop(
    cfg: TrainConfig, state: TrainingState, banks: Banks, run_dir: Path, progress: bool
) -> dict[str, float]:
    """Train from ``state.iteration`` to ``cfg.iterations``; returns the last dev error."""
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(run_dir / "tensorboard"), purge_step=state.iteration)
    poses = torch.from_numpy(banks.train.poses)
    tol = tolerance_sse(cfg)
    dev: dict[str, float] = {}
    bar = tqdm(
        total=cfg.iterations,
        initial=state.iteration,
        disable=not progress,
        desc=cfg.model.architecture,
    )
    t0 = time.perf_counter() - state.elapsed_s
    window = WindowMax()
    state.model.train()
    try:
        while state.iteration < cfg.iterations:
            losses = train_step(cfg, state, banks.train, poses, tol)
            window.update(losses)
            step = state.iteration
            bar.update(1)
            if step % 50 == 0:
                bar.set_postfix(
                    sse=f"{losses['sse']:.1f}",
                    kl=f"{losses['kl']:.1f}",
                    lam=f"{state.geco.lagrange:.2f}",
                )
                writer.add_scalar("train/sse", losses["sse"], step)
                writer.add_scalar("train/kl", losses["kl"], step)
                writer.add_scalar("train/lagrange", state.geco.lagrange, step)
            if step % cfg.eval_every == 0 or step == cfg.iterations:
                state.elapsed_s = time.perf_counter() - t0
                dev = record_dev_error(state, banks, run_dir, tol, losses, window.take(), writer)
                keep_snapshot(cfg, state, banks.train.config, run_dir, dev)
    finally:  # also when training diverged: its error then starts a line of its own
        bar.close()
        writer.close()
    state.elapsed_s = time.perf_counter() - t0
    return dev


def finish(
    cfg: TrainConfig, state: TrainingState, banks: Banks, run_dir: Path, dev: dict[str, float]
) -> dict[str, Any]:
    """Write the run's model and metrics, and the exported copy with ``--export``."""
    if state.iteration < 1:
        raise UserError("refusing to write an untrained model (0 iterations)")
    check_finite_weights(state)
    if not dev:  # resumed at the end: still report the held-out error
        dev = dev_error(state.model, banks.dev)
    metrics = dict(
        iterations=cfg.iterations,
        train_time_s=round(state.elapsed_s, 1),
        iterations_per_s=round(cfg.iterations / max(state.elapsed_s, 1e-9), 2),
        tolerance_sse=tolerance_sse(cfg),
        time_to_tolerance_s=state.time_to_tolerance_s,
        final_lagrange=state.geco.lagrange,
        **dev,
    )
    extra = dict(train_config=config_to_json(cfg), metrics=metrics)
    save_model(run_dir / "model", state.model, banks.train.config, extra)
    atomic_write_json(run_dir / "metrics.json", metrics)
    if cfg.export is not None:
        save_model(cfg.export, state.model, banks.train.config, extra)
        stem = Path(cfg.export)
        for name in ("train_log.csv", "command.txt"):
            if (run_dir / name).exists():
                atomic_write_text(
                    stem.with_name(f"{stem.name}_{name}"), (run_dir / name).read_text()
                )
    return metrics


def train(cfg: TrainConfig, run_dir: Path, progress: bool = True) -> dict[str, Any]:
    """Run (or resume) training in ``run_dir``; returns the final metrics."""
    check_config(cfg)
    configure_threads(cfg.threads)
    banks = load_banks(cfg.train_bank, cfg.train_split, cfg.dev_bank, cfg.model)
    model = normalised_model_config(cfg.model, banks.train.config, banks.train.poses)
    cfg = dataclasses.replace(cfg, model=model)
    state = start_state(cfg, run_dir, banks.train.config)
    open_log(run_dir / "train_log.csv", state.iteration)
    dev = run_loop(cfg, state, banks, run_dir, progress)
    return finish(cfg, state, banks, run_dir, dev)


def resumed_config(cli: TrainConfig, run_dir: Path) -> TrainConfig:
    """The run folder's config with ``--stop-at`` and ``--export`` from the command line
    (an edited ``config.json`` is refused, its changed fields named: ``read_run_config``)."""
    saved = config_from_json(read_run_config(run_dir))
    done = saved_iteration(run_dir)
    if cli.stop_at is not None and cli.stop_at < done:
        raise UserError(
            f"--stop-at {cli.stop_at} is below the iteration {done} that {run_dir} was saved at"
        )
    return dataclasses.replace(
        saved, resume=run_dir, export=cli.export, iterations=cli.stop_at or saved.iterations
    )


def main(argv: list[str]) -> None:
    """``python -m aif.train``: a new run folder, or ``--resume`` one. ``--preset NAME``
    (anywhere; recorded in command.txt as given) starts from a shipped model's recipe (``aif.train_config.PRESETS``); the other
    flags override it."""
    preset, given = None, list(argv)
    if "--preset" in given:
        at = given.index("--preset")
        if at + 1 >= len(given) or given[at + 1] not in PRESETS:
            raise UserError(f"--preset takes one of {sorted(PRESETS)}")
        preset = PRESETS[given[at + 1]]()
        given = given[:at] + given[at + 2 :]
    cli = parse_args(TrainConfig, given, MODULE, default=preset)
    check_config(cli)
    if cli.resume is not None:
        run_dir = cli.resume
        cfg = resumed_config(cli, run_dir)
        check_config(cfg)
    else:
        if cli.stop_at is not None:
            raise UserError("--stop-at ends a resumed run early; use --iterations for a new run")
        cfg = cli
        check_bank_files(cfg.train_bank, cfg.dev_bank)  # before the run folder is made
        task = task_id(ViewBank.read_config(cfg.train_bank)) if cfg.train_bank.exists() else ENV_ID
        run_dir = new_run_dir(cfg.runs_dir, task, cfg.model.architecture, cfg.seed)
    with exclusive_folder(run_dir, "run folder"):
        if cli.resume is not None:
            append_command(run_dir, f"resumed at iteration budget {cfg.iterations}", MODULE, argv)
        else:
            write_run_files(run_dir, config_to_json(cfg), MODULE, argv)
        metrics = train(cfg, run_dir)
    print(json.dumps(metrics, indent=2))
    print(f"run folder: {run_dir}", file=sys.stderr)


if __name__ == "__main__":
    run_cli(main)
