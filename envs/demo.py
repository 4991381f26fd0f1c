"""Demo: all grid views of one live scene, saved as a contact sheet with the goal framed.

python -m envs.demo --scene-seed 10000 --out results/demo.png
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import imageio.v3 as iio
import numpy as np

import envs  # noqa: F401
from envs.config import COLOURS
from envs.io import atomic_write
from envs.levels import get_level
from envs.runs import parse_args, run_cli


@dataclass
class DemoArgs:
    """Render every grid view of one scene and report the goal pose."""

    scene_seed: int = 10_000
    """Scene to show."""
    level: str = "paper"
    """Task level (``envs.levels.LEVELS``); high poses, if any, form an extra block of rows."""
    out: Path = Path("results/demo.png")
    """Contact sheet of all grid views (row 0 at the top = far edge of the table)."""


def main(argv: list[str] | None = None) -> None:
    args = parse_args(DemoArgs, argv, "envs.demo")
    env = gym.make(get_level(args.level).env_id)
    obs, info = env.reset(seed=args.scene_seed)
    cfg = env.unwrapped.search_config  # type: ignore[attr-defined]
    base: Any = env.unwrapped  # the raw task: the NumPy form refuses steps after the goal
    views = [base.step(np.array([a]))[0]["image"][0].cpu().numpy() for a in range(cfg.num_poses)]
    pad = 2
    size = cfg.image_size
    high_rows = -(-(cfg.high_grid**2) // cfg.grid_cols) if cfg.high_grid else 0
    rows = cfg.grid_rows + high_rows
    sheet = np.full(
        (rows * (size + pad) + pad, cfg.grid_cols * (size + pad) + pad, 3), 255, np.uint8
    )
    for a, img in enumerate(views):
        r, c = divmod(a, cfg.grid_cols)
        y, x = pad + r * (size + pad), pad + c * (size + pad)
        if a == info["goal_index"]:
            sheet[y - pad : y + size + pad, x - pad : x + size + pad] = (255, 0, 0)
        sheet[y : y + size, x : x + size] = img
    atomic_write(args.out, lambda p: iio.imwrite(p, sheet, extension=".png"))
    print(
        f"scene {args.scene_seed}: find the {COLOURS[info['target']]} cube; goal pose "
        f"{info['goal_index']} (framed in red) - all {cfg.num_poses} views in {args.out}"
    )
    env.close()


if __name__ == "__main__":
    run_cli(main)
