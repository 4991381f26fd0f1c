"""The training configuration of ``python -m aif.train``, its checks and its JSON form."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from aif.model import ModelConfig
from envs.errors import UserError
from envs.runs import from_json, to_json

DEFAULT_TOLERANCE_SSE_64 = 75.0

RETIRED_FIELDS: dict[str, Any] = {"normalise_viewpoints": True, "objective": "prior"}
"""Fields older run folders and checkpoints record, with the one value still trained:
a config that records it loads, one that records another value is refused."""


@dataclass
class TrainConfig:
    """Training of the generative model with GECO."""

    seed: int = 0
    """Seed of the data sampler, initialisation and reparameterisation noise."""
    iterations: int = 12_000
    """Number of GECO steps (at least 1)."""
    batch_scenes: int = 10
    """Scenes per batch (paper: 10)."""
    min_context: int = 3
    """Fewest context observations per scene (paper: 3)."""
    max_context: int = 10
    """Most context observations per scene (paper: 10)."""
    learning_rate: float = 1e-3
    """Adam learning rate (paper: 1e-4, which learns too slowly for a 30-minute CPU budget)."""
    tolerance_per_value: float = DEFAULT_TOLERANCE_SSE_64 / (64 * 64 * 3)
    """GECO tolerance per pixel value; x H x W x 3 = 75 at 64 x 64 (paper: 75, see module doc)."""
    lagrange_init: float = 20.0
    """Initial Lagrange multiplier (paper: 20)."""
    lagrange_max: float = 100.0
    """Largest Lagrange multiplier (paper: 100)."""
    lagrange_min: float = 1e-2
    """Smallest Lagrange multiplier."""
    geco_step: float = 1e-2
    """Step size of the multiplicative multiplier update, per unit of relative violation."""
    geco_ma_decay: float = 0.99
    """Decay of the constraint's moving average."""
    warmup_iterations: int = 3_000
    """Autoencoding warm-up: its batches are single-view reconstructions with probability
    falling from 1 to 0, decoded from the belief mean, with the multiplier held (see module doc)."""
    max_grad_norm: float | None = None
    """Clip the gradient's global norm to this (None: no clipping)."""
    threads: int | None = None
    """torch CPU threads; None: the cores free when training starts (``envs.threads``)."""
    eval_every: int = 500
    """Iterations between held-out dev evaluations (and checkpoints)."""
    snapshot_every: int | None = None
    """Also keep the model every N iterations past the warm-up, and the final one, as
    ``<run>/snapshots/model_<iteration>``: the candidates ``analysis.selection`` scores
    (a multiple of ``eval_every``; None: the final model only)."""
    train_bank: Path = Path("data/banks/train.npz")
    """View bank to train on (rendered from ``train_split`` if missing)."""
    train_split: str = "train"
    """Split the train bank holds: ``train`` (the paper's 250 scenes) or ``train-large``."""
    dev_bank: Path = Path("data/banks/dev.npz")
    """View bank of the dev split (rendered if missing)."""
    runs_dir: Path = Path("runs")
    """Where run folders are created."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Architecture (viewpoints are always normalised from the train grid)."""
    resume: Path | None = None
    """Run folder to resume from (its config is used; other flags are ignored)."""
    stop_at: int | None = None
    """With --resume: end at this iteration instead of the saved budget (not below the
    saved iteration)."""
    init_from: Path | None = None
    """Start from this model's weights (a checkpoint stem) instead of a fresh initialisation:
    a second training stage with its own optimiser, multiplier and tolerance."""
    export: Path | None = None
    """Also write the final model to this stem (e.g. aif/checkpoints/spatial_default)."""


def tolerance_sse(cfg: TrainConfig) -> float:
    """Tolerance on one image's summed squared error at the model's resolution."""
    return cfg.tolerance_per_value * cfg.model.image_size**2 * 3


def check_config(cfg: TrainConfig) -> None:
    """Refuse budgets, batch shapes and step sizes that cannot train (e.g. 0 iterations,
    a learning rate of 0, a NaN gradient norm)."""
    if cfg.iterations < 1:
        raise UserError(f"--iterations must be at least 1, got {cfg.iterations}")
    if cfg.eval_every < 1:
        raise UserError(f"--eval-every must be at least 1, got {cfg.eval_every}")
    if cfg.batch_scenes < 1:
        raise UserError(f"--batch-scenes must be at least 1, got {cfg.batch_scenes}")
    if not 1 <= cfg.min_context <= cfg.max_context:
        raise UserError(
            f"need 1 <= --min-context <= --max-context, got {cfg.min_context} and {cfg.max_context}"
        )
    if cfg.snapshot_every is not None and (
        cfg.snapshot_every < 1 or cfg.snapshot_every % cfg.eval_every
    ):
        raise UserError(
            f"--snapshot-every must be a positive multiple of --eval-every {cfg.eval_every}, "
            f"got {cfg.snapshot_every}"
        )
    if cfg.warmup_iterations < 0:
        raise UserError(f"--warmup-iterations must be >= 0, got {cfg.warmup_iterations}")
    if cfg.stop_at is not None and cfg.stop_at < 1:
        raise UserError(f"--stop-at must be at least 1, got {cfg.stop_at}")
    # a NaN or infinite setting trains without complaint and ends in a NaN model
    values = {f.name: getattr(cfg, f.name) for f in fields(cfg)}
    bad = [
        f"--{name.replace('_', '-')} {value}"
        for name, value in values.items()
        if isinstance(value, float) and not math.isfinite(value)
    ]
    if bad:
        raise UserError(f"these options must be finite numbers: {', '.join(bad)}")
    if cfg.learning_rate <= 0:
        raise UserError(f"--learning-rate must be above 0, got {cfg.learning_rate}")
    if cfg.max_grad_norm is not None and cfg.max_grad_norm <= 0:
        raise UserError(
            f"--max-grad-norm must be above 0 (or left unset: no clipping), got {cfg.max_grad_norm}"
        )
    if not 0 < cfg.lagrange_min <= cfg.lagrange_init <= cfg.lagrange_max:
        raise UserError(
            "need 0 < --lagrange-min <= --lagrange-init <= --lagrange-max, got "
            f"{cfg.lagrange_min}, {cfg.lagrange_init} and {cfg.lagrange_max}"
        )


