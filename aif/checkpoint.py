"""Checkpoints that load without executing code: safetensors weights + JSON config.

A model file ``NAME.safetensors`` sits beside ``NAME.json`` (the architecture, the
task configuration it was trained for, training config and metrics). Loading one
made for another configuration, or a damaged file, fails with a clear message.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from aif.model import GenerativeModel, ModelConfig
from envs.config import SearchConfig
from envs.io import atomic_write, atomic_write_json

CHECKPOINT_FORMAT = 1
DEFAULT_MODEL = Path(__file__).resolve().parent / "checkpoints" / "gqn_default"
"""The shipped GQN-like model (the paper's architecture), used by the paper's agents."""
SPATIAL_MODEL = Path(__file__).resolve().parent / "checkpoints" / "spatial_default"
"""The shipped spatial-map model (``ModelConfig(architecture='spatial')``), used by ``aif``."""


class CheckpointError(ValueError):
    """A checkpoint that is missing, damaged or made for another configuration."""


def save_tensors(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    contiguous = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    atomic_write(path, lambda p: save_file(contiguous, str(p)))


def load_tensors(path: Path) -> dict[str, torch.Tensor]:
    if not path.exists():
        raise CheckpointError(f"no checkpoint weights at {path}")
    try:
        return load_file(str(path))
    except Exception as exc:
        raise CheckpointError(
            f"checkpoint {path} is damaged or not a safetensors file: {exc}"
        ) from exc


def save_model(
    stem: str | Path,
    model: GenerativeModel,
    search_config: SearchConfig,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``stem.safetensors`` and ``stem.json`` atomically."""
    stem = Path(stem)
    save_tensors(stem.with_suffix(".safetensors"), model.state_dict())
    meta = dict(
        format=CHECKPOINT_FORMAT,
        model_config=model.config.to_dict(),
        search_config=search_config.to_dict(),
        search_fingerprint=search_config.fingerprint(),
        **(extra or {}),
    )
    atomic_write_json(stem.with_suffix(".json"), meta)
    return stem


def load_model(
    stem: str | Path = DEFAULT_MODEL, expect: SearchConfig | None = None
) -> tuple[GenerativeModel, dict[str, Any]]:
    """Load a model; refuse a damaged file or one trained for another task configuration."""
    stem = Path(stem)
    if stem.suffix in (".json", ".safetensors"):
        stem = stem.with_suffix("")
    meta_path = stem.with_suffix(".json")
    if not meta_path.exists():
        raise CheckpointError(
            f"no model config at {meta_path}; train one with `python -m aif.train` "
            "or use the shipped aif/checkpoints/gqn_default"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"model config {meta_path} is damaged: {exc}") from exc
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{meta_path} has checkpoint format {meta.get('format')}, expected {CHECKPOINT_FORMAT}"
        )
    trained_for = SearchConfig.from_dict(meta["search_config"])
    if expect is not None and trained_for != expect:
        raise CheckpointError(
            f"model {stem} was trained for another task configuration: "
            + "; ".join(expect.differences(trained_for))
        )
    model = GenerativeModel(ModelConfig.from_dict(meta["model_config"]))
    tensors = load_tensors(stem.with_suffix(".safetensors"))
    own = model.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    wrong = [k for k in own if k in tensors and tensors[k].shape != own[k].shape]
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"weights in {stem}.safetensors do not match its architecture: missing {missing[:3]}, "
            f"unexpected {unexpected[:3]}, wrong shape {wrong[:3]}"
        )
    model.load_state_dict(tensors)
    model.eval()
    return model, meta
