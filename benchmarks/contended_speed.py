"""Benchmark: ``aif``'s decision time on a quiet machine and beside one CPU-bound process.

    python benchmarks/contended_speed.py [--levels paper large zoom] [--scenes 10] [--neighbour-nice 10]
    python benchmarks/contended_speed.py --split test --scenes 30 --neighbour-nice 0

In one run, per level, on the first ``--scenes`` scenes of the ``--split`` (dev) view bank: the mean and
largest decision time with torch threads fixed at 2 (the old default) and chosen by
``envs.threads.free_cores`` (the suite's way), each quiet and then with one busy-looping
process beside it (at nice 10 by default: it yields to the agent's threads; ``--neighbour-nice
0`` makes it an equal, as another user's job would be). Prints each condition's ratio to
the quiet fixed-2 time.
Run it on an otherwise idle machine: the "quiet" rows assume nothing else is running.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from typing import Any

import numpy as np
import torch
from agent_speed import timed_decisions  # this folder: run as python benchmarks/...

from analysis.agents import AGENTS, BuildOptions, build_policy
from envs.levels import bank_path, get_level
from envs.policy import episode_seed, run_episode
from envs.splits import parse_seeds
from envs.threads import free_cores, retain_freed_memory
from envs.view_bank import ViewBank, ViewBankSearchEnv


def decision_times(level: str, seeds: list[int], split: str = "dev") -> list[float]:
    """Wall time of every ``aif`` decision in the episodes of ``seeds`` (seconds), on the
    view bank of ``split``."""
    config = get_level(level).config
    env = ViewBankSearchEnv(ViewBank.load(bank_path(level, split), expect=config))
    policy: Any = build_policy("aif", env, config, BuildOptions(level=level))
    times = timed_decisions(policy)  # the same timing as benchmarks/agent_speed.py
    for seed in seeds:
        run_episode(env, policy, seed, policy_seed=episode_seed(seed))
    env.close()
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels", nargs="+", default=["paper", "lookalike", "large", "zoom"])
    parser.add_argument("--scenes", type=int, default=10, help="first N scenes of the split")
    parser.add_argument(
        "--split", default="dev", choices=("dev", "validation", "test"), help="held-out split"
    )
    parser.add_argument(
        "--neighbour-nice", type=int, default=10, help="niceness of the busy process (0-19)"
    )
    args = parser.parse_args()
    os.environ.pop("OMP_NUM_THREADS", None)  # measure the suite's own choice
    retain_freed_memory()  # as every command does (envs.threads.configure_threads)
    if not 0 <= args.neighbour_nice <= 19:
        parser.error(f"--neighbour-nice must be 0-19, got {args.neighbour_nice}")
    seeds = parse_seeds(args.split)[: args.scenes]
    assert AGENTS["aif"].aif is not None
    print(
        f"{platform.machine()}, {os.cpu_count()} cores; aif on {len(seeds)} {args.split} scenes per "
        f"level; busy neighbour at nice {args.neighbour_nice}"
    )
    print(
        f"{'level':>10} {'threads':>14} {'neighbour':>10} {'mean_s':>8} {'max_s':>7} {'ratio':>6}"
    )
    for level in args.levels:
        decision_times(level, seeds[:1], args.split)  # warm-up: model load, first decode
        reference = None
        for neighbour in (False, True):
            spinner = None
            if neighbour:
                spinner = subprocess.Popen(
                    [
                        sys.executable,
                        "-c",
                        f"import os; os.nice({args.neighbour_nice})\nwhile True: pass",
                    ]
                )
                time.sleep(0.5)
            try:
                for label in ("fixed 2", "free cores"):
                    threads = 2 if label == "fixed 2" else free_cores()
                    torch.set_num_threads(threads)
                    times = np.array(decision_times(level, seeds, args.split))
                    reference = reference or float(times.mean())
                    print(
                        f"{level:>10} {f'{label} ({threads})':>14} "
                        f"{'busy' if neighbour else 'none':>10} {times.mean():>8.3f} "
                        f"{times.max():>7.3f} {times.mean() / reference:>6.2f}"
                    )
            finally:
                if spinner is not None:
                    spinner.kill()
                    spinner.wait()


if __name__ == "__main__":
    main()
