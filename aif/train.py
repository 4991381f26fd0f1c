"""Train the generative model on the ``train`` view bank with GECO (paper, Appendix A).

    python -m aif.train                       # default config, new run folder under runs/
    python -m aif.train --resume runs/<run>   # continue a killed run from its last checkpoint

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
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import tyro
from tqdm import tqdm

from aif.belief import Belief, fuse_many, kl_divergence, kl_to_standard_normal
from aif.checkpoint import load_tensors, save_model, save_tensors
from aif.geco import GecoState, geco_update
from aif.model import (
    GenerativeModel,
    ModelConfig,
    check_map_fits_task,
    images_to_tensor,
    viewpoint_normalisation,
)
from envs.active_search import ENV_ID
from envs.io import atomic_write_json, atomic_write_text
from envs.splits import SPLITS, TRAINING_SPLITS
from envs.view_bank import ViewBank

PAPER_TOLERANCE_SSE_64 = 75.0
DEFAULT_TOLERANCE_SSE_64 = 75.0


@dataclass
class TrainConfig:
    """Training of the GQN-like generative model with GECO."""

    seed: int = 0
    """Seed of the data sampler, initialisation and reparameterisation noise."""
    iterations: int = 12_000
    """Number of GECO steps."""
    batch_scenes: int = 10
    """Scenes per batch (paper: 10)."""
    min_context: int = 3
    """Fewest context observations per scene (paper: 3)."""
    max_context: int = 10
    """Most context observations per scene (paper: 10)."""
    objective: Literal["prior", "conditional"] = "prior"
    """'prior': the paper's ``KL[Q(s|C) || N(0, I)]``, the query decoded from a sample of the
    context belief. 'conditional': the GQN bound, ``KL[Q(s|C, o_q) || Q(s|C)]`` with the
    query decoded from a sample of the belief that has seen it, which trains the belief
    after C to be uncertain about what C does not show (see module doc)."""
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
    threads: int = 2
    """torch CPU threads."""
    eval_every: int = 500
    """Iterations between held-out dev evaluations (and checkpoints)."""
    train_bank: Path = Path("data/banks/train.npz")
    """View bank to train on (rendered from ``train_split`` if missing)."""
    train_split: str = "train"
    """Split the train bank holds: ``train`` (the paper's 250 scenes) or ``train-large``."""
    dev_bank: Path = Path("data/banks/dev.npz")
    """View bank of the dev split (rendered if missing)."""
    runs_dir: Path = Path("runs")
    """Where run folders are created."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Architecture."""
    normalise_viewpoints: bool = True
    """Centre and scale viewpoints to about +-1 from the train grid (off: raw metres, as the paper)."""
    resume: Path | None = None
    """Run folder to resume from (its config is used; other flags are ignored)."""
    stop_at: int | None = None
    """With --resume: end at this iteration instead of the saved budget (e.g. to stop early)."""
    init_from: Path | None = None
    """Start from this model's weights (a checkpoint stem) instead of a fresh initialisation:
    a second training stage with its own optimiser, multiplier and tolerance."""
    export: Path | None = None
    """Also write the final model to this stem (e.g. aif/checkpoints/gqn_default)."""


def tolerance_sse(cfg: TrainConfig) -> float:
    """Tolerance on one image's summed squared error at the model's resolution."""
    return cfg.tolerance_per_value * cfg.model.image_size**2 * 3


def encode_views(
    model: GenerativeModel, images: torch.Tensor, viewpoints: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-view Gaussians (B, K, D) from (B, K, H, W, 3) uint8 images and (B, K, 7) viewpoints."""
    b, k = images.shape[:2]
    mu, var = model.encoder(images_to_tensor(images.flatten(0, 1)), viewpoints.flatten(0, 1))
    return mu.view(b, k, -1), var.view(b, k, -1)


def encode_context(
    model: GenerativeModel,
    images: torch.Tensor,
    viewpoints: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> Belief:
    """Scene beliefs from (B, K, H, W, 3) uint8 images and (B, K, 7) viewpoints."""
    return fuse_many(*encode_views(model, images, viewpoints), mask)


def sample_batch(
    bank: ViewBank, rng: np.random.Generator, batch: int, min_k: int, max_k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scene indices (B,), context poses (B, K), query poses (B,); query not in context."""
    scenes = rng.choice(len(bank.seeds), size=batch, replace=len(bank.seeds) < batch)
    k = int(rng.integers(min_k, max_k + 1))
    perms = np.stack([rng.permutation(bank.images.shape[1]) for _ in range(batch)])
    return scenes, perms[:, :k], perms[:, k]


def batch_loss(
    model: GenerativeModel,
    bank: ViewBank,
    poses: torch.Tensor,
    scenes: np.ndarray,
    context: np.ndarray,
    query: np.ndarray,
    generator: torch.Generator | None = None,
    sample: bool = True,
    objective: str = "prior",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-scene (KL term, summed squared error of the query view).

    ``objective='prior'``: ``KL[Q(s|C) || N(0, I)]``, decoding a sample of ``Q(s|C)``.
    ``objective='conditional'``: ``KL[Q(s|C, o_q) || Q(s|C)]``, decoding a sample of
    ``Q(s|C, o_q)``: the information the query view adds beyond the context, which is
    the agent's epistemic value of that view.
    """
    if objective not in ("prior", "conditional"):
        raise ValueError(f"objective must be 'prior' or 'conditional', got {objective!r}")
    target_u8 = torch.from_numpy(bank.images[scenes, query])
    if objective == "conditional":
        seen = np.concatenate([context, query[:, None]], axis=1)
        images = torch.from_numpy(bank.images[scenes[:, None], seen])
        mu, var = encode_views(model, images, poses[torch.from_numpy(seen)])
        before = fuse_many(mu[:, :-1], var[:, :-1])
        belief = fuse_many(mu, var)
        kl = kl_divergence(belief, before)
    else:
        images = torch.from_numpy(bank.images[scenes[:, None], context])
        belief = encode_context(model, images, poses[torch.from_numpy(context)])
        kl = kl_to_standard_normal(belief)
    eps = torch.randn(belief.mu.shape, generator=generator)
    latent = belief.mu + belief.var.sqrt() * eps if sample else belief.mu
    predicted = model.decoder(latent, poses[torch.from_numpy(query)])
    sse = ((predicted - images_to_tensor(target_u8)) ** 2).flatten(1).sum(dim=1)
    return kl, sse


@torch.no_grad()
def evaluate_dev(model: GenerativeModel, bank: ViewBank, seed: int = 1234) -> dict[str, float]:
    """Held-out error on dev scenes: a fixed draw of contexts and an unseen query pose.

    The belief mean is decoded (no sampling), for a stable number. ``dev_sse`` averages
    context sizes 3..10 like the training constraint; k=3 and k=10 are reported too.
    """
    model.eval()
    rng = np.random.default_rng(seed)
    poses = torch.from_numpy(bank.poses)
    out: dict[str, float] = {}
    all_sse = []
    for k in range(3, 11):
        scenes = np.arange(len(bank.seeds))
        perms = np.stack([rng.permutation(bank.images.shape[1]) for _ in scenes])
        context, query = perms[:, :k], perms[:, k]
        images = torch.from_numpy(bank.images[scenes[:, None], context])
        belief = encode_context(model, images, poses[torch.from_numpy(context)])
        predicted = model.decoder(belief.mu, poses[torch.from_numpy(query)])
        target = images_to_tensor(torch.from_numpy(bank.images[scenes, query]))
        sse = ((predicted - target) ** 2).flatten(1).sum(dim=1)
        all_sse.append(sse)
        if k in (3, 10):
            out[f"dev_sse_k{k}"] = float(sse.mean())
            out[f"dev_latent_var_k{k}"] = float(belief.var.mean())
    out["dev_sse"] = float(torch.cat(all_sse).mean())
    model.train()
    return out


def _optimizer_tensors(opt: torch.optim.Adam) -> dict[str, torch.Tensor]:
    tensors: dict[str, torch.Tensor] = {}
    for i, state in opt.state_dict()["state"].items():
        for key, value in state.items():
            tensors[f"optim.{i}.{key}"] = torch.as_tensor(value)
    return tensors


def _load_optimizer(opt: torch.optim.Adam, tensors: dict[str, torch.Tensor]) -> None:
    sd = opt.state_dict()
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        if name.startswith("optim."):
            _, i, key = name.split(".", 2)
            state.setdefault(int(i), {})[key] = value
    sd["state"] = state
    opt.load_state_dict(sd)


def _config_to_json(cfg: TrainConfig) -> dict[str, Any]:
    data = dataclasses.asdict(cfg)
    return json.loads(json.dumps(data, default=str))


def _config_from_json(data: dict[str, Any]) -> TrainConfig:
    data = dict(data)
    data["model"] = ModelConfig.from_dict(data["model"])
    for key in ("train_bank", "dev_bank", "runs_dir"):
        data[key] = Path(data[key])
    for key in ("resume", "export", "init_from"):
        data[key] = Path(data[key]) if data.get(key) else None
    return TrainConfig(**data)


def _load_or_render(path: Path, split: str) -> ViewBank:
    if not path.exists():
        from envs.config import SearchConfig
        from envs.view_bank import render_bank

        print(f"view bank {path} missing: rendering the {split} split", file=sys.stderr)
        return render_bank(list(SPLITS[split]), SearchConfig(), path)
    return ViewBank.load(path)


def train(cfg: TrainConfig, run_dir: Path, progress: bool = True) -> dict[str, Any]:
    """Run (or resume) training in ``run_dir``; returns the final metrics."""
    torch.set_num_threads(cfg.threads)
    if cfg.train_split not in TRAINING_SPLITS:
        raise ValueError(f"train_split must be one of {TRAINING_SPLITS}, got {cfg.train_split!r}")
    train_bank = _load_or_render(cfg.train_bank, cfg.train_split)
    dev_bank = _load_or_render(cfg.dev_bank, "dev")
    if train_bank.config != dev_bank.config:
        raise ValueError("train and dev view banks were rendered with different configurations")
    held_out = set(SPLITS["validation"]) | set(SPLITS["dev"])
    leaked = [s for s in train_bank.seeds.tolist() if s in held_out]
    if leaked:
        raise ValueError(
            f"train bank holds dev/validation scene seeds {leaked[:5]}: refusing to train on them"
        )
    training = set().union(*(SPLITS[name] for name in TRAINING_SPLITS)) | set(SPLITS["validation"])
    bad = [s for s in dev_bank.seeds.tolist() if s in training]
    if bad:
        raise ValueError(
            f"dev bank holds train/validation scene seeds {bad[:5]}: refusing to validate on them"
        )
    if train_bank.config.image_size != cfg.model.image_size:
        raise ValueError(
            f"model image_size {cfg.model.image_size} != view bank image_size {train_bank.config.image_size}"
        )
    check_map_fits_task(cfg.model, train_bank.config)
    if cfg.model.architecture == "spatial" and not cfg.normalise_viewpoints:
        raise ValueError("a spatial model finds a view's cells from normalised viewpoints")
    if cfg.normalise_viewpoints:
        task = train_bank.config
        half_width_m = task.height_m * float(np.tan(task.fov_rad / 2))
        norm = viewpoint_normalisation(train_bank.poses, half_width_m)
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **norm))
    torch.manual_seed(cfg.seed)
    model = GenerativeModel(cfg.model)
    if cfg.init_from is not None:
        from aif.checkpoint import load_model

        start, _ = load_model(cfg.init_from, expect=train_bank.config)
        if start.config != cfg.model:
            raise ValueError(
                f"--init-from {cfg.init_from} has another architecture than this run's model config"
            )
        model.load_state_dict(start.state_dict())
    opt = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
    rng = np.random.default_rng(cfg.seed)
    noise = torch.Generator().manual_seed(cfg.seed + 1)
    geco = GecoState(cfg.lagrange_init)
    start_iter, elapsed, time_to_tol = 0, 0.0, None
    ckpt = run_dir / "checkpoint"
    if ckpt.with_suffix(".json").exists():
        state = json.loads(ckpt.with_suffix(".json").read_text())
        tensors = load_tensors(ckpt.with_suffix(".safetensors"))
        model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
        _load_optimizer(opt, tensors)
        noise.set_state(tensors["rng.noise"])
        rng.bit_generator.state = state["numpy_rng"]
        geco = GecoState(state["lagrange"], state["constraint_ma"])
        start_iter, elapsed, time_to_tol = (
            state["iteration"],
            state["elapsed_s"],
            state["time_to_tolerance_s"],
        )
        print(f"resuming {run_dir} from iteration {start_iter}", file=sys.stderr)
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(run_dir / "tensorboard"), purge_step=start_iter)
    log_path = run_dir / "train_log.csv"
    fields = [
        "iteration",
        "elapsed_s",
        "loss",
        "kl",
        "sse",
        "lagrange",
        "constraint_ma",
        "dev_sse",
        "dev_sse_k3",
        "dev_sse_k10",
        "dev_latent_var_k3",
        "dev_latent_var_k10",
    ]
    if start_iter == 0 or not log_path.exists():
        with open(log_path, "w", newline="") as fh:
            csv.writer(fh).writerow(fields)
    else:  # drop log rows written after the checkpoint we resume from
        rows = list(csv.DictReader(open(log_path)))
        kept = [r for r in rows if int(r["iteration"]) <= start_iter]
        with open(log_path, "w", newline="") as fh:
            w = csv.DictWriter(fh, fields)
            w.writeheader()
            w.writerows(kept)
    poses = torch.from_numpy(train_bank.poses)
    tol = tolerance_sse(cfg)
    dev: dict[str, float] = {}
    bar = tqdm(
        range(start_iter, cfg.iterations),
        initial=start_iter,
        total=cfg.iterations,
        disable=not progress,
        desc="gqn",
    )
    t0 = time.perf_counter() - elapsed
    model.train()
    for it in bar:
        scenes, context, query = sample_batch(
            train_bank, rng, cfg.batch_scenes, cfg.min_context, cfg.max_context
        )
        warm = it < cfg.warmup_iterations
        if warm and rng.random() < 1.0 - it / cfg.warmup_iterations:
            context, query = context[:, :1], context[:, 0]  # reconstruct the one view seen
        kl, sse = batch_loss(
            model,
            train_bank,
            poses,
            scenes,
            context,
            query,
            noise,
            sample=not warm,
            objective="prior" if warm else cfg.objective,
        )
        constraint = sse.mean() - tol
        loss = kl.mean() + geco.lagrange * constraint
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
        opt.step()
        if not warm:  # the multiplier only tracks the paper's objective
            geco = geco_update(
                geco,
                constraint.item(),
                tol,
                cfg.geco_step,
                cfg.lagrange_min,
                cfg.lagrange_max,
                cfg.geco_ma_decay,
            )
        step = it + 1
        if step % 50 == 0:
            bar.set_postfix(
                sse=f"{float(sse.mean()):.1f}",
                kl=f"{float(kl.mean()):.1f}",
                lam=f"{geco.lagrange:.2f}",
            )
            writer.add_scalar("train/sse", float(sse.mean()), step)
            writer.add_scalar("train/kl", float(kl.mean()), step)
            writer.add_scalar("train/lagrange", geco.lagrange, step)
        if step % cfg.eval_every == 0 or step == cfg.iterations:
            dev = evaluate_dev(model, dev_bank)
            elapsed = time.perf_counter() - t0
            if time_to_tol is None and dev["dev_sse"] <= tol:
                time_to_tol = elapsed
            for k, v in dev.items():
                writer.add_scalar(f"dev/{k}", v, step)
            row = dict(
                iteration=step,
                elapsed_s=round(elapsed, 2),
                loss=float(loss),
                kl=float(kl.mean()),
                sse=float(sse.mean()),
                lagrange=geco.lagrange,
                constraint_ma=geco.constraint_ma,
                **dev,
            )
            with open(log_path, "a", newline="") as fh:
                csv.DictWriter(fh, fields).writerow(row)
            tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
            tensors.update(_optimizer_tensors(opt))
            tensors["rng.noise"] = noise.get_state()
            save_tensors(ckpt.with_suffix(".safetensors"), tensors)
            atomic_write_json(
                ckpt.with_suffix(".json"),
                dict(
                    iteration=step,
                    elapsed_s=elapsed,
                    lagrange=geco.lagrange,
                    constraint_ma=geco.constraint_ma,
                    numpy_rng=rng.bit_generator.state,
                    time_to_tolerance_s=time_to_tol,
                ),
            )
    writer.close()
    if not dev:  # resumed at (or past) the end: still report the held-out error
        dev = evaluate_dev(model, dev_bank)
    elapsed = time.perf_counter() - t0
    metrics = dict(
        iterations=cfg.iterations,
        train_time_s=round(elapsed, 1),
        iterations_per_s=round(cfg.iterations / max(elapsed, 1e-9), 2),
        tolerance_sse=tol,
        time_to_tolerance_s=time_to_tol,
        final_lagrange=geco.lagrange,
        **dev,
    )
    save_model(
        run_dir / "model",
        model,
        train_bank.config,
        dict(train_config=_config_to_json(cfg), metrics=metrics),
    )
    atomic_write_json(run_dir / "metrics.json", metrics)
    if cfg.export is not None:
        save_model(
            cfg.export,
            model,
            train_bank.config,
            dict(train_config=_config_to_json(cfg), metrics=metrics),
        )
        stem = Path(cfg.export)
        for name in ("train_log.csv", "command.txt"):
            if (run_dir / name).exists():
                atomic_write_text(
                    stem.with_name(f"{stem.name}_{name}"), (run_dir / name).read_text()
                )
    return metrics


def main(argv: list[str] | None = None) -> None:
    cli = tyro.cli(TrainConfig, args=argv)
    if cli.resume is not None:
        run_dir = cli.resume
        if not (run_dir / "config.json").exists():
            raise FileNotFoundError(f"{run_dir} is not a run folder (no config.json)")
        saved = _config_from_json(json.loads((run_dir / "config.json").read_text()))
        cfg = dataclasses.replace(
            saved, resume=run_dir, export=cli.export, iterations=cli.stop_at or saved.iterations
        )
        command = shlex.join([sys.executable, "-m", "aif.train", *(argv or sys.argv[1:])])
        with open(run_dir / "command.txt", "a") as fh:  # provenance of every resumption
            fh.write(f"# resumed at iteration budget {cfg.iterations}:\n{command}\n")
    else:
        cfg = cli
        name = f"{ENV_ID}__{cfg.model.architecture}__{cfg.seed}__{int(time.time())}"
        run_dir = cfg.runs_dir / name
        run_dir.mkdir(parents=True, exist_ok=False)
        atomic_write_json(run_dir / "config.json", _config_to_json(cfg))
        command = shlex.join(
            [sys.executable, "-m", "aif.train", *(argv if argv is not None else sys.argv[1:])]
        )
        atomic_write_text(run_dir / "command.txt", command + "\n")
    metrics = train(cfg, run_dir)
    print(json.dumps(metrics, indent=2))
    print(f"run folder: {run_dir}", file=sys.stderr)


if __name__ == "__main__":
    main()
