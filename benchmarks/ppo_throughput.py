"""Benchmark: PPO training throughput on the view-bank env, against the raw bank env.

Prints environment steps per second of
  * raw: ``ViewBankSearchEnv.step`` with random actions (resets included);
  * memory: the same through the PPO training wrappers (``RandomSceneTarget``,
    ``SearchMemory``, ``Monitor``, ``ScaleReward``), still without any network;
  * ppo: ``PPO.learn`` with the default ``TrainConfig`` (rollouts and updates,
    no evaluation), on ``--torch-threads`` threads;
and the ratios ppo / raw and ppo / memory; then the sb3-contrib variants ``ppo-mask``
(MaskablePPO) and ``ppo-lstm`` (RecurrentPPO) the same way, each against ``ppo`` measured
in the same run.

    python benchmarks/ppo_throughput.py [--steps 4096] [--bank data/banks/train.npz]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.monitor import Monitor

from baselines.ppo.memory import SearchMemory
from baselines.ppo.train import (
    RandomSceneTarget,
    ScaleReward,
    TrainConfig,
    build_ppo,
    training_envs,
)
from envs.view_bank import ViewBank, ViewBankSearchEnv


def env_steps_per_s(env: object, steps: int, seed: int = 0) -> float:
    """Steps per second of a single gymnasium env under uniformly random actions."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)  # type: ignore[attr-defined]
    t0 = time.perf_counter()
    for _ in range(steps):
        action = int(rng.integers(25))
        _, _, terminated, truncated, _ = env.step(action)  # type: ignore[attr-defined]
        if terminated or truncated:
            env.reset()  # type: ignore[attr-defined]
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4096, help="PPO env steps to time")
    parser.add_argument("--bank", type=Path, default=Path("data/banks/train.npz"))
    parser.add_argument("--torch-threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.torch_threads)
    cfg = TrainConfig()
    bank = ViewBank.load(args.bank)
    indices = list(range(len(bank.seeds)))

    def wrapped() -> object:
        env = SearchMemory(RandomSceneTarget(ViewBankSearchEnv(bank), indices), cfg.cell_px)
        return ScaleReward(Monitor(env), cfg.reward_scale)

    raw_env = RandomSceneTarget(ViewBankSearchEnv(bank), indices)
    raw = env_steps_per_s(raw_env, 20_000)
    memory = env_steps_per_s(wrapped(), 20_000)

    # a whole number of rollouts, at least --steps
    rollout = cfg.n_envs * cfg.n_steps
    steps = max(rollout, -(-args.steps // rollout) * rollout)

    def training_steps_per_s(algorithm: str) -> float:
        variant = dataclasses.replace(cfg, algorithm=algorithm)
        venv = training_envs(variant, bank, indices)
        model = build_ppo(variant, venv, seed=0)
        model.learn(rollout)  # warm-up: first-call allocations and torch kernel selection
        t0 = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        return steps / (time.perf_counter() - t0)

    ppo = training_steps_per_s("ppo")
    variants = {name: training_steps_per_s(name) for name in ("ppo-mask", "ppo-lstm")}

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"torch {torch.__version__} on {args.torch_threads} thread(s)"
    )
    print(
        f"config: n_envs {cfg.n_envs}, n_steps {cfg.n_steps}, batch {cfg.batch_size}, "
        f"epochs {cfg.n_epochs}, cell {cfg.cell_px} px"
    )
    print(f"raw bank env:      {raw:9.0f} steps/s")
    print(f"with PPO wrappers: {memory:9.0f} steps/s")
    print(f"PPO training:      {ppo:9.0f} steps/s over {steps} steps")
    print(f"ratio ppo / raw:    {ppo / raw:.3f}")
    print(f"ratio ppo / memory: {ppo / memory:.3f}")
    for name, rate in variants.items():
        print(f"{name + ' training:':19s}{rate:9.0f} steps/s; ratio to ppo {rate / ppo:.3f}")


if __name__ == "__main__":
    main()
