"""A PPO checkpoint's dev steps with greedy actions (SB3's ``deterministic=True``) and with
sampled ones (``PPOPolicy.sample``, seeded by the episode seed) under several policy seeds.

    .venv/bin/python benchmarks/ppo_action_modes.py --level lookalike
    .venv/bin/python benchmarks/ppo_action_modes.py --checkpoint runs/.../model.zip --level paper

Why: the retrained ``ppo-lstm`` repeats poses when greedy (docs/experiments.md), and the
registry's choice to sample was made from these dev numbers.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from analysis.agents import AGENTS
from baselines.ppo.policy import load_ppo
from envs.levels import LEVELS, bank_path
from envs.policy import episode_seed, run_episode
from envs.view_bank import ViewBank, ViewBankSearchEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--level", choices=list(LEVELS), default="paper")
    parser.add_argument("--agent", default="ppo-lstm", help="whose shipped checkpoint")
    parser.add_argument("--checkpoint", type=Path, help="another checkpoint (a model zip)")
    parser.add_argument("--policy-seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    path = args.checkpoint or AGENTS[args.agent].checkpoint_for(args.level)
    policy = load_ppo(path)
    bank = ViewBank.load(bank_path(args.level, "dev"))
    env = ViewBankSearchEnv(bank)
    scenes = [int(s) for s in bank.seeds]
    modes = [(False, 0)] + [(True, k) for k in args.policy_seeds]
    for sample, k in modes:
        policy.sample = sample
        runs = [run_episode(env, policy, s, policy_seed=episode_seed(s, k)) for s in scenes]
        mode = f"sampled, policy seed {k}" if sample else "greedy"
        print(
            f"{args.level} {path.name} {mode}: mean {np.mean([r.steps for r in runs]):.2f} "
            f"steps, success {np.mean([r.success for r in runs]):.0%} over {len(scenes)} dev "
            "scenes"
        )


if __name__ == "__main__":
    main()
