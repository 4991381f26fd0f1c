"""Golden step counts on the validation scenes, for the regression tests.

    python -m analysis.golden            # print what the agents do now, compared with the file
    python -m analysis.golden --write    # regenerate tests/golden/validation_steps.json

Regenerate on purpose only, in its own commit, saying why and giving the old and
new means (``--write`` prints them).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import envs  # noqa: F401
from analysis.agents import AGENTS, GOLDEN_AGENTS, build_policy, checkpoint_files
from envs.config import SearchConfig
from envs.io import atomic_write_json
from envs.policy import episode_seed, run_episode
from envs.runs import file_sha256
from envs.splits import SPLITS, target_for

GOLDEN = Path(__file__).resolve().parents[1] / "tests" / "golden" / "validation_steps.json"


def checkpoint_fingerprints() -> dict[str, str]:
    """SHA-256 (16 hex) of the weights of every shipped checkpoint the agents use."""
    weights = {
        path
        for spec in AGENTS.values()
        for path in checkpoint_files(spec)
        if path.suffix in (".safetensors", ".zip")
    }
    return {path.name: file_sha256(path) for path in sorted(weights)}


def measure(agents: tuple[str, ...] = GOLDEN_AGENTS, env: gym.Env | None = None) -> dict[str, Any]:
    """Steps per validation scene for each agent (episode seeds as in compare)."""
    config = SearchConfig()
    own = env is None
    env = env or gym.make("PandaActiveSearch-v1")
    out: dict[str, Any] = {}
    for name in agents:
        policy = build_policy(name, env, config)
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help="overwrite the golden file")
    args = parser.parse_args()
    now = measure()
    old = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}
    for name, data in now.items():
        before = old.get("agents", {}).get(name, {}).get("mean")
        print(f"{name:>8}: mean {data['mean']:.3f} (golden: {before})")
    if args.write:
        atomic_write_json(
            GOLDEN,
            dict(
                note="Regenerate only on purpose (python -m analysis.golden --write), in its own commit with the reason.",
                search_fingerprint=SearchConfig().fingerprint(),
                checkpoints=checkpoint_fingerprints(),
                agents=now,
            ),
        )
        print(f"wrote {GOLDEN}")


if __name__ == "__main__":
    main()
