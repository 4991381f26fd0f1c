"""Hand-written searchers and bounds: grid search, random, oracle, colour heuristic.

Each is a ``envs.policy.Policy``. Grid search and random are the paper's
baselines; the oracle (1 step) is the floor; the heuristic is the
frontier-style searcher the learned agents should be judged against.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from envs.config import SearchConfig
from envs.scene import footprints, grid_xy


def serpentine_order(config: SearchConfig) -> list[int]:
    """Boustrophedon order: row 0 left to right, row 1 right to left, and so on.

    Neighbouring poses in the order are neighbours on the grid, so the sweep's
    travel is minimal; steps-to-goal equals the goal's rank in this order, plus one.
    """
    order: list[int] = []
    for r in range(config.grid_rows):
        cols = range(config.grid_cols) if r % 2 == 0 else range(config.grid_cols - 1, -1, -1)
        order.extend(r * config.grid_cols + c for c in cols)
    return order


class GridSearch:
    """The paper's systematic grid search: poses in one fixed order."""

    name = "grid"

    def __init__(self, config: SearchConfig) -> None:
        self.order = serpentine_order(config)
        self._k = 0

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self._k = 0

    def act(self, obs: dict[str, np.ndarray]) -> int:
        action = self.order[self._k % len(self.order)]
        self._k += 1
        return action

    def expected_steps(self, goal_index: int) -> int:
        """Analytic steps-to-goal: the goal's 1-based rank in the order."""
        return self.order.index(int(goal_index)) + 1


class RandomSearch:
    """Uniform over unvisited poses; seeded."""

    name = "random"

    def __init__(self, config: SearchConfig) -> None:
        self.num_poses = config.num_poses
        self._rng = np.random.default_rng(0)
        self._visited: set[int] = set()

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self._rng = np.random.default_rng(seed)
        self._visited = set()

    def act(self, obs: dict[str, np.ndarray]) -> int:
        options = [p for p in range(self.num_poses) if p not in self._visited]
        if not options:  # every pose seen: start a new sweep
            self._visited.clear()
            options = list(range(self.num_poses))
        action = int(self._rng.choice(options))
        self._visited.add(action)
        return action


class Oracle:
    """Knows the goal pose (privileged): 1 step, the floor of the table."""

    name = "oracle"

    def __init__(self, goal_of_episode: Callable[[], int]) -> None:
        self._goal_of_episode = goal_of_episode

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray]) -> int:
        return int(self._goal_of_episode())


def privileged_goal(env: object) -> Callable[[], int]:
    """Read the current episode's goal pose from a live or view-bank environment."""
    base = env.unwrapped  # type: ignore[attr-defined]

    def goal() -> int:
        value = base.goal_index
        return int(value[0]) if hasattr(value, "__len__") else int(value)

    return goal


def colour_mask(
    image: np.ndarray, target: int, dominance: float = 1.6, floor: int = 60
) -> np.ndarray:
    """Pixels whose target channel (0 red, 1 green, 2 blue) clearly dominates the others.

    The table is neutral grey, so the cube's colour is the only strong chroma in view.
    """
    img = image.astype(np.int32)
    own = img[..., target]
    others = np.delete(img, target, axis=-1).max(axis=-1)
    return (own > floor) & (own > dominance * others)


class ColourHeuristic:
    """Frontier sweep that goes straight to the target once its colour appears.

    Sweeps, greedily, the unvisited pose that reveals the most not-yet-seen grid
    cells (ties: nearest to the current pose, then lowest index). When pixels of
    the target colour appear, it converts their centroid to world xy with the
    camera's pinhole geometry and moves to the nearest grid pose.
    """

    name = "heuristic"

    def __init__(self, config: SearchConfig, min_pixels: int = 3) -> None:
        self.config = config
        self.xy = grid_xy(config)
        self.min_pixels = min_pixels
        depth = config.height_m - 2 * config.cube_half_size_m
        self.half_width_m = depth * np.tan(config.fov_rad / 2)
        self.m_per_px = 2 * self.half_width_m / config.image_size
        # covers[p, c]: cell c's object shows from low pose p (the camera's geometry)
        self.covers = footprints(config)[: config.num_cells]
        self._reset_state(0)

    def _reset_state(self, target: int) -> None:
        self.target = target
        self.visited: set[int] = set()
        self.seen = np.zeros(self.config.num_cells, dtype=bool)
        self.current: int | None = None

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self._reset_state(int(target))

    def locate(self, image: np.ndarray, pose_index: int) -> np.ndarray | None:
        """World xy of the target seen in ``image`` from ``pose_index``, or None."""
        mask = colour_mask(image, self.target)
        if mask.sum() < self.min_pixels:
            return None
        rows, cols = np.nonzero(mask)
        centre = (self.config.image_size - 1) / 2
        # image up = world +x, image left = world +y (see envs.scene.grid_xy)
        dx = (centre - rows.mean()) * self.m_per_px
        dy = (centre - cols.mean()) * self.m_per_px
        return self.xy[pose_index] + np.array([dx, dy])

    def act(self, obs: dict[str, np.ndarray]) -> int:
        index = int(obs["pose_index"])
        if index < self.config.num_cells:  # a low view (high ones are not its to take)
            self.visited.add(index)
            self.seen |= self.covers[index]
            self.current = index
            found = self.locate(obs["image"], index)
            if found is not None:
                best = int(np.argmin(np.linalg.norm(self.xy - found, axis=1)))
                if best not in self.visited:
                    return best
        candidates = [p for p in range(self.config.num_cells) if p not in self.visited]
        if not candidates:
            candidates = list(range(self.config.num_cells))
        gain = np.array([(self.covers[p] & ~self.seen).sum() for p in candidates])
        here = self.xy[self.current] if self.current is not None else self.xy.mean(axis=0)
        dist = np.linalg.norm(self.xy[candidates] - here, axis=1)
        order = np.lexsort((np.array(candidates), dist, -gain))
        return int(candidates[order[0]])
