"""A short video of one scene: the active-inference agent beside grid search.

Frames come from ManiSkill's own ``RecordEpisode`` wrapper (the task's 384 x 384
render camera, robot visible), one per pose visited; the two episodes are put
side by side, the shorter one holding its last frame.

    python -m analysis.video --scene-seed 20003 --out results/validation/search.gif
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import imageio.v3 as iio
import numpy as np

import envs  # noqa: F401
from analysis.agents import build_policy
from envs.config import SearchConfig
from envs.io import atomic_write
from envs.policy import run_episode
from envs.runs import parse_args, run_cli
from envs.splits import target_for
from envs.wrappers import SingleEnvNumpy


def record(
    agent_name: str, scene_seed: int, config: SearchConfig, folder: Path, fps: int
) -> list[np.ndarray]:
    """Frames of one episode of ``agent_name`` recorded by ManiSkill's RecordEpisode."""
    from mani_skill.utils.wrappers import RecordEpisode

    raw = gym.make(
        "PandaActiveSearch-v1", batched=True, disable_env_checker=True, search_config=config
    )
    recorded = RecordEpisode(
        raw.unwrapped,
        str(folder / agent_name),
        save_trajectory=False,
        save_video=True,
        video_fps=fps,
    )
    env = SingleEnvNumpy(recorded)
    policy = build_policy(agent_name, env, config)
    run_episode(env, policy, scene_seed, target=target_for(scene_seed))
    recorded.flush_video()
    env.close()
    videos = sorted((folder / agent_name).glob("*.mp4"))
    if not videos:
        raise RuntimeError(f"RecordEpisode wrote no video for {agent_name}")
    frames = iio.imread(videos[-1], plugin="pyav") if _has_pyav() else iio.imread(videos[-1])
    return list(frames)


def _has_pyav() -> bool:
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


def side_by_side(left: list[np.ndarray], right: list[np.ndarray]) -> list[np.ndarray]:
    n = max(len(left), len(right))
    pad = lambda frames: frames + [frames[-1]] * (n - len(frames))  # noqa: E731
    gap = np.full((left[0].shape[0], 8, 3), 255, np.uint8)
    return [np.concatenate([a, gap, b], axis=1) for a, b in zip(pad(left), pad(right), strict=True)]


@dataclass
class VideoArgs:
    """Record one scene: the active-inference agent (left) beside grid search (right)."""

    out: Path = Path("results/validation/search.gif")
    """Output .gif or .mp4."""
    scene_seed: int = 20_003
    """Scene to record."""
    left: str = "aif"
    """Agent shown on the left."""
    right: str = "grid"
    """Agent shown on the right."""
    fps: int = 2
    """Frames (poses) per second."""
    search: SearchConfig = field(default_factory=SearchConfig)
    """Task configuration."""


def main(argv: list[str] | None = None) -> None:
    args = parse_args(VideoArgs, argv, "analysis.video")
    with tempfile.TemporaryDirectory() as tmp:
        left = record(args.left, args.scene_seed, args.search, Path(tmp), args.fps)
        right = record(args.right, args.scene_seed, args.search, Path(tmp), args.fps)
    frames = side_by_side(left, right)
    suffix = args.out.suffix.lower()
    if suffix == ".gif":
        atomic_write(
            args.out,
            lambda p: iio.imwrite(
                p, np.stack(frames), extension=".gif", duration=1000 / args.fps, loop=0
            ),
        )
    else:
        atomic_write(
            args.out, lambda p: iio.imwrite(p, np.stack(frames), extension=suffix, fps=args.fps)
        )
    print(f"wrote {args.out}: {len(frames)} frames ({args.left} left, {args.right} right)")


if __name__ == "__main__":
    run_cli(main)
