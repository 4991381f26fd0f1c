"""Where an agent's steps go: searching until the target is in view, then reaching it.

    python benchmarks/search_phases.py [--agents ppo-lstm ppo aif random] [--levels ...]

Reads the shipped held-out result records (``docs/results/records/<level>__<agent>.json``:
the 300 test scenes, policy seed 0) and splits each episode at the first view whose
footprint holds the target (perfect-perception bookkeeping, ``baselines.bayes.observe``):

* ``search``: mean steps up to and including that view;
* ``revisits``: the share of search steps that return to a pose already visited;
* ``reach``: mean steps after it (0: that view was from the cube's own pose; 1: straight
  to it from another);
* ``reached``: the share of those episodes that end on the cube within the step limit.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from analysis.regret import Limit
from baselines.bayes import replay_beliefs, scene_facts
from envs.levels import LEVELS
from envs.scene import sample_scene

RECORDS = Path(__file__).resolve().parents[1] / "docs" / "results" / "records"


def split_phases(
    level: str, episodes: list[tuple[int, int, bool, list[int] | str]]
) -> tuple[float, float, float, float]:
    """(search steps, revisit share while searching, reach steps, reached share) of
    episodes given as (scene seed, target, success, visited poses)."""
    limit = Limit.of_level(level)
    config = limit.config
    search, reach, reached, revisits, searching = [], [], [], 0, 0
    for seed, target, success, poses in episodes:
        facts = scene_facts(sample_scene(int(seed), config), config, int(target))
        visited = [int(p) for p in (poses.split() if isinstance(poses, str) else poses)]
        beliefs = replay_beliefs(limit.planner(int(target)), facts, visited, config)
        # belief i + 1 is the one after view i: the first located one ends the search
        first = next((i - 1 for i, b in enumerate(beliefs) if b.located), None)
        for i, pose in enumerate(visited[: len(visited) if first is None else first + 1]):
            searching += 1
            revisits += pose in visited[:i]
        if first is None:
            search.append(len(visited))
            continue
        search.append(first + 1)
        reach.append(len(visited) - first - 1)
        reached.append(bool(success))
    return (
        float(np.mean(search)),
        revisits / max(searching, 1),
        float(np.mean(reach)) if reach else float("nan"),
        float(np.mean(reached)) if reached else float("nan"),
    )


def phases(level: str, agent: str) -> tuple[float, float, float, float]:
    """``split_phases`` of an agent's shipped test-split record on ``level``."""
    path = RECORDS / f"{level}__{agent}.json"
    if not path.exists():
        raise SystemExit(f"no result record {path}: run analysis.heldout first")
    episodes = json.loads(path.read_text())["episodes"]
    return split_phases(
        level,
        list(
            zip(
                episodes["scene_seed"],
                episodes["target"],
                episodes["success"],
                [str(p) for p in episodes["poses"]],
                strict=True,
            )
        ),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=["ppo-lstm", "ppo", "aif", "random"])
    parser.add_argument("--levels", nargs="+", default=list(LEVELS), choices=list(LEVELS))
    args = parser.parse_args()
    print("| level | agent | search | revisits | reach | reached |")
    print("|---|---|---:|---:|---:|---:|")
    for level in args.levels:
        for agent in args.agents:
            search, revisits, reach, reached = phases(level, agent)
            print(
                f"| {level} | {agent} | {search:.2f} | {revisits:.1%} | {reach:.2f} | {reached:.0%} |"
            )


if __name__ == "__main__":
    main()