def config_to_json(cfg: TrainConfig) -> dict[str, Any]:
    return to_json(cfg)


def config_from_json(data: dict[str, Any]) -> TrainConfig:
    """A ``TrainConfig`` from ``config_to_json`` output, including older runs' JSON."""
    data = dict(data)
    for name, kept in RETIRED_FIELDS.items():
        value = data.pop(name, kept)
        if value != kept:
            raise UserError(
                f"the saved training config asks for {name}={value!r}, which was retired "
                f"(only {name}={kept!r} is trained now)"
            )
    return from_json(TrainConfig, data)


def spatial_preset(level: str) -> TrainConfig:
    """The shipped ``spatial_default`` map model's recipe on ``level`` (what ``aif`` and
    ``aif-no-memory`` load): 10,000 GECO steps at tolerance 35 (SSE at 64 x 64), on the
    level's ``train-large`` bank (all 3,000 scenes), gradient norms clipped at 1e5.
    ``zoom`` trains 20,000 steps: its high branch was still learning at 10,000 (dev SSE
    105.6 for the 10,000-step run, 69.0 after 20,000; docs/experiments.md). It keeps a
    snapshot every fifth of its budget: the candidates ``analysis.selection`` scores."""
    from envs.levels import bank_path, get_level

    config = get_level(level).config
    rows, cols = config.grid_rows, config.grid_cols
    train_bank = bank_path(level, "train-large")  # paper's: train_large.npz (Level.bank_files)
    iterations = 20_000 if level == "zoom" else 10_000
    return TrainConfig(
        iterations=iterations,
        snapshot_every=iterations // 5,  # the candidates of analysis.selection's rule
        warmup_iterations=3_000,
        train_split="train-large",
        train_bank=train_bank,
        dev_bank=bank_path(level, "dev"),
        tolerance_per_value=0.0028483073,  # 35 / (64 * 64 * 3), as the shipped runs recorded it
        max_grad_norm=100_000.0,
        model=ModelConfig(
            architecture="spatial",
            map_rows=rows,
            map_cols=cols,
            cell_dim=8,
            latent_dim=8 * rows * cols,
            high_side=5 if config.high_grid else 0,
        ),
    )


def gqn_preset(stage: str) -> TrainConfig:
    """The paper-faithful GQN models' recipes (what ``aif-paper`` and ``aif-gqn`` load), one
    thread each, in order:

    - ``paper``: ``gqn_paper``, the paper's configuration, 30,000 GECO steps on ``train``
      (about 45 min);
    - ``stage2``: fine-tuned from ``gqn_paper`` on ``train-large`` at tolerance 50, 24,000
      steps, no warm-up (about 35 min), into ``runs/gqn_stage2``;
    - ``default``: ``gqn_default``, stage 2 with an autoencoding re-warm-up and GECO at
      tolerance 50, 8,000 steps, seed 1 (about 11 min).
    """
    from envs.levels import bank_path

    if stage == "paper":
        return TrainConfig(threads=1, iterations=30_000, export=Path("aif/checkpoints/gqn_paper"))
    fine_tuned = dict(
        threads=1,
        train_split="train-large",
        train_bank=bank_path("paper", "train-large"),
        tolerance_per_value=0.0040690104,  # 50 / (64 * 64 * 3), as the shipped runs recorded it
        max_grad_norm=100_000.0,
    )
    if stage == "stage2":
        return TrainConfig(
            **fine_tuned,  # type: ignore[arg-type]
            init_from=Path("aif/checkpoints/gqn_paper"),
            iterations=24_000,
            warmup_iterations=0,
            export=Path("runs/gqn_stage2"),
        )
    if stage == "default":
        return TrainConfig(
            **fine_tuned,  # type: ignore[arg-type]
            init_from=Path("runs/gqn_stage2"),
            seed=1,
            iterations=8_000,
            warmup_iterations=3_000,
            export=Path("aif/checkpoints/gqn_default"),
        )
    raise UserError(f"unknown GQN stage {stage!r}; choose from paper, stage2, default")


PRESETS: dict[str, Any] = {
    **{
        f"spatial-{level}": (lambda level=level: spatial_preset(level))
        for level in ("paper", "lookalike", "large", "zoom")
    },
    **{
        f"gqn-{stage}": (lambda stage=stage: gqn_preset(stage))
        for stage in ("paper", "stage2", "default")
    },
}
"""The shipped models' recipes, by name (``python -m aif.train --preset NAME``; further
flags override them). ``analysis/recipes.toml`` names the spatial presets, ``make
train-model`` the GQN ones."""
