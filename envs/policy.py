"""The one interface every agent implements, and the episode loop that runs it.

Active-inference agents, PPO and the hand-written baselines are all ``Policy``
objects, so the evaluation runs each of them the same way on the live task or
on a view bank.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from envs.errors import AgentContractError, UserError
from envs.scene import pose_xy


@runtime_checkable
class Policy(Protocol):
    """Chooses the next pose index from what has been observed so far."""

    name: str

    def reset(self, target: int, preferred: np.ndarray, seed: int) -> None:
        """Start an episode: which colour to find, its preferred image, an RNG seed."""

    def act(self, obs: dict[str, np.ndarray]) -> int:
        """The next pose index, given the latest observation (reset obs first)."""


EPISODE_SEED_SALT = 0x5EED
"""Mixed into every episode seed so an agent's RNG never replays the scene's own stream."""


def check_policy_seed(policy_seed: int) -> int:
    """``policy_seed`` as an int, refused unless it is a non-negative integer (NumPy's
    ``SeedSequence`` takes no other)."""
    if (
        isinstance(policy_seed, bool)
        or not isinstance(policy_seed, int | np.integer)
        or policy_seed < 0
    ):
        raise UserError(f"--policy-seed must be a non-negative integer, got {policy_seed!r}")
    return int(policy_seed)


def episode_seed(scene_seed: int, policy_seed: int = 0) -> int:
    """The RNG seed of an agent's episode on a scene: the one rule of every evaluation.

    It depends on the scene seed itself (never on the scene's position in a list), so
    a comparison, a golden file and a PPO evaluation give a scene the same draws,
    and a resumed run with a longer scene list reproduces the finished episodes.
    ``envs.scene.sample_scene`` draws the cube cells from ``default_rng(scene_seed)``:
    a random searcher seeded with the scene seed itself would replay that stream and
    find the cubes far too soon (7.2 instead of ~12 mean steps on dev), hence the salt.
    ``policy_seed`` selects another set of draws for every scene (0: the default).
    """
    entropy = [int(scene_seed), EPISODE_SEED_SALT, check_policy_seed(policy_seed)]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


class EpisodeResult(NamedTuple):
    """What one search episode did."""

    steps: int
    """Poses visited, the goal pose included (the home configuration is not a step)."""
    success: bool
    """Whether the goal pose was reached before truncation."""
    poses: list[int]
    """Visited pose indices, in order."""
    travel_m: float
    """Camera travel between consecutive visited poses, metres (straight lines)."""
    decision_s: float
    """Mean wall time of one ``act`` call, seconds."""
    goal_index: int
    target: int


def checked_action(policy: Policy, action: object, num_poses: int) -> int:
    """``action`` as a pose index, or an ``AgentContractError`` naming the agent and what it
    returned: a Python or NumPy integer (not a bool) in ``0..num_poses - 1``."""
    name = getattr(policy, "name", type(policy).__name__)
    if isinstance(action, np.ndarray) and action.size == 1 and action.dtype.kind in "iu":
        action = action.reshape(()).item()  # SB3's predict: a 0-d or (1,) integer array
    if isinstance(action, bool | np.bool_) or not isinstance(action, int | np.integer):
        raise AgentContractError(
            f"agent {name!r}: act() returned {action!r} ({type(action).__name__}); it must "
            f"return an integer pose index in 0..{num_poses - 1}"
        )
    if not 0 <= int(action) < num_poses:
        raise AgentContractError(
            f"agent {name!r}: act() returned pose {int(action)}, off the grid (0..{num_poses - 1})"
        )
    return int(action)


def run_episode(
    env: gym.Env,
    policy: Policy,
    scene_seed: int,
    target: int | None = None,
    policy_seed: int = 0,
) -> EpisodeResult:
    """Run ``policy`` on one scene until success or truncation."""
    options: dict[str, Any] = {} if target is None else {"target": target}
    obs, info = env.reset(seed=int(scene_seed), options=options)
    policy.reset(int(obs["target"]), obs["preferred"], seed=policy_seed)
    base: Any = env.unwrapped
    xy = pose_xy(base.search_config)
    poses: list[int] = []
    think_s = 0.0
    done = False
    while not done:
        t0 = time.perf_counter()
        action = checked_action(policy, policy.act(obs), base.search_config.num_poses)
        think_s += time.perf_counter() - t0
        obs, _, terminated, truncated, info = env.step(action)
        poses.append(int(action))
        done = terminated or truncated
    travel = (
        float(np.linalg.norm(np.diff(xy[poses], axis=0), axis=1).sum()) if len(poses) > 1 else 0.0
    )
    return EpisodeResult(
        steps=len(poses),
        success=bool(info["success"]),
        poses=poses,
        travel_m=travel,
        decision_s=think_s / len(poses),
        goal_index=int(info["goal_index"]),
        target=int(info["target"]),
    )
