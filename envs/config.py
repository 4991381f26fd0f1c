"""Configuration of the active-search task: grid, camera, scene randomisation.

One frozen dataclass describes everything that changes what the camera sees. Its
``fingerprint`` names a configuration in view banks and checkpoints, so data made
with one configuration is never silently used with another.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from envs.errors import UserError

COLOURS: tuple[str, ...] = ("red", "green", "blue")
"""Cube colours, in the order used by every index (target 0 is red)."""

COLOUR_RGBA: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.05, 0.05, 1.0),
    "green": (0.05, 0.70, 0.05, 1.0),
    "blue": (0.05, 0.10, 0.85, 1.0),
    # nearby hues of the look-alike levels: each is closest to one target colour
    "orange": (0.90, 0.40, 0.05, 1.0),
    "teal": (0.05, 0.60, 0.55, 1.0),
    "purple": (0.45, 0.10, 0.80, 1.0),
}
"""Colours objects may have: the three target colours, then the look-alike hues."""

SHAPES: tuple[str, ...] = ("cube", "sphere", "cylinder", "tile")
"""Object shapes: the targets are cubes; look-alikes may be any of these. A tile is a
flat square 1.6 cube widths wide and 0.3 high, so from above it looks larger."""

LATER_FIELDS: dict[str, Any] = {
    "distractors": (),
    "high_grid": 0,
    "high_height_m": 0.37,
    "high_spacing_m": 0.1,
    "high_view_px": 16,
}
"""Fields added with the task levels, left out of the fingerprint while at these defaults
so that the paper task's fingerprint (and every bank and checkpoint made for it) stands."""

TASK_VERSION = 1
"""Bumped whenever a change alters rendered views for the same configuration."""


