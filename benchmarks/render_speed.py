"""Benchmark: cost of one hand-camera view, against stock ManiSkill, in one run.

Prints milliseconds per view for
  * stock: a stock ManiSkill hand-camera capture of the same scene
    (``update_render`` + ``Camera.capture`` + ``Camera.get_obs`` with ManiSkill's
    default modalities, robot visible), and of PickCube-v1 with ``panda_wristcam``;
  * ours: the raw task's ``step(pose)`` of PandaActiveSearch-v1 (move + render + observation;
    the NumPy form would refuse steps after the goal);
and the ratio ours / stock, the breakdown of where the time goes, and the
scenes per minute of view-bank rendering.

    python benchmarks/render_speed.py [--repeats 100]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

import envs  # noqa: F401
from envs.config import SearchConfig
from envs.view_bank import render_bank


def per_call_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm up
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--bank-scenes", type=int, default=20)
    args = parser.parse_args()
    n = args.repeats
    rng = np.random.default_rng(0)

    env = gym.make("PandaActiveSearch-v1")
    base = env.unwrapped
    env.reset(seed=10_000)
    cam = base._camera

    def stock_capture() -> None:
        base.agent.robot.set_qpos(base.grid_qpos[rng.integers(25)][None])
        base.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        cam.capture()
        cam.get_obs()

    def stock_capture_rgb_only() -> None:
        base.agent.robot.set_qpos(base.grid_qpos[rng.integers(25)][None])
        base.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        cam.capture()
        cam.get_obs(rgb=True, depth=False, position=False, segmentation=False)

    stock_ms = per_call_ms(stock_capture, n)
    stock_rgb_ms = per_call_ms(stock_capture_rgb_only, n)
    ours_ms = per_call_ms(lambda: base.step(np.array([rng.integers(25)])), n)
    render_only_ms = per_call_ms(base.render_hand_camera, n)

    pick = gym.make(
        "PickCube-v1",
        robot_uids="panda_wristcam",
        obs_mode="rgb",
        sensor_configs=dict(width=64, height=64),
    )
    pick.reset(seed=0)
    pick_base = pick.unwrapped
    pick_ms = per_call_ms(lambda: pick_base.get_obs(), max(n // 4, 10))
    pick.close()

    with tempfile.TemporaryDirectory() as tmp:
        seeds = list(range(10_000, 10_000 + args.bank_scenes))
        t0 = time.perf_counter()
        render_bank(seeds, SearchConfig(), Path(tmp) / "bench.npz", progress=False)
        bank_s = time.perf_counter() - t0
    env.close()

    print(
        f"machine: {platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores"
    )
    print(
        f"stock ManiSkill hand-camera capture, same scene, robot visible (rgb+depth+seg): {stock_ms:8.2f} ms/view"
    )
    print(
        f"stock ManiSkill hand-camera capture, same scene, robot visible (rgb only):     {stock_rgb_ms:8.2f} ms/view"
    )
    print(
        f"stock PickCube-v1 panda_wristcam get_obs (hand + base camera, 64x64):        {pick_ms:8.2f} ms/obs"
    )
    print(
        f"PandaActiveSearch-v1 hand camera render only (robot hidden from it):          {render_only_ms:8.2f} ms/view"
    )
    print(
        f"PandaActiveSearch-v1 env.step (move + render + obs):                          {ours_ms:8.2f} ms/view"
    )
    print(f"ratio env.step / stock capture: {ours_ms / stock_ms:.3f}  (target <= 0.25)")
    print(
        f"view bank: {args.bank_scenes} scenes x 25 views in {bank_s:.1f} s "
        f"(incl. env start) = {args.bank_scenes / bank_s * 60:.0f} scenes/min"
    )


if __name__ == "__main__":
    main()
