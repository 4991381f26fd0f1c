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
from baselines.bayes import observe, prior_belief, scene_facts
from envs.levels import LEVELS
from envs.scene import sample_scene

RECORDS = Path(__file__).resolve().parents[1] / "docs" / "results" / "records"


def phases(level: str, agent: str) -> tuple[float, float, float, float]:
    """(search steps, revisit share while searching, reach steps, reached share)."""
    path = RECORDS / f"{level}__{agent}.json"
    if not path.exists():
        raise SystemExit(f"no result record {path}: run analysis.heldout first")
    episodes = json.loads(path.read_text())["episodes"]
    limit = Limit.of_level(level)
    config = limit.config
    search, reach, reached, revisits, searching = [], [], [], 0, 0
    for seed, target, success, poses in zip(
        episodes["scene_seed"],
        episodes["target"],
        episodes["success"],
        episodes["poses"],
        strict=True,
    ):
        facts = scene_facts(sample_scene(int(seed), config), config, int(target))
        planner = limit.planner(int(target))
        belief, seen, first = prior_belief(config), set(), None
        visited = [int(p) for p in str(poses).split()]
        for i, pose in enumerate(visited):
            if not belief.located:
                searching += 1
                revisits += pose in seen
            seen.add(pose)
            belief = observe(planner, belief, pose, facts)
            if belief.located and first is None:
                first = i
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
