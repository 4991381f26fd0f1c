"""Benchmark: generative-model training speed, and time-to-tolerance of a training run.

    python benchmarks/model_speed.py [--iterations 40] [--threads 2] [--run runs/<gqn run>]

Prints seconds per training iteration (10 scenes x 10 context views + one query
each, forward and backward, Adam step) for the default architecture and for a
reference measured in the same process: the same architecture with the issue's
first-draft widths (channels 16-128). With ``--run`` (a folder made by
``python -m aif.train``, or the shipped ``aif/checkpoints/gqn_default``) it also
reads the run's CSV log and prints the first evaluation at which the held-out dev
error met the tolerance, in iterations and wall seconds.
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from aif.model import GenerativeModel, ModelConfig
from aif.train import batch_loss, sample_batch
from envs.view_bank import ViewBank


def seconds_per_iteration(
    model: GenerativeModel, bank: ViewBank, iterations: int, seed: int = 0
) -> float:
    """Mean wall time of one training step at batch 10 scenes x 10 context views."""
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    rng = np.random.default_rng(seed)
    poses = torch.from_numpy(bank.poses)

    def step() -> None:
        scenes, context, query = sample_batch(bank, rng, 10, 10, 10)
        kl, sse = batch_loss(model, bank, poses, scenes, context, query)
        loss = kl.mean() + 20.0 * sse.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(3):  # warm-up
        step()
    t0 = time.perf_counter()
    for _ in range(iterations):
        step()
    return (time.perf_counter() - t0) / iterations


def run_train_config(run: Path) -> dict:
    """The training config of a run folder, or of an exported checkpoint stem."""
    config_path = run / "config.json" if run.is_dir() else run.with_suffix(".json")
    config = json.loads(config_path.read_text())
    return config.get("train_config", config)


def time_to_tolerance(run: Path) -> tuple[int, float, float, float] | None:
    """(iteration, elapsed_s, dev_sse, tolerance) at the first dev evaluation within tolerance."""
    log = run / "train_log.csv" if run.is_dir() else run.with_name(run.name + "_train_log.csv")
    train_config = run_train_config(run)
    size = train_config["model"]["image_size"]
    tolerance = float(train_config["tolerance_per_value"]) * size * size * 3
    with log.open() as f:
        for row in csv.DictReader(f):
            if row.get("dev_sse") and float(row["dev_sse"]) <= tolerance:
                return (
                    int(row["iteration"]),
                    float(row["elapsed_s"]),
                    float(row["dev_sse"]),
                    tolerance,
                )
    return None


def started_from(run: Path) -> str | None:
    """The ``--init-from`` model a run was fine-tuned from, if any."""
    value = run_train_config(run).get("init_from")
    return None if value is None else str(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--bank", type=Path, default=Path("data/banks/dev.npz"))
    parser.add_argument(
        "--run", type=Path, default=None, help="training run to read time-to-tolerance from"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    bank = ViewBank.load(args.bank)
    print(f"{platform.machine()}, {args.threads} torch threads, {args.iterations} timed iterations")
    default = GenerativeModel(ModelConfig())
    reference = GenerativeModel(
        ModelConfig(encoder_channels=(16, 32, 64, 128), decoder_channels=(128, 64, 32, 16))
    )
    t_default = seconds_per_iteration(default, bank, args.iterations)
    t_reference = seconds_per_iteration(reference, bank, args.iterations)
    print(f"default   {t_default:.3f} s/iteration ({1 / t_default:.1f} it/s)")
    print(f"reference {t_reference:.3f} s/iteration (same architecture, channels 16-128)")
    print(f"ratio default / reference: {t_default / t_reference:.2f}")
    if args.run is not None:
        hit = time_to_tolerance(args.run)
        if hit is None:
            print(f"{args.run}: the held-out dev error never met the tolerance")
        else:
            it, elapsed, sse, tol = hit
            print(
                f"{args.run}: dev SSE {sse:.1f} <= tolerance {tol:.1f} first at iteration {it:,}, "
                f"{elapsed:,.0f} s ({elapsed / 60:.1f} min) of training"
            )
            init_from = started_from(args.run)
            if init_from is not None:
                print(
                    f"  (a later stage: it started from {init_from}, whose training time "
                    "comes on top of this)"
                )


if __name__ == "__main__":
    main()
