"""Training data of the generative model: view banks, their checks, batches and losses.

The train bank must hold no held-out (validation, test) or dev scene, and the dev bank no
training or held-out scene, checked by scene seed whatever the files are called; both
must be rendered with one task configuration, at the model's resolution. A missing bank
is rendered only where its path is a level's bank of that split, with that level's
configuration.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from aif.belief import kl_to_standard_normal
from aif.belief import sample as sample_belief
from aif.model import GenerativeModel, ModelConfig, encode_context, images_to_tensor
from envs.errors import UserError
from envs.splits import HELD_OUT_SPLITS, SELECTION_SPLITS, SPLITS, TRAINING_SPLITS, refuse_splits
from envs.view_bank import ViewBank


class Banks(NamedTuple):
    train: ViewBank
    dev: ViewBank


def bank_level(path: Path, split: str) -> str | None:
    """The level whose default bank of ``split`` is ``path`` (``envs.levels.bank_path``; a
    bank's ``-`` and ``_`` spellings are one name: the paper level's ``train-large`` bank is
    ``train_large.npz``, ``Level.bank_files``), or None."""
    from envs.levels import LEVELS, bank_path

    here = Path(path).resolve()
    for level in LEVELS:
        default = bank_path(level, split)
        names = {default} | {
            default.with_name(default.name.replace(a, b)) for a, b in (("-", "_"), ("_", "-"))
        }
        if here in {n.resolve() for n in names}:
            return level
    return None


def load_or_render(path: Path, split: str) -> ViewBank:
    """The view bank at ``path``; if it is missing, rendered from ``split`` with the
    configuration of the level whose bank it is (``bank_level``), or refused where the
    path names no level (the paper level's configuration used to be taken for any)."""
    if not path.exists():
        from envs.levels import get_level
        from envs.view_bank import render_bank

        level = bank_level(path, split)
        if level is None:
            raise UserError(
                f"view bank {path} is missing and is no level's {split} bank: render it with "
                f"python -m envs.view_bank --level LEVEL --split {split} --out {path}"
            )
        print(f"view bank {path} missing: rendering {level}'s {split} split", file=sys.stderr)
        return render_bank(list(SPLITS[split]), get_level(level).config, path)
    return ViewBank.load(path)


TRAIN_BANK_REFUSES = (*HELD_OUT_SPLITS, *SELECTION_SPLITS)
DEV_BANK_REFUSES = (*TRAINING_SPLITS, *HELD_OUT_SPLITS)


def check_bank_splits(train_seeds: list[int], dev_seeds: list[int]) -> None:
    """Refuse held-out or dev scenes among the train bank's, and training or held-out
    scenes among the dev bank's (by scene seed)."""
    refuse_splits(train_seeds, TRAIN_BANK_REFUSES, "training (train bank)")
    refuse_splits(dev_seeds, DEV_BANK_REFUSES, "model selection (dev bank)")


def check_bank_files(train_bank: Path, dev_bank: Path) -> None:
    """``check_bank_splits`` on the banks that exist, before a run folder is made (a
    refused run leaves nothing behind); ``load_banks`` checks them again, verified."""
    seeds = [ViewBank.read_seeds(p) if p.exists() else [] for p in (train_bank, dev_bank)]
    check_bank_splits(*seeds)


def check_banks(banks: Banks, model: ModelConfig) -> None:
    """Refuse held-out scenes in the train bank, training scenes in the dev bank, and
    banks rendered differently from each other or at another resolution than ``model``."""
    train, dev = banks
    if train.config != dev.config:
        raise UserError("train and dev view banks were rendered with different configurations")
    check_bank_splits(train.seeds.tolist(), dev.seeds.tolist())
    if train.config.image_size != model.image_size:
        raise UserError(
            f"model image_size {model.image_size} != view bank image_size {train.config.image_size}"
        )


def load_banks(train_bank: Path, train_split: str, dev_bank: Path, model: ModelConfig) -> Banks:
    """Load (or render) and check the train and dev banks."""
    if train_split not in TRAINING_SPLITS:
        raise UserError(f"train_split must be one of {TRAINING_SPLITS}, got {train_split!r}")
    banks = Banks(load_or_render(train_bank, train_split), load_or_render(dev_bank, "dev"))
    check_banks(banks, model)
    return banks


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
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-scene (``KL[Q(s|C) || N(0, I)]``, summed squared error of the query view).

    The query is decoded from a sample of ``Q(s|C)`` (the paper's objective), or from
    its mean with ``sample=False`` (the warm-up). The noise is drawn either way, so a
    run's noise stream does not depend on which batches were warm-up ones.
    """
    target_u8 = torch.from_numpy(bank.images[scenes, query])
    images = torch.from_numpy(bank.images[scenes[:, None], context])
    belief = encode_context(model, images, poses[torch.from_numpy(context)])
    kl = kl_to_standard_normal(belief)
    drawn = sample_belief(belief, 1, generator)[0]
    latent = drawn if sample else belief.mu
    predicted = model.decoder(latent, poses[torch.from_numpy(query)])
    sse = ((predicted - images_to_tensor(target_u8)) ** 2).flatten(1).sum(dim=1)
    return kl, sse


@torch.no_grad()
def dev_error(model: GenerativeModel, bank: ViewBank, seed: int = 1234) -> dict[str, float]:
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
