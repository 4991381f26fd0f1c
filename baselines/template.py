"""``heuristic-template``: the strongest searcher a careful engineer writes without learning.

It uses what every agent is told (the target colour and its preferred image) and the
camera's geometry, on every level:

* **Colour from the preferred image.** A pixel is of the target's colour when its
  chromaticity (``rgb / (r + g + b)``, which shading does not change) lies away from
  grey in the direction of the target cube's in the preferred image (cosine at least
  ``min_cosine``). Nearby hues (orange, teal, purple) point elsewhere.
* **Shape from the preferred image.** A blob of that colour wholly in view is the
  target cube when its area is within ``area_ratio`` of the cube's in the preferred
  image and it is square (area over squared largest radius at most ``max_compactness``:
  a square gives 2, a disc pi). Measured on the lookalike dev views: cubes 0.92-1.01 of
  the preferred area and 2.0-2.5 compact, tiles 1.65-1.87, cylinders 0.73-0.78 and 3.0-3.3,
  spheres 0.57-0.73 and 2.6-3.2. A blob cut by the image border is not judged; its
  cell stays a candidate. With the paper's camera an object on a neighbouring cell is
  always cut by the border, so in practice only the cell under the camera is judged,
  and every other object of the target's colour in view becomes a candidate.
* **Plan.** Go to a confirmed cube at once. With high poses, first look from the one
  that sees most cells, which turns every same-coloured object into a candidate cell;
  visit candidates nearest first. Otherwise sweep the low pose that shows most cells not
  yet judged (ties: nearest, then lowest index), as ``baselines.search.ColourHeuristic``.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from envs.config import SearchConfig
from envs.scene import footprints, grid_xy, pose_heights_m, pose_xy

TUNED_ON_DEV = {
    "area_ratio": "lookalike dev views' blob areas",
    "max_compactness": "lookalike dev views' blob squareness",
}
"""``TemplateHeuristic``'s thresholds chosen on views (module doc): every agent whose code
runs here names them in its ``dev_tuned`` (``analysis.task_reads``)."""


def chromaticity(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) float chromaticity of a uint8 image (each pixel's rgb over its sum)."""
    value = image.astype(np.float64) + 1.0
    return value / value.sum(axis=-1, keepdims=True)


