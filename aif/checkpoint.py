"""Checkpoints that load without executing code: safetensors weights + JSON config.

A model file ``NAME.safetensors`` sits beside ``NAME.json`` (the architecture, the
task configuration it was trained for, training config and metrics). The JSON also
records two SHA-256 checksums, verified on every load:

* ``weights_sha256``: of the ``.safetensors`` file's bytes, so damaged or swapped
  weights are refused instead of loading silently;
* ``config_sha256``: of ``model_config`` and ``search_config`` in canonical JSON
  (sorted keys), so an edited number (``viewpoint_scale``, ``min_var``) is refused.

Loading one made for another configuration, a damaged file, one without checksums, or
one whose weights hold NaN or infinite values fails with a clear message (and such
weights are never saved). A checkpoint saved before checksums were recorded is
sealed once, by whoever trusts its files, with::

    python -m aif.checkpoint --seal aif/checkpoints/NAME

which adds the checksums to ``NAME.json`` and leaves the weights byte-identical.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from aif.model import GenerativeModel, ModelConfig
from envs.config import SearchConfig
from envs.errors import UserError
from envs.io import atomic_write, atomic_write_json, refuse_non_finite, sha256_bytes
from envs.runs import check_format, json_sha256, parse_args, run_cli

CHECKPOINT_FORMAT = 1
CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"
DEFAULT_MODEL = CHECKPOINTS / "spatial_default"
"""The shipped spatial-map model (``ModelConfig(architecture='spatial')``), used by the
default agent ``aif``."""
GQN_MODEL = CHECKPOINTS / "gqn_default"
"""The shipped GQN-like model (the paper's architecture), used by the paper's agents."""
SEAL_COMMAND = "python -m aif.checkpoint --seal"


class CheckpointError(UserError):
    """A checkpoint that is missing, damaged or made for another configuration."""


def config_checksum(meta: dict[str, Any]) -> str:
    """SHA-256 of a checkpoint's ``model_config`` and ``search_config`` (canonical JSON)."""
    return json_sha256(
        {"model_config": meta["model_config"], "search_config": meta["search_config"]}, 64
    )


def tensors_to_bytes(
    tensors: dict[str, torch.Tensor], metadata: dict[str, str] | None = None
) -> bytes:
    """A safetensors file's bytes (CPU, contiguous copies of ``tensors``)."""
    contiguous = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    return save_safetensors(contiguous, metadata)


def tensors_from_bytes(data: bytes, path: Path) -> dict[str, torch.Tensor]:
    try:
        return load_safetensors(data)
    except Exception as exc:
        raise CheckpointError(
            f"checkpoint {path} is damaged or not a safetensors file: {exc}"
        ) from exc


def write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (a crash leaves the old file whole)."""

    def write(tmp: Path) -> None:
        tmp.write_bytes(data)

    atomic_write(path, write)


def _stem(stem: str | Path) -> Path:
    stem = Path(stem)
    return stem.with_suffix("") if stem.suffix in (".json", ".safetensors") else stem


def save_model(
    stem: str | Path,
    model: GenerativeModel,
    search_config: SearchConfig,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``stem.safetensors`` and then ``stem.json`` (with both checksums), atomically.

    A kill between the two leaves a JSON whose weights checksum does not match: the
    pair is refused on load rather than read as mismatched halves.
    """
    stem = _stem(stem)
    refuse_non_finite(
        model.state_dict(),
        f"the model to be saved as {stem}",
        "refusing to write it (training diverged: lower the learning rate)",
        CheckpointError,
    )
    weights = tensors_to_bytes(model.state_dict())
    write_bytes(stem.with_suffix(".safetensors"), weights)
    meta: dict[str, Any] = json.loads(
        json.dumps(
            dict(
                format=CHECKPOINT_FORMAT,
                model_config=model.config.to_dict(),
                search_config=search_config.to_dict(),
                search_fingerprint=search_config.fingerprint(),
                **(extra or {}),
            )
        )
    )
    meta["checksums"] = dict(
        weights_sha256=sha256_bytes(weights), config_sha256=config_checksum(meta)
    )
    atomic_write_json(stem.with_suffix(".json"), meta)
    return stem


def _read_meta(stem: Path) -> dict[str, Any]:
    meta_path = stem.with_suffix(".json")
    if not meta_path.exists():
        raise CheckpointError(
            f"no model config at {meta_path}; train one with `python -m aif.train` "
            "or use a shipped one in aif/checkpoints"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"model config {meta_path} is damaged: {exc}") from exc
    found = meta.get("format") if isinstance(meta, dict) else None
    check_format(found, CHECKPOINT_FORMAT, str(meta_path), "retrain it", CheckpointError)
    return meta


def _read_weights(stem: Path) -> bytes:
    path = stem.with_suffix(".safetensors")
    if not path.exists():
        raise CheckpointError(f"no checkpoint weights at {path}")
    return path.read_bytes()


def _verify_checksums(stem: Path, meta: dict[str, Any], weights: bytes) -> None:
    sums = meta.get("checksums")
    if not isinstance(sums, dict) or not {"weights_sha256", "config_sha256"} <= set(sums):
        raise CheckpointError(
            f"{stem}.json records no checksums (saved before they were recorded): if you "
            f"trust its files, add them once with `{SEAL_COMMAND} {stem}`"
        )
    if sums["config_sha256"] != config_checksum(meta):
        raise CheckpointError(
            f"the model/search config in {stem}.json does not match its config_sha256 "
            "checksum: the JSON was edited or damaged"
        )
    if sums["weights_sha256"] != sha256_bytes(weights):
        raise CheckpointError(
            f"the weights {stem}.safetensors do not match the weights_sha256 checksum in "
            f"{stem}.json: the file is damaged or was replaced"
        )


def _build(stem: Path, meta: dict[str, Any], weights: bytes) -> GenerativeModel:
    model = GenerativeModel(ModelConfig.from_dict(meta["model_config"]))
    tensors = tensors_from_bytes(weights, stem.with_suffix(".safetensors"))
    own = model.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    wrong = [k for k in own if k in tensors and tensors[k].shape != own[k].shape]
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"weights in {stem}.safetensors do not match its architecture: missing {missing[:3]}, "
            f"unexpected {unexpected[:3]}, wrong shape {wrong[:3]}"
        )
    # checksums only prove the file is the one saved; a NaN model would still run
    remedy = "the model is unusable (its training diverged): retrain it"
    refuse_non_finite(tensors, f"{stem}.safetensors", remedy, CheckpointError)
    model.load_state_dict(tensors)
    return model.eval()


