"""Ideal observers of the rendered views: what the pixels show, and searches that use it.

``bayes`` (``baselines.bayes``) is a level's limit only if the perception it is credited
with holds at least what the real images show: a search that reads more from the pixels
than ``bayes`` is credited with would beat it. The rules here read the real images only
(never the scene), so ``benchmarks/limit_check.py`` and ``tests/test_limit.py`` can check
that none of them beats ``bayes``:

* ``ViewReader``: the target colour's *mass* on each cell of a view, from its pixels: per
  pixel the fraction of the target's colour (linear in RGB between the table and the
  cube's colour in the preferred image, on the template heuristic's colour mask), summed
  over a window of half a cell around the cell's projection, over the preferred cube's
  mass at the pose's depth. A cube is about 1 (more off the view's centre, where its
  sides show); a red sphere and a green cylinder are smaller, a blue tile larger.
* ``SizeRule`` (levels with high poses, no calibration): the issue's one-line rule. Look
  from the high pose that sees most cells, then visit the target-colour cells, the
  larger mass first when the look-alikes of its colour are smaller than a cube (sphere,
  cylinder), the smaller first when they are larger (tile).
* ``SightedBayes`` (every level): ``bayes``'s plan fed by perception read from the pixels
  instead of the scene. Each same-colour mass is judged cube or look-alike by a Gaussian
  likelihood ratio on its log mass, per target colour, pose height and cell offset, fitted
  on real renders of other scenes (``calibrate``: the observer knows how the renderer
  draws each shape). Its mean bounds the true pixel limit from above, as ``bayes``'s
  bounds it from below.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from baselines.bayes import BayesPlanner, object_cells, planners_by_target
from baselines.template import TemplateHeuristic
from envs.config import COLOURS, SearchConfig
from envs.errors import UserError
from envs.scene import SceneSpec, footprints, grid_xy, object_colours, pose_heights_m, pose_xy

MIN_MASS = 0.2
"""Smallest blob mass (in preferred-cube masses) counted as an object: the blue tile's
corner two cells away in a low view (2-13 px, under 0.07) stays below it; every object
in a footprint lies above 0.4 (a red sphere seen from above)."""
SPLIT_MASS = 0.6
"""Mass a blob must put on a second cell to count as a second object there: a tile's
corner over its cell's edge puts at most 0.4 there, a cube at least 0.8."""

SIDE_GAIN = 0.5
"""How much of the side faces' projected area shows as target-colour mass (they are shaded).
Chosen on the zoom dev and validation centre high views: the size rule misjudges 1 of 70
green pairs at 0.5 and at 0.75, 2 at 0.25 and at 1, 6 at 0 (the raw masses)."""

TUNED_ON_DEV = {
    "SIDE_GAIN": "zoom dev and validation centre high views",
    "MIN_MASS": "low views' blob masses",
    "SPLIT_MASS": "high views' merged blobs",
}
"""This module's constants chosen by looking at views (``analysis.task_reads``: every agent
whose code runs here names them in its ``dev_tuned``)."""

SMALLER_THAN_A_CUBE = {"sphere": True, "cylinder": True, "tile": False}
"""Whether each look-alike shape shows less target-colour mass than a cube from above (a
sphere's and a cylinder's disc is pi/4 of a cube's square, the tile is 1.6 cubes wide)."""


def offset_class(config: SearchConfig, pose: int, cell: int) -> tuple[bool, int, int]:
    """(high pose, smaller, larger) whole-cell offset of ``cell`` from ``pose``'s view centre:
    what decides how much of an object and of its sides a view shows."""
    offset = np.abs(grid_xy(config)[cell] - pose_xy(config)[pose]) / config.spacing_m
    low, high = sorted(int(round(v)) for v in offset)
    return config.is_high(pose), low, high


