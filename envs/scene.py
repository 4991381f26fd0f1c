"""Scenes as pure data: grid geometry, cube placement from a seed, goal poses.

Nothing here touches the simulator, so it is cheap, exact and shared by the live
task, the view bank and every agent.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from envs.config import COLOURS, SearchConfig
from envs.errors import UserError


class SceneSpec(NamedTuple):
    """One scene, fully determined by its seed and the configuration."""

    seed: int
    cube_xyz: np.ndarray
    """(3, 3) cube centres in world coordinates, metres, rows in ``COLOURS`` order."""
    cube_yaw_rad: np.ndarray
    """(3,) rotation of each cube about the vertical axis, radians."""
    goal_index: np.ndarray
    """(3,) goal pose index for each colour (the low pose whose view centre is nearest)."""
    distractor_xyz: np.ndarray
    """(K, 3) centres of the distractors (``SearchConfig.distractors`` order), metres."""
    distractor_yaw_rad: np.ndarray
    """(K,) rotation of each distractor about the vertical axis, radians."""


def grid_xy(config: SearchConfig) -> np.ndarray:
    """(N, 2) world xy of the candidate camera poses, metres.

    Pose ``i`` sits at row ``i // grid_cols`` and column ``i % grid_cols``
    (row-major). Row 0 is the far edge (largest x) and column 0 the robot's left
    (largest y), so a grid of images drawn row by row from the top matches the
    layout inside each image (image up = world +x, image left = world +y).
    """
    rows = ((config.grid_rows - 1) / 2 - np.arange(config.grid_rows)) * config.spacing_m
    cols = ((config.grid_cols - 1) / 2 - np.arange(config.grid_cols)) * config.spacing_m
    xx, yy = np.meshgrid(rows, cols, indexing="ij")
    centre = np.asarray(config.workspace_center_xy)
    return np.stack([xx.ravel(), yy.ravel()], axis=1) + centre


def high_grid_xy(config: SearchConfig) -> np.ndarray:
    """(high_grid**2, 2) world xy of the high poses (row-major, like ``grid_xy``), metres."""
    n = config.high_grid
    offsets = ((n - 1) / 2 - np.arange(n)) * config.high_spacing_m
    xx, yy = np.meshgrid(offsets, offsets, indexing="ij")
    return np.stack([xx.ravel(), yy.ravel()], axis=1) + np.asarray(config.workspace_center_xy)


def pose_xy(config: SearchConfig) -> np.ndarray:
    """(num_poses, 2) world xy of every pose: the low grid, then the high poses."""
    return np.concatenate([grid_xy(config), high_grid_xy(config)]).reshape(-1, 2)


def pose_heights_m(config: SearchConfig) -> np.ndarray:
    """(num_poses,) camera height of every pose above the table, metres."""
    return np.repeat(
        [config.height_m, config.high_height_m], [config.num_cells, config.high_grid**2]
    )


def view_reach_m(config: SearchConfig, height_m: float | None = None) -> float:
    """How far from the view centre, along x or y, a cube's centre can lie and still show.

    Half the table width the camera sees from ``height_m`` (default: the low poses'),
    less half a cube (the cube's near edge must enter the view). Cells whose centre
    lies within this Chebyshev distance of a pose are in that pose's view.
    """
    height = config.height_m if height_m is None else height_m
    return height * float(np.tan(config.fov_rad / 2)) - config.cube_half_size_m


def footprints(config: SearchConfig) -> np.ndarray:
    """(num_poses, num_cells) bool: which cells' objects each pose's view shows.

    From the camera's geometry alone (``view_reach_m`` at each pose's height); with the
    paper's defaults a low view shows the 3 x 3 cells around its pose.
    """
    cells = grid_xy(config)
    poses = pose_xy(config)
    reach = np.array([view_reach_m(config, h) for h in pose_heights_m(config)])
    distance = np.abs(poses[:, None, :] - cells[None, :, :]).max(axis=-1)
    return distance <= reach[:, None] + 1e-9


def camera_poses(config: SearchConfig) -> np.ndarray:
    """(N, 7) camera poses (x, y, z, qw, qx, qy, qz), the paper's 7-D viewpoint.

    Every pose looks straight down with the same orientation: SAPIEN cameras look
    along their local +x, so a +90 degree turn about world y points it at -z, and
    the image's up direction is world +x.
    """
    xy = pose_xy(config)
    z = pose_heights_m(config)[:, None]
    quat = np.tile([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0], (len(xy), 1))
    return np.concatenate([xy, z, quat], axis=1).astype(np.float32)


def goal_indices(cube_xy: np.ndarray, config: SearchConfig) -> np.ndarray:
    """Index of the low pose whose view centre is nearest (in xy) to each cube."""
    poses = grid_xy(config)
    dist = np.linalg.norm(poses[None, :, :] - np.asarray(cube_xy)[:, None, :2], axis=-1)
    return np.argmin(dist, axis=1)


def sample_scene(seed: int, config: SearchConfig) -> SceneSpec:
    """Place a red, a green and a blue cube, then the distractors, from ``seed`` alone.

    'cell' placement puts each object on its own random grid cell, within
    ``cell_jitter_m`` of the cell centre; 'uniform' places them anywhere on the
    gridded workspace without overlap. Without distractors the draws are exactly
    those of the paper task.
    """
    if int(seed) != seed or seed < 0:
        raise UserError(f"scene seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    poses = grid_xy(config)
    n = config.num_objects
    if config.placement == "cell":
        cells = rng.choice(len(poses), size=n, replace=False)
        xy = poses[cells] + rng.uniform(-config.cell_jitter_m, config.cell_jitter_m, size=(n, 2))
    else:
        lo = poses.min(axis=0) - config.spacing_m / 2
        hi = poses.max(axis=0) + config.spacing_m / 2
        min_gap = 2.0 * np.sqrt(2.0) * config.cube_half_size_m
        placed: list[np.ndarray] = []
        while len(placed) < n:
            candidate = rng.uniform(lo, hi)
            if all(np.linalg.norm(candidate - p) > min_gap for p in placed):
                placed.append(candidate)
        xy = np.stack(placed)
    yaw = rng.uniform(0.0, np.pi / 2, size=n)
    z = np.array([object_half_height_m(config, shape) for shape in object_shapes(config)])
    xyz = np.concatenate([xy, z[:, None]], axis=1)
    k = len(COLOURS)
    return SceneSpec(int(seed), xyz[:k], yaw[:k], goal_indices(xy[:k], config), xyz[k:], yaw[k:])


def object_shapes(config: SearchConfig) -> list[str]:
    """The shape of every object: the three target cubes, then the distractors."""
    return ["cube"] * len(COLOURS) + [shape for shape, _ in config.distractors]


def object_colours(config: SearchConfig) -> list[str]:
    """The colour of every object: the three target colours, then the distractors'."""
    return list(COLOURS) + [colour for _, colour in config.distractors]


def object_half_height_m(config: SearchConfig, shape: str) -> float:
    """Half the height of an object of ``shape`` (its centre's height above the table)."""
    return config.cube_half_size_m * (TILE_HALF_HEIGHT if shape == "tile" else 1.0)


TILE_HALF_WIDTH = 1.6
"""A tile's half width in cube half sizes (larger than a cube seen from above)."""
TILE_HALF_HEIGHT = 0.3
"""A tile's half height in cube half sizes (flat)."""


def validate_action(action: object, num_poses: int) -> int:
    """Turn an action into a pose index, or raise a clear error (never clamp)."""
    arr = np.asarray(action)
    if arr.size != 1:
        raise UserError(f"action must be a single pose index, got shape {arr.shape}")
    if arr.dtype.kind not in "iu":
        raise TypeError(f"action must be an integer pose index, got dtype {arr.dtype}")
    index = int(arr.reshape(()))
    if not 0 <= index < num_poses:
        raise UserError(
            f"action {index} is off the grid: valid pose indices are 0..{num_poses - 1}"
        )
    return index


MAX_SCENE_SEED = 2**32 - 1
"""The largest scene seed: ManiSkill seeds each episode's ``np.random.RandomState`` with it."""


def validate_actions(action: object, num_envs: int, num_poses: int) -> list[int]:
    """One pose index per environment of a batched task (``validate_action`` each)."""
    if action is None:
        raise UserError("PandaActiveSearch-v1 needs a pose index as action, got None")
    arr = np.asarray(action)
    if arr.ndim == 0 or arr.size == 1 and num_envs == 1:
        arr = arr.reshape(1)
    if arr.shape != (num_envs,):
        raise UserError(
            f"action must hold one pose index per environment, shape ({num_envs},); got {arr.shape}"
        )
    return [validate_action(a, num_poses) for a in arr]


def validate_scene_seeds(value: object, what: str = "scene_seed") -> list[int]:
    """One scene seed, or a list (array, tensor) of them, as ints; anything else is refused.

    Never rounds: ``3.5`` or ``True`` would otherwise show scene 3 or 1, training scenes.
    """
    tolist = getattr(value, "tolist", None)  # NumPy arrays and scalars, torch tensors
    items = tolist() if callable(tolist) else value
    seeds: list[int] = []
    for seed in list(items) if isinstance(items, list | tuple) else [items]:
        if (
            isinstance(seed, bool)
            or not isinstance(seed, int | np.integer)
            or not 0 <= seed <= MAX_SCENE_SEED
        ):
            raise UserError(
                f"{what} must be an integer in 0..{MAX_SCENE_SEED} (or a list of them), "
                f"got {seed!r}"
            )
        seeds.append(int(seed))
    if not seeds:
        raise UserError(f"{what} must name at least one scene, got {value!r}")
    return seeds
