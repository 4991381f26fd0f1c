"""Benchmark: decision latency of the active-inference agent, and steps-to-goal vs samples.

    python benchmarks/agent_speed.py [--samples 8 32 125] [--scenes dev]

For each sample count: mean and largest wall time of the decisions taken in the episodes
(every candidate pose, all samples, decode + re-encode + KL + likelihood, batched) and mean
steps-to-goal of the named agents (``aif`` and ``aif-paper`` by default) on the level's dev
view bank (validation scenes stay for the final table). An agent with ``reuse_unchanged``
is run a second time without it on the same episodes, as the reference.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from aif.agent import ActiveInferenceAgent
from aif.checkpoint import load_model
from analysis.agents import AGENTS
from envs.levels import bank_path, get_level
from envs.policy import episode_seed, run_episode
from envs.splits import parse_seeds, refuse_split
from envs.view_bank import ViewBank, ViewBankSearchEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, nargs="+", default=[8, 16, 32, 125])
    parser.add_argument("--scenes", default="dev")
    parser.add_argument("--level", default="paper", help="task level (envs.levels.LEVELS)")
    parser.add_argument("--bank", type=Path, default=None, help="default: the level's dev bank")
    parser.add_argument(
        "--model", type=Path, default=None, help="model for every agent (default: each its own)"
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--agents",
        nargs="+",
        default=["aif", "aif-paper"],
        choices=[n for n, spec in AGENTS.items() if spec.aif],
    )
    parser.add_argument("--max-scenes", type=int, default=20, help="first N scenes of --scenes")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    seeds = parse_seeds(args.scenes)[: args.max_scenes]
    refuse_split(seeds, "validation", "this benchmark")
    config = get_level(args.level).config
    bank = ViewBank.load(args.bank or bank_path(args.level, "dev"), expect=config)
    env = ViewBankSearchEnv(bank)
    print(
        f"level {args.level} ({config.num_poses} poses); torch threads {args.threads}; "
        f"{len(seeds)} {args.scenes} scenes"
    )
    print(
        f"{'agent':>20} {'samples':>7} {'decision_s':>10} {'max_s':>7} {'mean_steps':>10} "
        f"{'success':>7} {'revisits/ep':>11}"
    )
    for name in args.agents:
        spec = AGENTS[name]
        assert spec.aif is not None and spec.checkpoint is not None
        stem = args.model or spec.checkpoint_for(args.level)
        if stem is None:
            raise SystemExit(f"{name} has no model on level {args.level}")
        model, _ = load_model(stem, expect=config)
        print(f"{name}: model {stem}")
        for k in args.samples:
            rows = [dataclasses.replace(spec.aif, num_samples=k, threads=args.threads)]
            if rows[0].reuse_unchanged:  # the reference: every pose redrawn every decision
                rows.append(dataclasses.replace(rows[0], reuse_unchanged=False))
            mean_s: list[float] = []
            for agent_config in rows:
                agent = ActiveInferenceAgent(model, config, agent_config, name)
                agent.reset(0, bank.preferred[0], seed=0)
                agent.score_poses()  # warm-up, untimed
                times = timed_decisions(agent)
                results = [run_episode(env, agent, s, policy_seed=episode_seed(s)) for s in seeds]
                steps = np.array([r.steps for r in results])
                revisits = np.mean([len(r.poses) - len(set(r.poses)) for r in results])
                success = np.mean([r.success for r in results])
                mean_s.append(float(np.mean(times)))
                label = f"{name}{'' if agent_config.reuse_unchanged else ' (full)'}"
                print(
                    f"{label:>20} {k:>7} {np.mean(times):>10.3f} {np.max(times):>7.3f} "
                    f"{steps.mean():>10.2f} {success:>7.0%} {revisits:>11.2f}"
                )
            if len(mean_s) == 2:
                print(f"{'':>20} reuse_unchanged: {mean_s[1] / mean_s[0]:.2f}x faster per decision")


def timed_decisions(agent: ActiveInferenceAgent) -> list[float]:
    """Wall time of each of ``agent``'s decisions from now on (seconds), as they happen in
    episodes: with ``reuse_unchanged`` a decision's cost depends on what the last view
    changed, so timing repeated decisions on one belief would measure nothing."""
    times: list[float] = []
    score = agent.score_poses

    def timed() -> Any:
        start = time.perf_counter()
        terms = score()
        times.append(time.perf_counter() - start)
        return terms

    agent.score_poses = timed  # type: ignore[method-assign]
    return times


if __name__ == "__main__":
    main()