class ViewReader:
    """Target-colour mass per cell of a view, from its pixels (module docstring)."""

    def __init__(self, config: SearchConfig) -> None:
        self.config = config
        self.template = TemplateHeuristic(config)
        self.covers = footprints(config)
        self._nearest: dict[int, np.ndarray] = {}
        self.reset(0, np.zeros((config.image_size,) * 2 + (3,), np.uint8))

    def reset(self, target: int, preferred: np.ndarray) -> None:
        """Take the target colour and its cube's mass from the preferred image."""
        self.template.reset(target, preferred)
        image = preferred.astype(np.float64)
        mask = self.template.colour_mask(preferred)
        table = np.median(image[~mask], axis=0) if (~mask).any() else np.zeros(3)
        cube = image[mask].mean(axis=0) if mask.any() else np.eye(3)[target] * 255
        self.direction = cube - table
        """RGB from the table to the cube's colour: a pixel's colour fraction runs along it."""
        self.cube_mass = max(float(self.colour_fraction(preferred).sum()), 1.0)
        """The preferred cube's mass, px (the cube centred under a low pose)."""

    def colour_fraction(self, image: np.ndarray) -> np.ndarray:
        """(H, W) fraction of each pixel that is the target's colour (0 off its colour mask).

        Linear in RGB, so a coarse view's block averaging keeps the sum (an object's mass
        survives the blur that hides its outline); the table is the image's median colour.
        """
        pixels = image.astype(np.float64)
        table = np.median(pixels.reshape(-1, 3), axis=0)
        fraction = (pixels - table) @ self.direction / float(self.direction @ self.direction)
        return np.where(self.template.colour_mask(image), np.clip(fraction, 0.0, 1.0), 0.0)

    def cell_masses(self, image: np.ndarray, pose: int) -> dict[int, float]:
        """Mass of each object of the target's colour in ``pose``'s footprint, by its cell
        (``cell_features``' first feature, in preferred-cube masses)."""
        return {c: float(np.exp(f[0])) for c, f in self.cell_features(image, pose).items()}

    def cell_sizes(self, image: np.ndarray, pose: int) -> dict[int, float]:
        """``cell_masses`` over what the perspective adds off the view's centre, so that a
        cube's size reads the same anywhere in view: each over ``1 + SIDE_GAIN (|dx| +
        |dy|) / h``, with ``(dx, dy)`` the cell's offset from the camera and ``h`` its
        height (a cube shows a side face along each axis, ``|dx| / h`` of its top's area)."""
        height = float(pose_heights_m(self.config)[pose])
        offset = np.abs(self.template.cells_xy - self.template.poses_xy[pose]).sum(axis=1)
        return {
            c: m / (1.0 + SIDE_GAIN * float(offset[c]) / height)
            for c, m in self.cell_masses(image, pose).items()
        }

    def cell_features(self, image: np.ndarray, pose: int) -> dict[int, np.ndarray]:
        """(log mass, outline) of each object of the target's colour in ``pose``'s footprint.

        A blob (connected on the colour mask) is one object, on the cell its pixels are
        nearest to, unless it spans several cells with at least ``SPLIT_MASS`` each (two
        objects side by side, merged by a high view's blur): then each such cell is one,
        and the blob's rest goes to the largest. So the corner of a tile that reaches
        over its cell's edge stays the tile's. Masses are relative to the preferred
        cube's, scaled by the squared depth ratio so that a centred cube is about 1 from
        any height; blobs under ``MIN_MASS`` are dropped, and so are cells outside the
        footprint. The outline is the blob's boundary pixels over the square root of its
        pixels (a square about 4, a disc 3.5; what is left of each after the border's
        cut), NaN for a split blob.
        """
        fraction = self.colour_fraction(image)
        labels, count = ndimage.label(fraction > 0)
        nearest = self._nearest_cell(pose)
        n = self.config.num_cells
        m_per_px = float(self.template.m_per_px[pose])
        scale = (m_per_px / float(self.template.m_per_px[0])) ** 2 / self.cube_mass
        per_blob = np.zeros((count + 1, n))
        np.add.at(per_blob, (labels.ravel(), nearest.ravel()), fraction.ravel() * scale)
        pixels = np.bincount(labels.ravel(), minlength=count + 1)
        edge = labels * (labels != ndimage.grey_erosion(labels, size=3))
        boundary = np.bincount(edge.ravel(), minlength=count + 1)
        out: dict[int, np.ndarray] = {}
        for k in range(1, count + 1):
            blob = per_blob[k]
            if blob.sum() < MIN_MASS:
                continue
            strong = np.flatnonzero(blob >= SPLIT_MASS)
            largest = int(np.argmax(blob))
            masses = {int(c): float(blob[c]) for c in strong} or {largest: 0.0}
            masses[largest] += float(blob.sum()) - sum(float(blob[c]) for c in strong)
            outline = boundary[k] / np.sqrt(pixels[k]) if len(masses) == 1 else np.nan
            for cell, mass in masses.items():
                if self.covers[pose, cell] and cell not in out:
                    out[cell] = np.array([np.log(mass), outline])
        return out

    def _nearest_cell(self, pose: int) -> np.ndarray:
        """(H, W) the cell whose projection (at a cube top's depth) each pixel is nearest."""
        if pose not in self._nearest:
            size = self.config.image_size
            centre = (size - 1) / 2
            d = (self.template.cells_xy - self.template.poses_xy[pose]) / self.template.m_per_px[
                pose
            ]
            # image up = world +x, image left = world +y (envs.scene.grid_xy)
            rows, cols = centre - d[:, 0], centre - d[:, 1]
            r, c = np.mgrid[0:size, 0:size]
            dist = (r[..., None] - rows) ** 2 + (c[..., None] - cols) ** 2
            self._nearest[pose] = np.argmin(dist, axis=-1)
        return self._nearest[pose]


