"""Golden step counts on the validation scenes of every level, for the regression tests.

    python -m analysis.golden                          # what the agents do now, against the files
    python -m analysis.golden --level lookalike --write   # regenerate one level's file

Regenerate on purpose only, in its own commit, saying why and giving the old and
new means (``--write`` prints them). The paper level's file is
``tests/golden/validation_steps.json``; each other level's is
``tests/golden/<level>_validation_steps.json``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import envs  # noqa: F401
from analysis.agents import AGENTS, BuildOptions, build_policy, checkpoint_files
from envs.errors import UserError
from envs.io import atomic_write_json
from envs.levels import LEVELS, get_level
from envs.policy import episode_seed, run_episode
from envs.runs import file_sha256, parse_args, run_cli
from envs.splits import SPLITS, target_for

GOLDEN_DIR = Path(__file__).resolve().parents[1] / "tests" / "golden"
GOLDEN = GOLDEN_DIR / "validation_steps.json"
"""The paper level's golden file."""


def golden_path(level: str) -> Path:
    """Where a level's golden step counts live."""
    return GOLDEN_DIR / get_level(level).golden


def golden_agents(level: str) -> tuple[str, ...]:
    """The agents whose steps are pinned on ``level``: every golden agent that runs there."""
    return tuple(name for name, spec in AGENTS.items() if spec.golden and spec.runs_on(level))


def checkpoint_fingerprints(level: str = "paper") -> dict[str, str]:
    """SHA-256 (16 hex) of the weights of every shipped checkpoint the agents use on ``level``."""
    options = BuildOptions(level=level)
    weights = {
        path
        for spec in AGENTS.values()
        for path in checkpoint_files(spec, options)
        if path.suffix in (".safetensors", ".zip")
    }
    return {path.name: file_sha256(path) for path in sorted(weights)}


def measure(
    agents: tuple[str, ...] | None = None, env: gym.Env | None = None, level: str = "paper"
) -> dict[str, Any]:
    """Steps per validation scene for each agent (episode seeds as in compare, live task)."""
    config = get_level(level).config
    own = env is None
    env = env or gym.make(get_level(level).env_id)
    out: dict[str, Any] = {}
    for name in golden_agents(level) if agents is None else agents:
        policy = build_policy(name, env, config, BuildOptions(level=level))
        steps = {
            str(seed): run_episode(
                env, policy, seed, target=target_for(seed), policy_seed=episode_seed(seed)
            ).steps
            for seed in SPLITS["validation"]
        }
        out[name] = dict(steps=steps, mean=float(np.mean(list(steps.values()))))
    if own:
        env.close()
    return out


@dataclass
class GoldenArgs:
    """Measure (or check) the golden step counts of the validation scenes."""

    level: list[str] = field(default_factory=lambda: list(LEVELS))
    """Task levels."""
    write: bool = False
    """Overwrite the golden file(s)."""
    agents: list[str] | None = None
    """Measure only these (e.g. a new agent); the others keep their pinned steps."""


def main(argv: list[str] | None = None) -> None:
    args = parse_args(GoldenArgs, argv, "analysis.golden")
    for name in args.level:
        get_level(name)  # an unknown one: one line
    for level in args.level:
        path = golden_path(level)
        old = json.loads(path.read_text()) if path.exists() else {}
        chosen = None
        if args.agents is not None:
            unknown = sorted(set(args.agents) - set(AGENTS))
            if unknown:
                raise UserError(f"unknown agent(s) {unknown}; choose from {list(AGENTS)}")
            chosen = tuple(a for a in args.agents if a in golden_agents(level))
        now = measure(chosen, level=level)
        if chosen is not None:  # keep the other pinned agents, drop ones no longer golden
            kept = {a: v for a, v in old.get("agents", {}).items() if a in golden_agents(level)}
            now = {
                a: now.get(a, kept.get(a)) for a in golden_agents(level) if a in now or a in kept
            }
        for name, data in now.items():
            before = old.get("agents", {}).get(name, {}).get("mean")
            print(f"{level:>9} {name:>18}: mean {data['mean']:.3f} (golden: {before})")
        if args.write:
            atomic_write_json(
                path,
                dict(
                    note="Regenerate only on purpose (python -m analysis.golden --write), in its own commit with the reason.",
                    level=level,
                    search_fingerprint=get_level(level).config.fingerprint(),
                    checkpoints=checkpoint_fingerprints(level),
                    agents=now,
                ),
            )
            print(f"wrote {path}")


if __name__ == "__main__":
    run_cli(main)
