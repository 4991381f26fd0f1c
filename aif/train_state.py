"""Everything a training run needs to continue exactly where it stopped, saved as one file.

``TrainingState`` holds the model, the Adam optimiser, the GECO multiplier and moving
average, the numpy batch sampler and the torch noise generator, the iteration and the
time spent. ``save`` writes all of it into one ``.safetensors`` file, the scalars and
the numpy generator's state as JSON in the file's metadata, with a SHA-256 of the
tensors; the file is replaced atomically, so a kill mid-save leaves the previous
checkpoint whole, never tensors of one iteration beside the state of another.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from aif.checkpoint import CheckpointError, tensors_from_bytes, tensors_to_bytes, write_bytes
from aif.geco import GecoState
from aif.model import GenerativeModel, ModelConfig
from aif.train_config import TrainConfig
from envs.errors import UserError
from envs.io import refuse_non_finite
from envs.runs import check_format

STATE_FORMAT = 2
"""Format 1 was a ``checkpoint.json`` beside ``checkpoint.safetensors`` (two halves)."""
CHECKPOINT_NAME = "checkpoint.safetensors"
LEGACY_STATE_NAME = "checkpoint.json"


def tensors_sha256(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 of tensors' names, dtypes, shapes and bytes, in name order."""
    digest = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        digest.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _optimizer_tensors(opt: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    tensors: dict[str, torch.Tensor] = {}
    for i, state in opt.state_dict()["state"].items():
        for key, value in state.items():
            tensors[f"optim.{i}.{key}"] = torch.as_tensor(value)
    return tensors


def _load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor]) -> None:
    sd = opt.state_dict()
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        if name.startswith("optim."):
            _, i, key = name.split(".", 2)
            state.setdefault(int(i), {})[key] = value
    sd["state"] = state
    opt.load_state_dict(sd)


@dataclass
class TrainingState:
    """The mutable state of a training run."""

    model: GenerativeModel
    optimizer: torch.optim.Adam
    geco: GecoState
    rng: np.random.Generator
    """Draws batches (scenes, context and query poses, warm-up choices)."""
    noise: torch.Generator
    """Reparameterisation noise."""
    iteration: int = 0
    elapsed_s: float = 0.0
    time_to_tolerance_s: float | None = None

    @classmethod
    def fresh(
        cls, cfg: TrainConfig, model_config: ModelConfig, start: GenerativeModel | None = None
    ) -> TrainingState:
        """Iteration 0: a seeded initialisation (or ``start``'s weights) and fresh optimiser."""
        torch.manual_seed(cfg.seed)
        model = GenerativeModel(model_config)
        if start is not None:
            if start.config != model_config:
                raise UserError(
                    f"--init-from {cfg.init_from} has another architecture than this run's model config"
                )
            model.load_state_dict(start.state_dict())
        return cls(
            model=model,
            optimizer=torch.optim.Adam(model.parameters(), lr=cfg.learning_rate),
            geco=GecoState(cfg.lagrange_init),
            rng=np.random.default_rng(cfg.seed),
            noise=torch.Generator().manual_seed(cfg.seed + 1),
        )

    def save(self, path: Path) -> None:
        """Write the whole state into one safetensors file, atomically; a model with NaN or
        infinite weights is refused (the previous checkpoint is kept, to resume from)."""
        tensors = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        refuse_non_finite(
            tensors,
            f"the training state at iteration {self.iteration}",
            f"refusing to overwrite the checkpoint {path} (training diverged)",
            CheckpointError,
        )
        tensors.update(_optimizer_tensors(self.optimizer))
        tensors["rng.noise"] = self.noise.get_state()
        scalars = dict(
            format=STATE_FORMAT,
            iteration=self.iteration,
            elapsed_s=self.elapsed_s,
            time_to_tolerance_s=self.time_to_tolerance_s,
            lagrange=self.geco.lagrange,
            constraint_ma=self.geco.constraint_ma,
            numpy_rng=self.rng.bit_generator.state,
            tensors_sha256=tensors_sha256(tensors),
        )
        write_bytes(path, tensors_to_bytes(tensors, {"state": json.dumps(scalars)}))

    def restore(self, path: Path) -> None:
        """Overwrite this state with the one saved at ``path`` (refused if damaged)."""
        scalars, tensors = read_checkpoint(path)
        model = {k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")}
        refuse_non_finite(model, f"training checkpoint {path}", "start a new run", CheckpointError)
        try:
            self.model.load_state_dict(model)
            _load_optimizer(self.optimizer, tensors)
            self.noise.set_state(tensors["rng.noise"])
            self.rng.bit_generator.state = scalars["numpy_rng"]
        except (RuntimeError, KeyError, ValueError, TypeError) as exc:
            raise CheckpointError(
                f"training checkpoint {path} does not fit this run's configuration: {exc}"
            ) from exc
        self.geco = GecoState(scalars["lagrange"], scalars["constraint_ma"])
        self.iteration = int(scalars["iteration"])
        self.elapsed_s = float(scalars["elapsed_s"])
        self.time_to_tolerance_s = scalars["time_to_tolerance_s"]


def _scalars(path: Path, data: bytes) -> dict[str, Any]:
    """The training state in the metadata of a safetensors file's header."""
    try:
        size = int.from_bytes(data[:8], "little")
        scalars = json.loads(json.loads(data[8 : 8 + size])["__metadata__"]["state"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"training checkpoint {path} holds no training state") from exc
    what = f"training checkpoint {path}"
    check_format(scalars.get("format"), STATE_FORMAT, what, "start a new run", CheckpointError)
    return scalars


def read_checkpoint(path: Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """(scalars, tensors) of a training checkpoint, verified against its tensors' checksum."""
    if not path.exists():
        raise CheckpointError(f"no training checkpoint at {path}")
    data = path.read_bytes()
    tensors = tensors_from_bytes(data, path)
    scalars = _scalars(path, data)
    if scalars.get("tensors_sha256") != tensors_sha256(tensors):
        raise CheckpointError(
            f"training checkpoint {path} is damaged: its tensors do not match their checksum"
        )
    return scalars, tensors


def saved_iteration(run_dir: Path) -> int:
    """The iteration a run folder's training checkpoint was saved at (0: none yet).

    A folder written by the old two-file format is refused: its tensors and its JSON
    may come from different iterations (a kill between the two writes), which nothing
    can tell afterwards.
    """
    path = run_dir / CHECKPOINT_NAME
    if (run_dir / LEGACY_STATE_NAME).exists():
        raise CheckpointError(
            f"{run_dir} holds a training checkpoint in the old two-file format "
            f"({LEGACY_STATE_NAME} + {CHECKPOINT_NAME}) whose halves cannot be checked against "
            "each other: start a new run (--init-from its model.json if it has one)"
        )
    if not path.exists():
        return 0
    return int(read_checkpoint(path)[0]["iteration"])