def _cells(mask: int) -> list[int]:
    """The cells of a bit mask."""
    return [c for c in range(mask.bit_length()) if mask >> c & 1]


def lookalike_shapes(config: SearchConfig, target: int) -> list[str]:
    """The shapes of the look-alikes that share target ``target``'s colour."""
    return [shape for shape, colour in config.distractors if colour == COLOURS[target]]


def size_order(masses: dict[int, float], shapes: list[str]) -> list[int]:
    """Cells most likely the cube first, by mass alone: the largest first when every
    look-alike of the colour is smaller than a cube, the smallest first when every one is
    larger; by cell index when they differ or there are none (size says nothing)."""
    cells = sorted(masses)
    if shapes and all(SMALLER_THAN_A_CUBE[s] for s in shapes):
        return sorted(cells, key=lambda c: -masses[c])
    if shapes and not any(SMALLER_THAN_A_CUBE[s] for s in shapes):
        return sorted(cells, key=lambda c: masses[c])
    return cells


class SizeRule:
    """The one-line rule from above: widest high view, then the candidates by size (``Policy``)."""

    name = "size-rule"

    def __init__(self, config: SearchConfig) -> None:
        if config.high_grid == 0:
            raise UserError("the size rule needs high poses (a level such as zoom)")
        self.config = config
        self.reader = ViewReader(config)
        self.cells_xy = grid_xy(config)
        high = range(config.num_cells, config.num_poses)
        self.opening = max(high, key=lambda p: (int(self.reader.covers[p].sum()), -p))
        self.reset(0, np.zeros((config.image_size,) * 2 + (3,), np.uint8))

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self.target = int(target)
        self.reader.reset(self.target, preferred)
        self.shapes = lookalike_shapes(self.config, self.target)
        self.plan: list[int] = []
        self.visited: set[int] = set()

    def act(self, obs: dict[str, np.ndarray]) -> int:
        pose = int(obs["pose_index"])
        if pose == self.config.num_poses:
            return self.opening
        self.visited.add(pose)
        if pose == self.opening:
            self.plan = size_order(self.reader.cell_sizes(obs["image"], pose), self.shapes)
        for cell in self.plan:
            if cell not in self.visited:
                return cell
        # every candidate visited (a missed object): the nearest low pose not yet visited
        left = [p for p in range(self.config.num_cells) if p not in self.visited]
        left = left or list(range(self.config.num_cells))
        here = self.reader.template.poses_xy[pose]
        return min(left, key=lambda p: (float(np.linalg.norm(self.cells_xy[p] - here)), p))


