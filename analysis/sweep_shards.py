"""A sweep's unit of work: one agent and training seed on some scenes (``Shard``), run by a
Ray worker or in the driver (``run_shard``), with the view bank found on the worker's node
(``node_bank``).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from analysis.agents import BuildOptions, build_policy
from analysis.compare import episode_fields, open_env
from analysis.episodes import SWEEP_FIELDS, with_checksum
from analysis.run_provenance import scene_source
from envs.errors import MissingFileError, UserError
from envs.io import atomic_write, file_part
from envs.levels import get_level
from envs.policy import episode_seed, run_episode
from envs.splits import target_for
from envs.threads import configure_threads

__all__ = ["BANKS_ENV", "Shard", "ShardSettings", "node_bank", "run_shard"]


class Shard(NamedTuple):
    """One task: an agent with one training seed (None: untrained) on some scenes."""

    level: str
    agent: str
    training_seed: int | None
    scene_seeds: tuple[int, ...]

    @property
    def key(self) -> str:
        seed = "untrained" if self.training_seed is None else f"seed{self.training_seed}"
        first, last = self.scene_seeds[0], self.scene_seeds[-1]
        agent = file_part(self.agent)  # reversible: distinct agents, distinct files, no folder
        return f"{self.level}__{agent}__{seed}__{first}-{last}__{len(self.scene_seeds)}"


@dataclass(frozen=True)
class ShardSettings:
    """What every shard of a sweep shares."""

    backend: str
    banks: dict[str, str]
    """Absolute bank path per level (bank backend)."""
    scene_spec: str
    policy_seed: int
    scenes: dict[str, dict[str, str]]
    """Per level, where the views must come from (``analysis.run_provenance.scene_source``): a
    node whose bank or renderer differs from the driver's is refused."""
    sys_path: tuple[str, ...] = ()
    """The driver's import path, put first in each worker's: an agent from outside the
    suite (``--agents module:factory``) imports there as it did here."""


BANKS_ENV = "YOLO_BANKS"
"""Environment variable of a cluster node (set where its ``ray start`` runs): the folder
where that node keeps view banks, ``<folder>/<level>/<file>`` as ``--banks`` lays them out.
Unset, a node reads each bank at the driver's path. Read only by the nodes of a cluster the
sweep joins: a local instance the sweep starts reads the driver's files."""


def node_bank(level: str, driver_path: str, copy: Any | None) -> Path:
    """Where a Ray task reads ``level``'s bank on its node: in the node's ``YOLO_BANKS``
    folder when set (only there: a node keeps its own copies), else at the driver's path.
    A node that lacks it takes the driver's bytes (``copy``, a Ray object) and keeps them
    there (atomic); the scene-source check then confirms they are the driver's views."""
    root = os.environ.get(BANKS_ENV)
    mine = Path(root) / level / Path(driver_path).name if root else Path(driver_path)
    if mine.exists():
        return mine
    if copy is None:
        raise MissingFileError(
            f"view bank {mine} is not on this node ({os.uname().nodename}): copy the banks "
            "there, run the sweep on Ray (nodes then fetch them), or use --backend live"
        )
    import ray

    data = ray.get(copy)

    def write(target: Path) -> None:
        target.write_bytes(data)

    try:
        atomic_write(mine, write)
    except OSError as exc:
        raise UserError(
            f"node {os.uname().nodename} cannot keep the driver's bank at {mine} ({exc}): "
            f"set {BANKS_ENV} to a writable folder where this node's `ray start` runs"
        ) from exc
    return mine


def run_shard(
    shard: Shard, settings: ShardSettings, bank_copies: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """Run one shard's episodes (in a Ray worker or here): rows of ``SWEEP_COLUMNS``.
    ``bank_copies``: per level, a Ray object holding the driver's bank file, for a node that
    lacks it."""
    configure_threads(1)  # one CPU per task: Ray schedules by CPUs
    sys.path[:0] = [p for p in settings.sys_path if p not in sys.path]
    # and JAX (aif-pymdp) likewise, if this worker has not imported it yet
    os.environ.setdefault(
        "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    )
    config = get_level(shard.level).config
    bank = settings.banks.get(shard.level)
    # a Ray task on a cluster; the local engine and a local Ray instance read the driver's path
    if bank is not None and bank_copies is not None:
        bank = str(node_bank(shard.level, bank, bank_copies.get(shard.level)))
    env = open_env(
        shard.level,
        settings.backend,
        Path(bank) if bank else None,
        config,
        list(shard.scene_seeds),
        settings.scene_spec,
    )
    found = scene_source(getattr(env.unwrapped, "bank", None))
    if found != settings.scenes[shard.level]:
        raise UserError(
            f"node {os.uname().nodename} has other views of level {shard.level} ({found}) than "
            f"the sweep was started with ({settings.scenes[shard.level]})"
        )
    options = BuildOptions(level=shard.level, training_seed=shard.training_seed or 0)
    policy = build_policy(shard.agent, env, config, options)
    rows = []
    for seed in shard.scene_seeds:
        result = run_episode(
            env,
            policy,
            seed,
            target=target_for(seed),
            policy_seed=episode_seed(seed, settings.policy_seed),
        )
        fields = dict(
            level=shard.level,
            training_seed=shard.training_seed,
            **episode_fields(shard.agent, seed, result),
        )
        rows.append(with_checksum(fields, SWEEP_FIELDS))
    env.close()
    return rows
