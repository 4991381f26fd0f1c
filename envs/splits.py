"""Fixed, disjoint scene splits by seed, and parsing of seed lists.

- ``train``: seeds 0..249, the paper's 250 training scenes (PPO trains here).
- ``train-large``: seeds 0..2999, a superset of ``train`` for the generative model:
  on 250 scenes it overfits (measured: train SSE 30 against held-out dev SSE 73 at
  30k iterations), so the default model trains on 12x more scenes.
- ``dev``: seeds 10_000..10_039, for model selection and training-time evaluation.
- ``select``: seeds 40_000..40_299, the selection split: 300 scenes on which a trained
  model's checkpoints are scored by the task's own measure (``aif``'s expected regret,
  ``analysis.selection``) and stuck runs are found. Never trained on; tables never
  score it.
- ``validation``: seeds 20_000..20_029, the 30 held-out scenes of the final table,
  used for nothing else. Each has a fixed target colour drawn from ``VALIDATION_TARGET_SEED``.
- ``test``: seeds 30_000..30_299, the 300 scenes of the multi-seed tables
  (``analysis.sweep``): ten times the validation split, so that an across-seed interval is
  not swamped by scene noise. Each has a fixed target colour (``target_for``: drawn from
  its own seed). Model selection never looks at it.
"""

from __future__ import annotations

import warnings
from collections.abc import Hashable, Sequence
from typing import TypeVar

import numpy as np

from envs.config import COLOURS
from envs.errors import UserError

SPLITS: dict[str, range] = {
    "train": range(0, 250),
    "train-large": range(0, 3_000),
    "dev": range(10_000, 10_040),
    "validation": range(20_000, 20_030),
    "test": range(30_000, 30_300),
    "select": range(40_000, 40_300),
}
SPLIT_USES: dict[str, str] = {
    "train": "the paper's 250 training scenes (PPO, the paper-configuration model `gqn_paper`)",
    "train-large": "a superset of `train` for the map model (on 250 scenes it overfits)",
    "dev": "training-time evaluation and tuning",
    "validation": "the held-out scenes of the README's main command and the golden files",
    "test": "the held-out scenes of every table (`analysis.sweep`)",
    "select": "choosing `aif`'s checkpoint and finding stuck runs (`analysis.selection`)",
}
"""What each split is for (docs/task.md's table is generated from this and ``SPLITS``)."""
TRAINING_SPLITS = ("train", "train-large")
"""Splits whose scenes some shipped model has trained on: never evaluated on."""
HELD_OUT_SPLITS = ("validation", "test")
"""Splits that score the tables: never trained on, never used to choose a model (by scene
seed, whatever a bank file is called)."""
UNSEEDED_RESET_SPLIT = "train-large"
"""Scenes an unseeded ``reset()`` of the live task draws from: training scenes only, so a
standard RL pipeline (``make_vec_env``, rl-zoo) trains on many scenes and never on an
evaluation one."""
SELECTION_SPLITS = ("dev", "select")
"""Splits that choose models and hyperparameters: never trained on, never scoring a table."""
VALIDATION_TARGET_SEED = 7_031
"""Seed of the generator that draws each validation scene's target colour."""


def split_of(seed: int) -> str | None:
    """Name of the split a scene seed belongs to, or None."""
    for name, seeds in SPLITS.items():
        if seed in seeds:
            return name
    return None


def target_for(seed: int) -> int:
    """The fixed target colour index of a scene.

    Validation scenes use the split's fixed draw; any other scene draws its
    target from its own seed, so the same scene always asks for the same cube.
    """
    val = SPLITS["validation"]
    if seed in val:
        targets = np.random.default_rng(VALIDATION_TARGET_SEED).integers(0, len(COLOURS), len(val))
        return int(targets[seed - val.start])
    return int(np.random.default_rng([int(seed), 1]).integers(0, len(COLOURS)))


H = TypeVar("H", bound=Hashable)


def unique_in_order(values: Sequence[H], what: str, choices: Sequence[H] | None = None) -> list[H]:
    """``values`` without repeats (first occurrence kept), warning if any were dropped;
    an empty list is refused (naming ``choices``, when given).

    A repeated scene or agent would otherwise be run and counted twice (n=3 for 2 scenes),
    and an empty ``--agents`` would run nothing and still exit 0 with an empty table.
    """
    if not values:
        allowed = "" if choices is None else f"; choose from {list(choices)}"
        raise UserError(f"{what} names none{allowed}")
    kept = list(dict.fromkeys(values))
    if len(kept) < len(values):
        repeated = [v for v in kept if values.count(v) > 1]
        warnings.warn(f"{what} repeats {repeated[:5]}: each is used once", stacklevel=3)
    return kept


def parse_seeds(spec: str) -> list[int]:
    """Seeds from a split name, a range ``a-b`` (inclusive) or a list ``a,b,c``.

    A seed named twice is kept once, with a warning.
    """
    spec = spec.strip()
    if spec in SPLITS:
        return list(SPLITS[spec])
    seeds: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise UserError(
                f"bad scene seed spec {part!r}: use a split name {list(SPLITS)}, 'a-b' or 'a,b,c'"
            ) from None
    if not seeds:
        raise UserError(f"scene seed spec {spec!r} names no seeds")
    if any(s < 0 for s in seeds):
        raise UserError("scene seeds must be non-negative")
    return unique_in_order(seeds, f"scene seed spec {spec!r}")


def refuse_splits(seeds: Sequence[int], forbidden: Sequence[str], purpose: str) -> None:
    """Raise if any seed belongs to one of the ``forbidden`` splits."""
    for name in forbidden:
        refuse_split(list(seeds), name, purpose)


def refuse_split(seeds: list[int], forbidden: str, purpose: str) -> None:
    """Raise if any seed belongs to the ``forbidden`` split (e.g. train seeds for evaluation)."""
    bad = [s for s in seeds if s in SPLITS[forbidden]]
    if bad:
        raise UserError(
            f"{len(bad)} scene seed(s) belong to the {forbidden!r} split and cannot be used "
            f"for {purpose} (first: {bad[:5]}); {forbidden} seeds are {SPLITS[forbidden]}"
        )