# ---------------------------------------------------------------------- calibrated reading
Key = tuple[int, bool, int, int]
"""(target colour, high pose, smaller offset, larger offset): one calibration class."""


@dataclass(frozen=True)
class Calibration:
    """Feature means and spreads (``ViewReader.cell_features``) of a cube and of a
    same-colour look-alike, per class."""

    cube: dict[Key, tuple[np.ndarray, np.ndarray]]
    lookalike: dict[Key, tuple[np.ndarray, np.ndarray]]

    def log_ratio(self, key: Key, features: np.ndarray) -> float:
        """log p(features | cube) - log p(features | look-alike), independent Gaussians (a
        NaN feature is left out); a class seen too rarely falls back to its target colour
        and pose height pooled over offsets."""
        out = 0.0
        known = ~np.isnan(features)
        for table, sign in ((self.cube, 1.0), (self.lookalike, -1.0)):
            mean, sd = table.get(key) or table[(key[0], key[1], -1, -1)]
            z = (features - mean) / sd
            out += sign * float(np.sum((-0.5 * z**2 - np.log(sd))[known & ~np.isnan(z)]))
        return out


SURE_LOG_RATIO = 1.5
"""Log likelihood ratio beyond which a same-colour object is judged cube or look-alike
from a view; nearer 0 it stays a candidate until a view settles it."""
MIN_SPREAD = 0.03
"""Smallest spread a feature gets in a class (a class of a few samples is not that sure)."""
MIN_SAMPLES = 5
"""Fewer samples than this and a class uses its pooled fallback."""


def calibrate(
    config: SearchConfig,
    scenes: list[SceneSpec],
    images: np.ndarray,
    preferred: np.ndarray,
) -> Calibration:
    """Fit ``Calibration`` from real renders: ``images[s, pose]`` of scene ``scenes[s]``
    (a view bank's), ``preferred`` its three preferred images. The scenes' own object
    cells say which mass is the cube's, which a look-alike's."""
    reader = ViewReader(config)
    colours = object_colours(config)
    samples: dict[bool, defaultdict[Key, list[np.ndarray]]] = {
        True: defaultdict(list),
        False: defaultdict(list),
    }
    for target in range(len(COLOURS)):
        reader.reset(target, preferred[target])
        for s, scene in enumerate(scenes):
            cells = object_cells(scene, config)
            same = {
                int(cells[k]): k == target for k, c in enumerate(colours) if c == colours[target]
            }
            for pose in range(config.num_poses):
                for cell, features in reader.cell_features(images[s, pose], pose).items():
                    if cell not in same:
                        continue
                    high, low, far = offset_class(config, pose, cell)
                    for key in ((target, high, low, far), (target, high, -1, -1)):
                        samples[same[cell]][key].append(features)

    def fit(
        table: defaultdict[Key, list[np.ndarray]],
    ) -> dict[Key, tuple[np.ndarray, np.ndarray]]:
        return {
            key: (np.nanmean(v, axis=0), np.maximum(np.nanstd(v, axis=0), MIN_SPREAD))
            for key, v in table.items()
            if len(v) >= MIN_SAMPLES or key[2] == -1
        }

    return Calibration(fit(samples[True]), fit(samples[False]))