class TemplateHeuristic:
    """Colour and shape templates from the preferred image, high look first (``Policy``)."""

    name = "heuristic-template"

    def __init__(
        self,
        config: SearchConfig,
        min_cosine: float = 0.97,
        min_saturation: float = 0.06,
        area_ratio: tuple[float, float] = (0.85, 1.3),
        max_compactness: float = 2.6,
        min_pixels: int = 4,
    ) -> None:
        self.config = config
        self.min_cosine, self.min_saturation = min_cosine, min_saturation
        self.area_ratio = area_ratio
        self.max_compactness, self.min_pixels = max_compactness, min_pixels
        self.cells_xy = grid_xy(config)
        self.poses_xy = pose_xy(config)
        self.covers = footprints(config)
        depth = pose_heights_m(config) - 2 * config.cube_half_size_m
        self.m_per_px = 2 * depth * np.tan(config.fov_rad / 2) / config.image_size
        self.reset(0, np.zeros((config.image_size,) * 2 + (3,), np.uint8))

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self.target = int(target)
        chroma = chromaticity(preferred)
        cube = chroma[..., self.target] > 0.5
        self.colour = chroma[cube].mean(axis=0) if cube.any() else np.eye(3)[self.target]
        self.cube_area = max(int(self.colour_mask(preferred).sum()), 1)
        n = self.config.num_cells
        self.judged = np.zeros(n, dtype=bool)  # cells whose object (if any) was judged
        self.candidates: set[int] = set()  # cells with an unjudged object of the colour
        self.confirmed: int | None = None
        self.visited: set[int] = set()
        self.current: int | None = None

    # ------------------------------------------------------------------ perception
    def colour_mask(self, image: np.ndarray) -> np.ndarray:
        """Pixels of the target's colour: chromaticity away from grey in the target's direction.

        The direction from grey survives a coarse view's blending of the object with the
        grey table (a mix moves the chromaticity towards grey along that direction).
        """
        grey = np.full(3, 1 / 3)
        away = chromaticity(image) - grey
        reference = self.colour - grey
        saturation = np.linalg.norm(away, axis=-1)
        cosine = away @ reference / (saturation * np.linalg.norm(reference) + 1e-12)
        return (saturation > self.min_saturation) & (cosine > self.min_cosine)

    def _blobs(self, image: np.ndarray, pose: int) -> list[tuple[int, bool, bool]]:
        """(cell, whole in view, looks like the cube) of each blob of the target colour."""
        labels, count = ndimage.label(self.colour_mask(image))
        size = self.config.image_size
        out = []
        for k in range(1, count + 1):
            rows, cols = np.nonzero(labels == k)
            if len(rows) < self.min_pixels:
                continue
            centre = (size - 1) / 2
            # image up = world +x, image left = world +y (see envs.scene.grid_xy)
            offset = np.array([centre - rows.mean(), centre - cols.mean()]) * self.m_per_px[pose]
            xy = self.poses_xy[pose] + offset
            cell = int(np.argmin(np.linalg.norm(self.cells_xy - xy, axis=1)))
            whole = rows.min() > 0 and cols.min() > 0 and rows.max() < size - 1
            whole = whole and cols.max() < size - 1
            area = len(rows) / self.cube_area
            radius2 = float(((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2).max()) + 0.5
            cube = self.area_ratio[0] <= area <= self.area_ratio[1]
            cube = cube and len(rows) / radius2 <= self.max_compactness
            out.append((cell, bool(whole), bool(cube)))
        return out

    def observe(self, image: np.ndarray, pose: int) -> None:
        in_view = self.covers[pose]
        blobs = self._blobs(image, pose)
        if self.config.is_high(pose):  # colour only: every same-coloured blob is a candidate
            self.candidates |= {cell for cell, _, _ in blobs if not self.judged[cell]}
            self.judged |= in_view
            self.judged[list(self.candidates)] = False
            return
        unsure = {cell for cell, whole, _ in blobs if not whole}
        for cell, whole, cube in blobs:
            if whole and cube and self.confirmed is None and cell not in self.visited:
                self.confirmed = cell
        judged = in_view.copy()
        judged[list(unsure)] = False
        self.judged |= judged
        self.candidates = {c for c in self.candidates | unsure if not self.judged[c]}

    # ------------------------------------------------------------------ planning
    def act(self, obs: dict[str, np.ndarray]) -> int:
        pose = int(obs["pose_index"])
        if pose < self.config.num_poses:
            self.visited.add(pose)
            self.current = pose
            self.observe(obs["image"], pose)
        if self.confirmed is not None and self.confirmed not in self.visited:
            return self.confirmed
        self.confirmed = None
        here = self.poses_xy[self.current] if self.current is not None else self.cells_xy.mean(0)
        high = [p for p in range(self.config.num_cells, self.config.num_poses)]
        if high and not self.visited & set(high):
            return max(high, key=lambda p: (self.covers[p].sum(), -p))
        open_candidates = sorted(self.candidates - self.visited)
        if open_candidates:
            dist = np.linalg.norm(self.cells_xy[open_candidates] - here, axis=1)
            return int(open_candidates[int(np.argmin(dist))])
        low = [p for p in range(self.config.num_cells) if p not in self.visited]
        if not low:
            low = list(range(self.config.num_cells))
        gain = np.array([(self.covers[p] & ~self.judged).sum() for p in low])
        dist = np.linalg.norm(self.poses_xy[low] - here, axis=1)
        return int(low[np.lexsort((np.array(low), dist, -gain))[0]])
