"""PPO's observation: a memory canvas of every view seen so far, where, and what to find.

``MemoryCanvas`` builds the observation from the raw task observations;
``SearchMemory`` wraps any env with the task's spaces (live task or view bank) so
that it emits that observation. Both are functions of the raw observations only,
so one scene and action history give one observation everywhere.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from envs.config import COLOURS, SearchConfig
from envs.errors import UserError
from envs.scene import footprints, grid_xy, high_grid_xy

__all__ = ["MemoryCanvas", "SearchMemory", "check_cell_px", "downsample", "high_pose_cells"]


def check_cell_px(config: SearchConfig, cell_px: int) -> None:
    """Refuse a view size that cannot block-average the task's images (below 4 px, views
    are colour dots; a size that does not divide the image leaves pixels out)."""
    if cell_px < 4 or config.image_size % cell_px:
        raise UserError(
            f"cell_px must be >= 4 and divide image_size {config.image_size}, got {cell_px}"
        )


def downsample(image: np.ndarray, cell_px: int) -> np.ndarray:
    """Block-mean an (H, H, 3) uint8 view to (cell_px, cell_px, 3) uint8.

    Integer arithmetic with round-half-up, so the same view always gives the
    same bytes (no float rounding differences between platforms).
    """
    size = image.shape[0]
    if image.shape != (size, size, 3) or size % cell_px:
        raise UserError(
            f"view of shape {image.shape} cannot be block-averaged to {cell_px} px: "
            f"need a square RGB image whose side is a multiple of {cell_px}"
        )
    k = size // cell_px
    # two one-axis sums on a contiguous array: ~3x faster than one sum over (1, 3)
    rows = image.astype(np.uint16).reshape(cell_px, k, size * 3).sum(axis=1)
    blocks = rows.reshape(cell_px, cell_px, k, 3).sum(axis=2)
    return ((blocks + (k * k) // 2) // (k * k)).astype(np.uint8)


def high_pose_cells(rows: int, cols: int, num_high: int) -> list[int]:
    """The cell under each high pose: a square grid of them centred over the table, one
    above each of the centre cells, row-major (``MemoryCanvas`` checks the task has it)."""
    side = int(round(num_high**0.5))
    if num_high and (
        side * side != num_high or side > min(rows, cols) or (rows - side) % 2 or (cols - side) % 2
    ):
        raise UserError(f"{num_high} high poses are not a square grid over the centre cells")
    top, left = (rows - side) // 2, (cols - side) // 2
    return [(top + i) * cols + left + j for i in range(side) for j in range(side)]


class MemoryCanvas:
    """Everything seen so far, where it was seen, and what to look for.

    - ``canvas``: (3, rows * cell_px, cols * cell_px) uint8, channels first; the
      latest view from pose ``i`` block-averaged to ``cell_px`` and pasted at pose
      ``i``'s grid cell (row ``i // cols``, column ``i % cols``). ``envs.scene.grid_xy``
      lays the grid out so that image-up is world +x in both the grid and each
      view, so spatial relations inside a view and between cells agree.
    - ``visited``: (N,) float32, 1 where a view was taken.
    - ``target``: (3,) float32 one-hot colour.

    Why this representation: a memory-less PPO policy sees one image and must
    infer the whole history from it, which is impossible here (the optimum
    depends on which cells were already ruled out). The active-inference agent
    keeps a belief built from all (view, viewpoint) pairs and the preferred
    observation; this canvas is that information, lossless in *where* and
    colour, lossy only in resolution: at the default 8 px per view a cube
    (0.05 m, ~14 px of a 64 px view; 0.04 m cubes, ~10 px, still >= 40 %) covers at
    least ~70 % of one canvas pixel against the grey table, and its position
    inside the view is kept to ~0.03 m, finer than the 0.1 m grid spacing. A fixed-size image keeps the policy a plain CNN
    (no recurrent PPO), and the one-hot target carries what the preferred image
    carries (it is fully determined by the colour).

    With high poses (the zoom level) a high view is projected onto the canvas: each cell
    not yet seen from its own low pose gets what the high view shows of the area that low
    view would show, resampled to ``cell_px`` (at 16 x 16 px a high view has about 8
    pixels across that area: colour, not shape). ``above`` (rows * cols,) marks the cells
    some high view has shown; ``visited`` then holds the low poses, then the high ones.
    """

    def __init__(self, config: SearchConfig, cell_px: int = 8) -> None:
        check_cell_px(config, cell_px)
        self.config = config
        self.cell_px = cell_px
        self.num_poses = config.num_poses
        self._canvas = np.zeros(
            (3, config.grid_rows * cell_px, config.grid_cols * cell_px), dtype=np.uint8
        )
        self._visited = np.zeros(self.num_poses, dtype=np.float32)
        self._target = np.zeros(len(COLOURS), dtype=np.float32)
        self.num_cells = config.num_cells
        self._above = np.zeros(self.num_cells, dtype=np.float32)
        if config.high_grid:
            centre = high_pose_cells(config.grid_rows, config.grid_cols, config.high_grid**2)
            if not np.allclose(high_grid_xy(config), grid_xy(config)[centre]):
                raise UserError(
                    "PPO's canvas needs the high poses above the centre cells of the grid "
                    "(high_spacing_m = spacing_m, as on the zoom level)"
                )
            self._rows, self._cols, self._inside = _high_projection(config, cell_px)
            self._shows = footprints(config)[self.num_cells :]

    @property
    def space(self) -> gym.spaces.Dict:
        """The observation space of ``observation()`` (what PPO's policy is built for)."""
        spaces: dict[str, gym.Space[Any]] = dict(
            canvas=gym.spaces.Box(0, 255, self._canvas.shape, dtype=np.uint8),
            visited=gym.spaces.Box(0.0, 1.0, (self.num_poses,), dtype=np.float32),
            target=gym.spaces.Box(0.0, 1.0, (len(COLOURS),), dtype=np.float32),
        )
        if self.config.high_grid:
            spaces["above"] = gym.spaces.Box(0.0, 1.0, (self.num_cells,), dtype=np.float32)
        return gym.spaces.Dict(spaces)

    def reset(self, target: int) -> None:
        """Forget everything; remember which colour to find."""
        if not 0 <= int(target) < len(COLOURS):
            raise UserError(f"target must be a colour index 0..{len(COLOURS) - 1}, got {target}")
        self._canvas.fill(0)
        self._visited.fill(0.0)
        self._above.fill(0.0)
        self._target.fill(0.0)
        self._target[int(target)] = 1.0

    def update(self, obs: dict[str, Any]) -> None:
        """Add the view of a task observation (the reset observation adds nothing)."""
        index = int(obs["pose_index"])
        if index == self.num_poses:  # "no view yet": the all-zero reset image
            return
        if not 0 <= index < self.num_poses:
            raise UserError(f"pose_index {index} is outside 0..{self.num_poses}")
        px = self.cell_px
        if index >= self.num_cells:
            self._paste_high(np.asarray(obs["image"]), index - self.num_cells)
        else:
            r, c = divmod(index, self.config.grid_cols)
            small = downsample(np.asarray(obs["image"]), px)
            self._canvas[:, r * px : (r + 1) * px, c * px : (c + 1) * px] = small.transpose(2, 0, 1)
        self._visited[index] = 1.0

    def _paste_high(self, image: np.ndarray, high: int) -> None:
        """Project high view ``high`` onto the cells not yet seen from their own low pose."""
        px, cols = self.cell_px, self.config.grid_cols
        self._above[self._shows[high]] = 1.0
        for cell in np.flatnonzero(self._visited[: self.num_cells] == 0):
            inside = self._inside[high, cell]
            if not inside.any():
                continue
            r, c = divmod(int(cell), cols)
            target = self._canvas[:, r * px : (r + 1) * px, c * px : (c + 1) * px]
            seen = image[self._rows[high, cell], self._cols[high, cell]].transpose(2, 0, 1)
            target[:] = np.where(inside[None], seen, target)  # keep what other views showed

    @property
    def visited(self) -> np.ndarray:
        """(N,) bool: the poses viewed so far (what ``ppo-mask`` masks)."""
        return self._visited > 0

    def observation(self) -> dict[str, np.ndarray]:
        """A copy of the memory, as a ``space`` sample."""
        obs: dict[str, np.ndarray] = dict(
            canvas=self._canvas.copy(), visited=self._visited.copy(), target=self._target.copy()
        )
        if self.config.high_grid:
            obs["above"] = self._above.copy()
        return obs


def _high_projection(config: SearchConfig, cell_px: int) -> tuple[np.ndarray, ...]:
    """For each (high pose, cell) the high view's pixel (row, column) that each of the cell's
    cell_px x cell_px canvas pixels shows, and whether it lies inside the high view.

    A canvas cell holds its low pose's whole view, so its pixel (a, b) stands for world
    point ``cell_xy - low_half_width * (u_a, v_b)`` (image up is world +x, image left world
    +y; ``envs.scene``); the high view shows that point at its own ``(u, v)``. Nearest pixel.
    """
    tan = float(np.tan(config.fov_rad / 2))
    low_half, high_half = config.height_m * tan, config.high_height_m * tan
    size = config.image_size
    u = -1 + (2 * np.arange(cell_px) + 1) / cell_px  # canvas pixel centres in [-1, 1]
    cells, highs = grid_xy(config), high_grid_xy(config)
    x = cells[:, 0, None] - low_half * u[None, :]  # (cells, px): world x of each canvas row
    y = cells[:, 1, None] - low_half * u[None, :]  # world y of each canvas column
    row_u = (highs[:, None, None, 0] - x[None]) / high_half  # (highs, cells, px) in the view
    col_v = (highs[:, None, None, 1] - y[None]) / high_half
    rows = np.floor((row_u + 1) / 2 * size).astype(np.int64)
    cols = np.floor((col_v + 1) / 2 * size).astype(np.int64)
    inside = ((rows >= 0) & (rows < size))[..., :, None] & ((cols >= 0) & (cols < size))[
        ..., None, :
    ]
    rows = np.broadcast_to(rows.clip(0, size - 1)[..., :, None], inside.shape)
    cols = np.broadcast_to(cols.clip(0, size - 1)[..., None, :], inside.shape)
    return rows, cols, inside


class SearchMemory(gym.Wrapper):
    """Gives any env with the task's spaces (live or view bank) the ``MemoryCanvas`` observation.

    The memory is a function of the raw observations only, so the same scene and
    action history give the same observation on the live task and on a view bank.
    """

    builder: Any = MemoryCanvas
    """The observation builder (``reset(target)``, ``update(obs)``, ``observation()``,
    ``space``); ``variants.TaskViewObservation`` swaps in ``TaskView``."""

    def __init__(self, env: gym.Env, cell_px: int = 8) -> None:
        super().__init__(env)
        base: Any = env.unwrapped
        self.memory = self.builder(base.search_config, cell_px)
        self.observation_space = self.memory.space

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.memory.reset(int(obs["target"]))
        self.memory.update(obs)
        return self.memory.observation(), info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.memory.update(obs)
        return self.memory.observation(), float(reward), terminated, truncated, info
