"""How large a map model's training gradients are at its shipped weights: what a gradient
clip (``aif.train --max-grad-norm``) has to sit above to bind only on a divergence.

    .venv/bin/python benchmarks/grad_norms.py --level zoom
    .venv/bin/python benchmarks/grad_norms.py --level zoom --seeds 0 2 --batches 100

For each shipped training seed of ``aif``'s map model on the level, it draws training
batches the way ``aif.train`` does (its recipe's batch size and context counts, from the
recipe's train bank, the query decoded from a belief sample) and computes the global norm
of the gradient of the GECO loss ``KL + lambda * (SSE - tolerance)``, with lambda the
model's final multiplier (``metrics.final_lagrange``). Prints the median, 90th percentile
and largest norm per seed. Same ``--seed``, same batches and numbers.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from aif.checkpoint import load_model
from aif.train import gradient_norm
from aif.train_config import spatial_preset
from aif.train_data import batch_loss, sample_batch
from analysis.agents import AGENTS
from envs.levels import LEVELS
from envs.threads import configure_threads
from envs.view_bank import ViewBank


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--level", default="zoom", choices=list(LEVELS))
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="training seeds")
    parser.add_argument("--batches", type=int, default=60, help="batches per seed (>= 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the batches drawn")
    args = parser.parse_args()
    if args.batches < 1:
        parser.error(f"--batches must be at least 1, got {args.batches}")
    spec = AGENTS["aif"]
    shipped = spec.training_seeds(args.level)
    seeds = shipped if args.seeds is None else args.seeds
    missing = sorted(set(seeds) - set(shipped))
    if missing:
        parser.error(f"aif has no training seed {missing} on {args.level!r} (shipped: {shipped})")
    configure_threads()  # one torch thread per free core
    cfg = spatial_preset(args.level)
    bank = ViewBank.load(cfg.train_bank)
    poses = torch.from_numpy(bank.poses)
    print(
        f"{args.level}: {args.batches} batches of {cfg.batch_scenes} scenes from {cfg.train_bank}"
    )
    print("seed  lambda  median      p90      max   (global gradient norm)")
    for seed in seeds:
        stem = spec.checkpoint_for(args.level, seed)
        model, meta = load_model(stem)
        lagrange = float(meta["metrics"]["final_lagrange"])
        tolerance = float(meta["metrics"]["tolerance_sse"])
        model.train()
        rng = np.random.default_rng(args.seed)
        noise = torch.Generator().manual_seed(args.seed)
        norms = []
        start = time.perf_counter()
        for _ in range(args.batches):
            scenes, context, query = sample_batch(
                bank, rng, cfg.batch_scenes, cfg.min_context, cfg.max_context
            )
            kl, sse = batch_loss(model, bank, poses, scenes, context, query, noise)
            model.zero_grad(set_to_none=True)
            (kl.mean() + lagrange * (sse.mean() - tolerance)).backward()
            norms.append(gradient_norm(model).item())
        median, p90, largest = np.percentile(norms, [50, 90, 100])
        print(
            f"{seed:>4}  {lagrange:>6.1f}  {median:>8.3g}  {p90:>7.3g}  {largest:>7.3g}"
            f"   ({time.perf_counter() - start:.0f} s)"
        )


if __name__ == "__main__":
    main()