class SightedBayes:
    """``bayes``'s plan on perception read from the pixels (``Policy``; module docstring)."""

    name = "sighted-bayes"

    def __init__(
        self,
        config: SearchConfig,
        calibration: Calibration,
        horizon: int | None = None,
        planners: Mapping[int, BayesPlanner] | None = None,
    ) -> None:
        """``planners``: one per target colour, e.g. a ``BayesSearch``'s (sharing its
        memoised values); by default fresh ones at ``horizon``."""
        self.config = config
        self.calibration = calibration
        self.reader = ViewReader(config)
        self.planners = planners or planners_by_target(config, horizon)
        self.reset(0, np.zeros((config.image_size,) * 2 + (3,), np.uint8))

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self.target = int(target)
        self.reader.reset(self.target, preferred)
        self.planner = self.planners[self.target]
        self.unseen = (1 << self.config.num_cells) - 1
        self.known = 0
        self.resolved = 0
        self.goal: int | None = None
        self.not_goal: set[int] = set()
        """Cells shown not to be the goal: every low pose visited (the episode went on)."""
        self.lookalikes: set[int] = set()
        """Cells that hold a same-colour look-alike for sure: seen from above them."""
        self.doubted: dict[int, float] = {}
        """Cells judged to hold a look-alike, with the likelihood ratio that said so: where to
        look when the judgements cannot all be right."""

    def judge(
        self, features: dict[int, np.ndarray], pose: int
    ) -> tuple[int | None, dict[int, float]]:
        """(the cell judged the cube or None, {other same-colour cell: its log ratio}).

        A cell shown not to be the goal holds a look-alike for sure. When every look-alike
        is accounted for that way, or the view shows as many same-colour objects as the
        scene holds, one of the others is the cube: the most cube-like. Otherwise the
        most cube-like is the cube only if its log ratio exceeds ``SURE_LOG_RATIO``.
        """
        self.lookalikes |= {c for c in self.not_goal if c in features}
        ratio = {  # without look-alikes of its colour every such object is the cube
            c: self.calibration.log_ratio(
                (self.target, *offset_class(self.config, pose, c)), features[c]
            )
            if self.planner.m > 1
            else 0.0
            for c in features
        }
        cells = [c for c in features if c not in self.lookalikes]
        best = max(cells, key=lambda c: (ratio[c], -c), default=None)
        must = len(self.lookalikes) >= self.planner.m - 1 or len(features) >= self.planner.m
        if best is not None and (must or ratio[best] > SURE_LOG_RATIO):
            return best, {c: ratio[c] for c in features if c != best}
        return None, ratio

    def act(self, obs: dict[str, np.ndarray]) -> int:
        pose = int(obs["pose_index"])
        if pose < self.config.num_poses:
            if not self.config.is_high(pose):
                self.not_goal.add(pose)
                self.doubted.pop(pose, None)
            if self.goal == pose:  # judged the cube, and the episode went on: it was not
                self.goal = None
            self._observe(obs["image"], pose)
        if self.goal is not None:
            return self.goal
        return self._plan()

    def _observe(self, image: np.ndarray, pose: int) -> None:
        mask = self.planner.masks[pose]
        cube, lookalikes = self.judge(self.reader.cell_features(image, pose), pose)
        if cube is not None:
            self.goal = cube
            return
        fresh = mask & (self.unseen | self.known)
        unsure = 0
        for cell, ratio in lookalikes.items():
            if cell not in self.lookalikes:
                self.doubted[cell] = max(ratio, self.doubted.get(cell, -np.inf))
                if ratio > -SURE_LOG_RATIO:  # either: a candidate, as if seen colour only
                    unsure |= 1 << cell
                    continue
            if fresh >> cell & 1:
                self.resolved += 1
        if self.resolved > self.planner.m - 1:
            # more look-alikes than the scene holds: one of them is the cube, the likeliest
            self.resolved = self.planner.m - 1
            if self.doubted:
                self.goal = max(self.doubted, key=lambda c: (self.doubted[c], -c))
        self.unseen &= ~mask
        self.known = (self.known & ~mask) | unsure

    def _plan(self) -> int:
        """The planner's pose. A candidate its views leave unsure is settled by going to it
        (its own view ends the episode or shows a look-alike) when the planner would look
        from a pose already taken; where misjudgements left no candidate, the doubted cell
        most like the cube, else the lowest low pose not yet shown not to be the goal."""
        r = self.planner.m - self.known.bit_count() - self.resolved
        if (self.unseen or self.known) and r >= 0 and self.known.bit_count() + r > 0:
            pose = self.planner.best_pose(self.unseen, self.known, self.resolved)
            if pose not in self.not_goal or not self.known:
                return pose
            return max(_cells(self.known), key=lambda c: (self.doubted.get(c, 0.0), -c))
        if self.doubted:
            return max(self.doubted, key=lambda c: (self.doubted[c], -c))
        left = [p for p in range(self.config.num_cells) if p not in self.not_goal]
        return min(left or range(self.config.num_cells))
