"""What the task's camera shows, apart from the task's class: each object's visual, a high
view's coarsening, the check that a ``sensor_configs`` keeps the task's camera, and the
observation space shared by the live task and the view bank (which need not import the
renderer for it).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from envs.config import COLOURS, SearchConfig
from envs.errors import UserError
from envs.scene import TILE_HALF_HEIGHT, TILE_HALF_WIDTH

__all__ = ["HAND_CAMERA", "add_shape_visual", "coarsen", "observation_space", "refuse_other_camera"]

HAND_CAMERA = "hand_camera"


def add_shape_visual(builder: Any, shape: str, half_m: float, material: Any) -> None:
    """One object's visual: a cube, a sphere, an upright cylinder or a flat tile."""
    if shape == "cube":
        builder.add_box_visual(half_size=[half_m] * 3, material=material)
    elif shape == "sphere":
        builder.add_sphere_visual(radius=half_m, material=material)
    elif shape == "cylinder":
        import sapien  # the renderer's, imported only where a scene is built

        # SAPIEN's cylinders lie along x: turn it upright about y
        upright = sapien.Pose(q=[np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])
        builder.add_cylinder_visual(
            pose=upright, radius=half_m, half_length=half_m, material=material
        )
    elif shape == "tile":
        half = [TILE_HALF_WIDTH * half_m, TILE_HALF_WIDTH * half_m, TILE_HALF_HEIGHT * half_m]
        builder.add_box_visual(half_size=half, material=material)
    else:
        raise UserError(f"unknown shape {shape!r}")


def coarsen(images: torch.Tensor, view_px: int) -> torch.Tensor:
    """(B, H, W, 3) uint8 images seen at ``view_px`` x ``view_px``: block means, scaled back up."""
    b, h, w, c = images.shape
    k = h // view_px
    blocks = images.float().reshape(b, view_px, k, view_px, k, c).mean(dim=(2, 4))
    up = blocks.repeat_interleave(k, dim=1).repeat_interleave(k, dim=2)
    return up.round().clamp(0, 255).to(torch.uint8)


def _same(given: Any, task: Any) -> bool:
    try:
        return bool(math.isclose(float(given), float(task), rel_tol=1e-9))
    except (TypeError, ValueError):
        return False


def refuse_other_camera(given: Any, task: dict[str, Any]) -> None:
    """Refuse a ``sensor_configs`` width, height or field of view other than the task's
    (``SearchConfig.image_size``, ``fov_rad``): the task's views and preferred image are
    made at its own, so another would be silently ignored."""
    if not isinstance(given, dict):
        raise TypeError(f"sensor_configs must be a dict, got {type(given).__name__}")
    for scope in (given, given.get(HAND_CAMERA) or {}):
        for key in ("width", "height", "fov"):
            if key in scope and not _same(scope[key], task[key]):
                raise UserError(
                    f"sensor_configs {key}={scope[key]!r}: the task renders at {task[key]!r}; "
                    "set it through the search_config (image_size, fov_rad) instead"
                )


def observation_space(config: SearchConfig) -> gym.spaces.Dict:
    """The unbatched observation space shared by the live task and the view bank."""
    size = config.image_size
    image = gym.spaces.Box(0, 255, (size, size, 3), dtype=np.uint8)
    return gym.spaces.Dict(
        image=image,
        pose=gym.spaces.Box(-2.0, 2.0, (7,), dtype=np.float32),
        pose_index=gym.spaces.Discrete(config.num_poses + 1),
        target=gym.spaces.Discrete(len(COLOURS)),
        preferred=gym.spaces.Box(0, 255, (size, size, 3), dtype=np.uint8),
    )