@dataclass(frozen=True)
class SearchConfig:
    """What the camera sees and where it may look.

    Defaults follow the paper's Section 3 and the measurements in the foundation
    issue: a 5 x 5 grid, 0.1 m apart, camera 0.22 m above the table looking straight
    down with a 1.2 rad field of view, so one view covers about 3 x 3 grid cells.
    """

    grid_rows: int = 5
    """Number of candidate poses along x (away from the robot)."""
    grid_cols: int = 5
    """Number of candidate poses along y (to the robot's left)."""
    spacing_m: float = 0.1
    """Distance between neighbouring candidate poses, in metres."""
    height_m: float = 0.22
    """Height of the camera above the table top, in metres."""
    fov_rad: float = 1.2
    """Vertical (= horizontal, square images) field of view of the hand camera, radians."""
    image_size: int = 64
    """Width and height of the rendered RGB image, in pixels."""
    workspace_center_xy: tuple[float, float] = (-0.1, 0.0)
    """Centre of the grid in world xy, metres (robot base at x = -0.615 m)."""
    cube_half_size_m: float = 0.025
    """Half the edge length of each cube, metres (0.05 m cubes, about 11 px wide at the
    default view). With 0.04 m cubes (7 px) the generative model sat at the error of
    an image-blind predictor for 4,500 iterations; at 0.05 m it learns the cubes."""
    placement: Literal["cell", "uniform"] = "cell"
    """'cell': each cube on its own random grid cell, near its centre; 'uniform': anywhere."""
    cell_jitter_m: float = 0.01
    """Largest offset of a cube from its cell centre along x and y ('cell' placement), metres."""
    table_rgb: tuple[float, float, float] = (0.75, 0.75, 0.75)
    """Colour of the plain, matte table top (neutral grey so the cubes stand out)."""
    max_steps: int = 50
    """Episodes truncate after this many pose choices."""
    distractors: tuple[tuple[str, str], ...] = ()
    """Objects besides the three target cubes, as (shape, colour) of ``SHAPES`` and
    ``COLOUR_RGBA``; each stands on its own cell. Reaching one is not success."""
    high_grid: int = 0
    """Side of a square grid of high poses centred over the table (0: none). High poses
    come after the low ones in the action space and are never the goal."""
    high_height_m: float = 0.37
    """Height of the high poses above the table, metres. At 0.37 m a cell is in a high view
    or out of it whatever its object's jitter (at 0.44 m the cells 0.3 m away straddle the
    view's edge)."""
    high_spacing_m: float = 0.1
    """Distance between neighbouring high poses, metres."""
    high_view_px: int = 16
    """Resolution a high view is seen at: rendered at ``image_size``, averaged over square
    blocks down to this size and scaled back up, so colour and size show but the outline does
    not (measured on zoom: docs/levels.md, "What a view shows")."""

    def __post_init__(self) -> None:
        for name in ("grid_rows", "grid_cols", "image_size", "max_steps", "high_grid"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise UserError(f"SearchConfig.{name} must be an integer, got {value!r}")
        for name in (
            "spacing_m",
            "height_m",
            "fov_rad",
            "cube_half_size_m",
            "cell_jitter_m",
            "high_height_m",
            "high_spacing_m",
        ):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not np.isfinite(value)
            ):
                raise UserError(f"SearchConfig.{name} must be a finite number, got {value!r}")
        if self.grid_rows < 1 or self.grid_cols < 1:
            raise UserError(
                f"SearchConfig grid must be at least 1 x 1, got {self.grid_rows} x {self.grid_cols}"
            )
        if self.spacing_m <= 0:
            raise UserError(f"SearchConfig.spacing_m must be > 0 metres, got {self.spacing_m}")
        if self.height_m <= 0:
            raise UserError(f"SearchConfig.height_m must be > 0 metres, got {self.height_m}")
        if self.image_size < 8:
            raise UserError(f"SearchConfig.image_size must be >= 8 pixels, got {self.image_size}")
        if not 0.1 < self.fov_rad < 3.0:
            raise UserError(f"SearchConfig.fov_rad must lie in (0.1, 3.0), got {self.fov_rad}")
        if not 0 < self.cube_half_size_m < self.height_m / 2:
            raise UserError(
                "SearchConfig.cube_half_size_m must lie in (0, height_m / 2) so the cube stands "
                f"on the table below the camera, got {self.cube_half_size_m}"
            )
        if not 0 <= self.cell_jitter_m < self.spacing_m / 2:
            raise UserError(
                "SearchConfig.cell_jitter_m must lie in [0, spacing_m / 2) so a cube stays in its "
                f"cell, got {self.cell_jitter_m}"
            )
        if self.placement not in ("cell", "uniform"):
            raise UserError(
                f"SearchConfig.placement must be 'cell' or 'uniform', got {self.placement!r}"
            )
        if self.placement == "cell" and self.num_cells < self.num_objects:
            raise UserError(
                f"SearchConfig: 'cell' placement needs a cell per object ({self.num_objects} "
                f"objects, {self.num_cells} cells)"
            )
        self._check_levels_fields()
        if self.max_steps < 1:
            raise UserError(f"SearchConfig.max_steps must be >= 1, got {self.max_steps}")
        _check_vector("workspace_center_xy", self.workspace_center_xy, 2, None)
        _check_vector("table_rgb", self.table_rgb, 3, (0.0, 1.0))

    def _check_levels_fields(self) -> None:
        if self.high_grid == 0:
            # without high poses their height, spacing and resolution change nothing seen:
            # keep the defaults so that such configurations compare (and hash) equal
            for name in ("high_height_m", "high_spacing_m", "high_view_px"):
                object.__setattr__(self, name, LATER_FIELDS[name])
        if not isinstance(self.distractors, tuple) or not all(
            isinstance(d, tuple) and len(d) == 2 for d in self.distractors
        ):
            raise UserError(
                f"SearchConfig.distractors must be (shape, colour) pairs, got {self.distractors!r}"
            )
        for shape, colour in self.distractors:
            if shape not in SHAPES or colour not in COLOUR_RGBA:
                raise UserError(
                    f"SearchConfig.distractors: unknown ({shape!r}, {colour!r}); shapes "
                    f"{list(SHAPES)}, colours {list(COLOUR_RGBA)}"
                )
            if shape == "cube" and colour in COLOURS:
                raise UserError(
                    f"SearchConfig.distractors: a {colour} cube would be a second target"
                )
        if self.high_grid < 0:
            raise UserError(f"SearchConfig.high_grid must be >= 0, got {self.high_grid}")
        if self.high_grid and not self.height_m < self.high_height_m:
            raise UserError("SearchConfig.high_height_m must lie above height_m")
        if self.high_spacing_m <= 0:
            raise UserError(f"SearchConfig.high_spacing_m must be > 0, got {self.high_spacing_m}")
        if not 1 <= self.high_view_px <= self.image_size or self.image_size % self.high_view_px:
            raise UserError(
                f"SearchConfig.high_view_px must divide image_size {self.image_size}, "
                f"got {self.high_view_px}"
            )

    @property
    def num_cells(self) -> int:
        """Number of cells of the low grid (one low pose above each): where objects stand."""
        return self.grid_rows * self.grid_cols

    @property
    def num_poses(self) -> int:
        """Number of candidate poses, the size of the action space: the low poses (one
        per cell, indices ``0..num_cells - 1``) then the high ones."""
        return self.num_cells + self.high_grid**2

    @property
    def num_objects(self) -> int:
        """The three target cubes and the distractors."""
        return len(COLOURS) + len(self.distractors)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def is_high(self, pose_index: int) -> bool:
        """Whether a pose is one of the high poses."""
        return pose_index >= self.num_cells

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SearchConfig:
        """From ``to_dict`` or JSON output (``envs.runs.from_json``; unknown fields refused)."""
        from envs.runs import from_json

        return from_json(cls, data)

    def fingerprint(self) -> str:
        """Short hash of everything that changes a rendered view (and the task version)."""
        fields = {
            k: v for k, v in self.to_dict().items() if k not in LATER_FIELDS or v != LATER_FIELDS[k]
        }
        payload = json.dumps({"task_version": TASK_VERSION, **fields}, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    def require_same(
        self, found: SearchConfig, what: str, remedy: str, error: type[Exception] = ValueError
    ) -> None:
        """Refuse ``what`` (a model, bank, checkpoint) made for another configuration."""
        if found != self:
            raise error(
                f"{what} was made for another task configuration: "
                + "; ".join(self.differences(found))
                + f": {remedy}"
            )

    def differences(self, other: SearchConfig) -> list[str]:
        """Human-readable list of fields that differ, for error messages."""
        mine, theirs = self.to_dict(), other.to_dict()
        return [f"{k}: {theirs[k]!r} != {mine[k]!r}" for k in mine if mine[k] != theirs[k]]


def _check_vector(name: str, value: Any, length: int, bounds: tuple[float, float] | None) -> None:
    """Refuse a SearchConfig vector field of the wrong length, non-finite or out of bounds."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise UserError(f"SearchConfig.{name} must be {length} numbers, got {value!r}") from None
    if array.shape != (length,) or not np.isfinite(array).all():
        raise UserError(f"SearchConfig.{name} must be {length} finite numbers, got {value!r}")
    if bounds is not None and not ((array >= bounds[0]) & (array <= bounds[1])).all():
        raise UserError(
            f"SearchConfig.{name} values must lie in [{bounds[0]}, {bounds[1]}], got {value!r}"
        )


def colour_index(colour: str | int) -> int:
    """Index of a colour given by name or index; raises a clear error otherwise."""
    if isinstance(colour, str):
        if colour not in COLOURS:
            raise UserError(f"unknown colour {colour!r}; expected one of {list(COLOURS)}")
        return COLOURS.index(colour)
    if isinstance(colour, bool) or int(colour) != colour or not 0 <= int(colour) < len(COLOURS):
        raise UserError(f"unknown colour index {colour!r}; expected 0..{len(COLOURS) - 1}")
    return int(colour)
