"""Benchmark: a map model's held-out error, split by whether its context saw the query's cells.

    python benchmarks/dev_error_by_coverage.py [--levels paper lookalike large zoom]
    python benchmarks/dev_error_by_coverage.py --levels zoom --model runs/long/zoom_stage2

``aif.train_data.dev_error`` is the number GECO's tolerance (35 summed squared error per
64 x 64 image) is compared with: for each dev scene and each context size 3-10, a random
context and one query pose not in it, the query decoded from the belief mean. A query whose
cells the context never showed holds objects no model can know (they were placed uniformly
at random), so part of that error is the data's, not the model's. This recomputes the same
draws (seed 1234) for each level's shipped map model and splits the queries into those
whose every cell some context view showed ("seen") and the others ("unseen"), with how
many there are and the mean SSE of each; on a level with high poses, its low and its
high queries get a row each too. For scale, the last column is the SSE of a model
that knows nothing: the per-pixel mean of every dev view, against the same queries. One
torch thread.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from aif.checkpoint import load_model
from aif.model import encode_context, images_to_tensor, is_high, model_footprints
from analysis.agents import get_agent
from envs.levels import LEVELS, bank_path, get_level
from envs.view_bank import ViewBank


def split_errors(level: str, stem: Path | None = None, seed: int = 1234) -> dict[str, np.ndarray]:
    """Per dev draw: the SSE, whether the context had seen every cell of the query, whether
    the query is a high view, and the mean dev view's SSE. ``stem``: the map model
    (default: the one ``aif`` ships for ``level``)."""
    config = get_level(level).config
    stem = stem or get_agent("aif").checkpoint_for(level)
    assert stem is not None
    model, _ = load_model(stem, expect=config)
    model.eval()
    bank = ViewBank.load(bank_path(level, "dev"), expect=config)
    poses = torch.from_numpy(bank.poses)
    cells = model_footprints(model.config, poses)  # (N, cells)
    rng = np.random.default_rng(seed)  # the draws of dev_error, in its order
    mean_view = images_to_tensor(torch.from_numpy(bank.images.reshape(-1, *bank.images.shape[2:])))
    mean_view = mean_view.mean(dim=0, keepdim=True)  # (1, 3, H, W)
    high = is_high(poses, model.config).numpy()
    sse_all, seen_all, mean_all, high_all = [], [], [], []
    with torch.no_grad():
        for k in range(3, 11):
            scenes = np.arange(len(bank.seeds))
            perms = np.stack([rng.permutation(bank.images.shape[1]) for _ in scenes])
            context, query = perms[:, :k], perms[:, k]
            images = torch.from_numpy(bank.images[scenes[:, None], context])
            belief = encode_context(model, images, poses[torch.from_numpy(context)])
            predicted = model.decoder(belief.mu, poses[torch.from_numpy(query)])
            target = images_to_tensor(torch.from_numpy(bank.images[scenes, query]))
            sse_all.append(((predicted - target) ** 2).flatten(1).sum(dim=1).numpy())
            mean_all.append(((mean_view - target) ** 2).flatten(1).sum(dim=1).numpy())
            shown = cells[context].any(axis=1)  # (scenes, cells) seen by some context view
            seen_all.append(~(cells[query] & ~shown).any(axis=1))
            high_all.append(high[query])
    return {
        "sse": np.concatenate(sse_all),
        "seen": np.concatenate(seen_all),
        "high": np.concatenate(high_all),
        "mean_view_sse": np.concatenate(mean_all),
    }


def cell(sse: np.ndarray) -> str:
    return f"{sse.mean():.1f} ({len(sse)})" if len(sse) else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--levels", nargs="+", default=list(LEVELS), choices=list(LEVELS))
    parser.add_argument("--model", type=Path, help="a map model's checkpoint stem (one level)")
    args = parser.parse_args()
    if args.model and len(args.levels) != 1:
        parser.error("--model needs exactly one --levels")
    torch.set_num_threads(1)
    print(
        "| level | dev SSE, all queries | queries whose cells the context saw | the others "
        "| the mean dev view |"
    )
    print("|---|---:|---:|---:|---:|")
    for level in args.levels:
        draws = split_errors(level, args.model)
        groups = {level: np.ones_like(draws["seen"])}
        if draws["high"].any():
            groups[f"{level}, low queries"] = ~draws["high"]
            groups[f"{level}, high queries"] = draws["high"]
        for name, group in groups.items():
            sse, seen = draws["sse"][group], draws["seen"][group]
            cells = [cell(sse), cell(sse[seen]), cell(sse[~seen])]
            cells.append(cell(draws["mean_view_sse"][group]))
            print(f"| {name} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