def load_model(
    stem: str | Path = DEFAULT_MODEL, expect: SearchConfig | None = None
) -> tuple[GenerativeModel, dict[str, Any]]:
    """Load a model; refuse a damaged file, one without checksums, or one trained for
    another task configuration."""
    stem = _stem(stem)
    meta = _read_meta(stem)
    weights = _read_weights(stem)
    _verify_checksums(stem, meta, weights)
    trained_for = SearchConfig.from_dict(meta["search_config"])
    if expect is not None:
        remedy = "train one for it with `python -m aif.train`"
        expect.require_same(trained_for, f"model {stem}", remedy, CheckpointError)
    return _build(stem, meta, weights), meta


def seal(stem: str | Path) -> bool:
    """Add the checksums to a checkpoint saved without them; the weights are not touched.

    Returns False when it is already sealed. A checkpoint whose recorded checksums do
    not match is refused (sealing it again would hide the damage).
    """
    stem = _stem(stem)
    meta = _read_meta(stem)
    weights = _read_weights(stem)
    if "checksums" in meta:
        _verify_checksums(stem, meta, weights)
        return False
    SearchConfig.from_dict(meta["search_config"])
    _build(stem, meta, weights)  # refuse weights that do not fit the recorded architecture
    meta["checksums"] = dict(
        weights_sha256=sha256_bytes(weights), config_sha256=config_checksum(meta)
    )
    atomic_write_json(stem.with_suffix(".json"), meta)
    return True


@dataclass
class SealArgs:
    """Add checksums to checkpoints saved without them."""

    seal: list[Path]
    """Checkpoint stems."""


def main(argv: list[str]) -> None:
    args = parse_args(SealArgs, argv, "aif.checkpoint")
    if not args.seal:
        raise UserError("--seal needs the checkpoint stems to seal")
    for stem in args.seal:
        print(f"{stem}: {'sealed' if seal(stem) else 'already sealed, checksums match'}")


if __name__ == "__main__":
    run_cli(main)
