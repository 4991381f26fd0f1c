"""Can an agent use a view it would not choose? Each agent with its own opening, and with
its first look forced to one pose (by default the high pose that sees the most cells).

    .venv/bin/python benchmarks/forced_opening.py --level zoom
    .venv/bin/python benchmarks/forced_opening.py --level zoom --agents aif ppo --pose 29

On the level's dev bank, every agent runs each scene twice with the same episode seed:
as it is, and with its first action replaced by ``--pose`` (the agent still sees the
home observation and then the forced view, through its usual ``act``). The forced run
pays one step for the look; an agent that reads what the view shows should get that
step back. Prints mean steps of both runs, their paired difference and the Wilcoxon p.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
import torch
from scipy.stats import wilcoxon

from analysis.agents import AGENTS, BuildOptions, agents_for, build_policy, check_agent_names
from envs.levels import bank_path, get_level
from envs.policy import Policy, episode_seed, run_episode
from envs.scene import footprints
from envs.splits import target_for
from envs.view_bank import ViewBank, ViewBankSearchEnv


class ForcedOpening:
    """``policy`` with its first action replaced by ``pose`` (a ``Policy``)."""

    def __init__(self, policy: Policy, pose: int) -> None:
        self.policy = policy
        self.pose = pose
        self.name = f"{getattr(policy, 'name', 'agent')} (first look {pose})"
        self._acted = False

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self.policy.reset(target, preferred, seed=seed)
        self._acted = False

    def act(self, obs: dict[str, Any]) -> int:
        action = self.policy.act(obs)  # the agent takes in the home view as usual
        if self._acted:
            return action
        self._acted = True
        return self.pose


def widest_pose(level: str) -> int:
    """The pose whose view shows the most cells (the lowest index among equals)."""
    return int(np.argmax(footprints(get_level(level).config).sum(axis=1)))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--level", default="zoom", help="task level (envs.levels.LEVELS)")
    parser.add_argument("--agents", nargs="+", help="default: the level's unprivileged agents")
    parser.add_argument("--pose", type=int, help="forced first pose (default: the widest view)")
    parser.add_argument("--max-scenes", type=int, default=40, help="first N dev scenes")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        config = get_level(args.level).config
        agents = check_agent_names(args.agents or agents_for(args.level))
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    # agents told the scene or goal: forcing their opening says nothing about perception
    agents = [a for a in agents if not AGENTS[a].privileged]
    if not agents:
        raise SystemExit("no agent left to run: the privileged agents are left out")
    pose = widest_pose(args.level) if args.pose is None else args.pose
    if not 0 <= pose < config.num_poses:
        raise SystemExit(f"--pose must lie in 0..{config.num_poses - 1}, got {pose}")
    bank = ViewBank.load(bank_path(args.level, "dev"), expect=config)
    env = ViewBankSearchEnv(bank)
    seeds = bank.seeds.tolist()[: args.max_scenes]
    shown = int(footprints(config)[pose].sum())
    print(
        f"level {args.level}, {len(seeds)} dev scenes, forced first look: pose {pose} ({shown} cells)"
    )
    print(f"{'agent':>20} {'own':>6} {'forced':>7} {'diff':>6} {'p':>8} {'time_s':>7}")
    for name in agents:
        t0 = time.perf_counter()
        own: list[int] = []
        forced: list[int] = []
        for wrap, out in ((False, own), (True, forced)):
            policy = build_policy(name, env, config, BuildOptions(level=args.level))
            runner: Policy = ForcedOpening(policy, pose) if wrap else policy
            for seed in seeds:
                result = run_episode(
                    env, runner, seed, target=target_for(seed), policy_seed=episode_seed(seed)
                )
                out.append(result.steps)
        diff = np.subtract(forced, own)
        p = wilcoxon(forced, own).pvalue if diff.any() else 1.0
        print(
            f"{name:>20} {np.mean(own):>6.2f} {np.mean(forced):>7.2f} {diff.mean():>+6.2f} "
            f"{p:>8.2g} {time.perf_counter() - t0:>7.1f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
