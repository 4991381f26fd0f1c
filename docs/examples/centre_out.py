"""An agent from outside the suite (docs/agents.md): looks from the table's centre outwards.

    python -m analysis.compare --agents centre_out:make_agent   # with this folder on PYTHONPATH
"""

import numpy as np

from envs.config import SearchConfig
from envs.scene import grid_xy


class CentreOut:
    """Visits the low poses nearest the table's centre first; the task ends the episode
    when the camera reaches the target's goal pose."""

    name = "centre-out"

    def __init__(self, config: SearchConfig) -> None:
        xy = grid_xy(config)  # (cells, 2) where each low pose looks, metres
        distance = np.linalg.norm(xy - xy.mean(axis=0), axis=1)
        self.order = [int(p) for p in np.argsort(distance, kind="stable")]

    def reset(self, target: int, preferred: np.ndarray, seed: int) -> None:
        self.todo = list(self.order)  # a fresh episode: every low pose still to see

    def act(self, obs: dict[str, np.ndarray]) -> int:
        return self.todo.pop(0) if self.todo else self.order[0]


def make_agent(config: SearchConfig, options: object) -> CentreOut:
    """Low poses from the table's centre outwards (reads nothing but the grid)."""
    return CentreOut(config)
