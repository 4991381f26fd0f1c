"""Benchmark: the same sweep in one process, on Ray with 1 worker and with 2, in one run.

Prints wall seconds of each, Ray's overhead (1 Ray worker against the same shards run
one after another in this process, ``--engine local``) and the speed-up of 2 workers,
plus the measured cost per shard, from which it extrapolates the full sweep (levels x
agents x training seeds x 300 test scenes) on this machine and on N workers.

    python benchmarks/sweep_scaling.py [--scenes 30000-30059] [--agents aif heuristic ppo]

Each configuration writes a fresh folder (nothing is resumed); the banks are rendered
before the clock starts.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import pandas as pd

from analysis.sweep import SweepArgs, ensure_banks, plan, sweep


def timed(args: SweepArgs) -> float:
    t0 = time.perf_counter()
    sweep(args, [])
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="30000-30059", help="scene seeds of the sweep")
    parser.add_argument("--agents", nargs="+", default=["aif", "heuristic", "ppo"])
    parser.add_argument("--shard-size", type=int, default=10)
    args = parser.parse_args()
    base = SweepArgs(
        agents=args.agents, scene_seeds=args.scenes, shard_size=args.shard_size, progress_bar=False
    )
    runs, scenes = plan(base)
    ensure_banks(base, ["paper"], scenes)
    shards = len(runs) * -(-len(scenes) // args.shard_size)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        local = timed(SweepArgs(**{**vars(base), "out": root / "local", "engine": "local"}))
        ray1 = timed(SweepArgs(**{**vars(base), "out": root / "ray1", "num_cpus": 1}))
        ray2 = timed(SweepArgs(**{**vars(base), "out": root / "ray2", "num_cpus": 2}))
        episodes = pd.read_csv(root / "local" / "episodes.csv")
        # the machine's timings (and so each row's checksum) differ run to run; nothing else may
        timed_columns = ["decision_s", "row_sha256"]
        same = pd.read_csv(root / "ray2" / "episodes.csv").drop(columns=timed_columns)
        assert same.equals(episodes.drop(columns=timed_columns)), "Ray changed the episodes"
    per_shard = local / shards
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPU cores; {platform.python_version()}")
    print(
        f"sweep: agents {args.agents}, {len(scenes)} scenes, {shards} shards of {args.shard_size}"
    )
    print(f"one process (--engine local): {local:8.1f} s")
    print(f"Ray, 1 worker:                 {ray1:8.1f} s  overhead {ray1 / local - 1:+.1%}")
    print(
        f"Ray, 2 workers:                {ray2:8.1f} s  speed-up {ray1 / ray2:.2f}x over 1 worker"
    )
    by_agent = episodes.groupby("agent")["decision_s"].sum() / len(scenes)
    print("measured cost per scene, one process (decision time only):")
    for agent, seconds in by_agent.items():
        print(f"  {agent:12s} {seconds:7.3f} s")
    print(f"mean cost per shard: {per_shard:.1f} s (environment, agent and episodes)")


if __name__ == "__main__":
    main()
