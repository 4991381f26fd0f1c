"""What a comparison's episodes depend on besides the scene and agent names, kept beside them.

``provenance`` collects it (checkpoint hashes, agent settings, task fingerprint, views'
source, the hash of the code that decides an episode's poses), ``check_provenance``
refuses to resume into episodes made under anything else, and ``overrides_of`` and
``checkpoint_sha256`` say it per agent for its result record.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pandas as pd

from analysis.agents import AGENTS, AgentSpec, BuildOptions, checkpoint_files, get_agent
from analysis.compare_args import CompareArgs
from envs.errors import MissingFileError, UserError
from envs.io import sha256_bytes
from envs.runs import file_sha256, source_closure

__all__ = [
    "POLICY_ROOTS",
    "build_options",
    "check_provenance",
    "checkpoint_sha256",
    "overrides_of",
    "policy_code_sha256",
    "policy_sources",
    "provenance",
    "scene_source",
]


def provenance(args: CompareArgs, env: Any) -> dict[str, Any]:
    """What the episodes of ``args.out`` depend on besides the scene and agent names.

    A resumed comparison must not mix episodes made with other checkpoints, agent
    settings, task configuration, view bank or renderer, so this is stored beside
    ``episodes.csv`` and checked on every resume.
    """
    options = build_options(args)
    named = {name: get_agent(name) for name in args.agents or () if name not in AGENTS}
    outside = {name: spec.source for name, spec in named.items()}
    return dict(
        level=args.level,
        search_fingerprint=args.search.fingerprint(),
        backend=args.backend,
        scenes=scene_source(getattr(getattr(env, "unwrapped", None), "bank", None)),
        policy_seed=args.policy_seed,
        num_samples=args.num_samples,
        checkpoint_sha256={
            name: sha
            for name, spec in {**AGENTS, **named}.items()
            if (sha := checkpoint_sha256(spec, options))
        },
        aif_agents={
            name: dataclasses.asdict(spec.aif) for name, spec in AGENTS.items() if spec.aif
        },
        policy_code_sha256=policy_code_sha256(),
        # only when there are some: folders made before outside agents existed still resume
        **({"outside_agents": outside} if outside else {}),
    )


def scene_source(bank: Any | None) -> dict[str, str]:
    """Where episodes' views come from: a ``ViewBank``'s checksum (two banks of one
    configuration may hold other scenes or goals), or, with no bank, the live renderer's
    versions (its code is in ``policy_code_sha256``)."""
    if bank is not None:
        return dict(bank_sha256=bank.checksum()[:16])
    from importlib.metadata import version

    return {package: version(package) for package in ("mani_skill", "sapien")}


def overrides_of(args: CompareArgs, agent: str) -> dict[str, str]:
    """What this comparison replaced of ``agent``'s own settings (for its result record)."""
    spec = get_agent(agent)
    given = {name: getattr(args, name) for name in spec.options}  # AgentSpec.options
    return {name: str(value) for name, value in given.items() if value is not None}


def checkpoint_sha256(spec: AgentSpec, options: BuildOptions) -> dict[str, str]:
    """SHA-256 of each file of the checkpoint ``spec`` would load (empty: none); a file
    that is not there (``--model``, ``--ppo``, ``--zoo-model`` or a shipped one) is refused."""
    files = checkpoint_files(spec, options)
    for path in files:
        if not path.is_file():
            raise MissingFileError(f"{spec.name}: no checkpoint file {path}")
    return {path.suffix.lstrip("."): file_sha256(path) for path in files}


def build_options(args: CompareArgs) -> BuildOptions:
    return BuildOptions(
        level=args.level,
        model=args.model,
        ppo=args.ppo,
        num_samples=args.num_samples,
        zoo_model=args.zoo_model,
    )


POLICY_ROOTS = ("analysis.agents",)
"""Where the code that decides an episode's poses starts: the agent registry, which imports
every agent's module; ``policy_sources`` follows the imports from there."""


def policy_sources() -> list[Path]:
    """Source files that decide an episode's poses: the task (``envs/*.py``) and everything
    the agent registry imports within the suite, directly or not (``envs.runs.source_closure``:
    derived from the imports, so a new agent module is covered without a list to keep)."""
    root = Path(__file__).resolve().parent.parent
    found = set(source_closure(POLICY_ROOTS, ("envs", "aif", "baselines", "analysis")))
    return sorted(found | set((root / "envs").glob("*.py")))


def policy_code_sha256() -> str:
    """Hash of ``policy_sources``: a code change that could alter episodes blocks a resume.

    Conservative (an edited comment counts too), because mixed episodes would be silent.
    """
    root = Path(__file__).resolve().parent.parent
    files = policy_sources()
    return sha256_bytes(*(f.relative_to(root).as_posix().encode() + f.read_bytes() for f in files))[
        :16
    ]


def check_provenance(out: Path, episodes: pd.DataFrame, current: dict[str, Any]) -> None:
    """Refuse to resume into episodes made under other conditions (nothing is deleted)."""
    path = out / "provenance.json"
    if episodes.empty:
        return
    if not path.exists():
        raise UserError(
            f"{out / 'episodes.csv'} has no provenance.json (made by an older version): "
            "use a new --out folder, or move the old one away"
        )
    saved = json.loads(path.read_text())
    # outside agents are checked one by one: a folder may gain or drop some between runs
    theirs, mine = saved.pop("outside_agents", {}), current.get("outside_agents", {})
    ours = {k: v for k, v in current.items() if k != "outside_agents"}
    changed = sorted(k for k in set(saved) | set(ours) if saved.get(k) != ours.get(k))
    if any(theirs[name] != mine[name] for name in set(theirs) & set(mine)):
        changed.append("outside_agents")
    if changed:
        raise UserError(
            f"{out} holds episodes made with other {', '.join(changed)}: resuming would mix "
            "them; use a new --out folder, or move the old one away"
        )
