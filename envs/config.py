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

COLOURS: tuple[str, ...] = ("red", "green", "blue")
"""Cube colours, in the order used by every index (target 0 is red)."""

COLOUR_RGBA: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.05, 0.05, 1.0),
    "green": (0.05, 0.70, 0.05, 1.0),
    "blue": (0.05, 0.10, 0.85, 1.0),
}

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

    def __post_init__(self) -> None:
        for name in ("grid_rows", "grid_cols", "image_size", "max_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ValueError(f"SearchConfig.{name} must be an integer, got {value!r}")
        for name in ("spacing_m", "height_m", "fov_rad", "cube_half_size_m", "cell_jitter_m"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not np.isfinite(value)
            ):
                raise ValueError(f"SearchConfig.{name} must be a finite number, got {value!r}")
        if self.grid_rows < 1 or self.grid_cols < 1:
            raise ValueError(
                f"SearchConfig grid must be at least 1 x 1, got {self.grid_rows} x {self.grid_cols}"
            )
        if self.spacing_m <= 0:
            raise ValueError(f"SearchConfig.spacing_m must be > 0 metres, got {self.spacing_m}")
        if self.height_m <= 0:
            raise ValueError(f"SearchConfig.height_m must be > 0 metres, got {self.height_m}")
        if self.image_size < 8:
            raise ValueError(f"SearchConfig.image_size must be >= 8 pixels, got {self.image_size}")
        if not 0.1 < self.fov_rad < 3.0:
            raise ValueError(f"SearchConfig.fov_rad must lie in (0.1, 3.0), got {self.fov_rad}")
        if not 0 < self.cube_half_size_m < self.height_m / 2:
            raise ValueError(
                "SearchConfig.cube_half_size_m must lie in (0, height_m / 2) so the cube stands "
                f"on the table below the camera, got {self.cube_half_size_m}"
            )
        if not 0 <= self.cell_jitter_m < self.spacing_m / 2:
            raise ValueError(
                "SearchConfig.cell_jitter_m must lie in [0, spacing_m / 2) so a cube stays in its "
                f"cell, got {self.cell_jitter_m}"
            )
        if self.placement not in ("cell", "uniform"):
            raise ValueError(
                f"SearchConfig.placement must be 'cell' or 'uniform', got {self.placement!r}"
            )
        if self.placement == "cell" and self.grid_rows * self.grid_cols < len(COLOURS):
            raise ValueError("SearchConfig: 'cell' placement needs at least one grid cell per cube")
        if self.max_steps < 1:
            raise ValueError(f"SearchConfig.max_steps must be >= 1, got {self.max_steps}")
        _check_vector("workspace_center_xy", self.workspace_center_xy, 2, None)
        _check_vector("table_rgb", self.table_rgb, 3, (0.0, 1.0))

    @property
    def num_poses(self) -> int:
        """Number of candidate poses, the size of the action space."""
        return self.grid_rows * self.grid_cols

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SearchConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown SearchConfig fields: {sorted(unknown)}")
        fixed: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**fixed)

    def fingerprint(self) -> str:
        """Short hash of everything that changes a rendered view (and the task version)."""
        payload = json.dumps({"task_version": TASK_VERSION, **self.to_dict()}, sort_keys=True)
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
        raise ValueError(f"SearchConfig.{name} must be {length} numbers, got {value!r}") from None
    if array.shape != (length,) or not np.isfinite(array).all():
        raise ValueError(f"SearchConfig.{name} must be {length} finite numbers, got {value!r}")
    if bounds is not None and not ((array >= bounds[0]) & (array <= bounds[1])).all():
        raise ValueError(
            f"SearchConfig.{name} values must lie in [{bounds[0]}, {bounds[1]}], got {value!r}"
        )


def colour_index(colour: str | int) -> int:
    """Index of a colour given by name or index; raises a clear error otherwise."""
    if isinstance(colour, str):
        if colour not in COLOURS:
            raise ValueError(f"unknown colour {colour!r}; expected one of {list(COLOURS)}")
        return COLOURS.index(colour)
    if isinstance(colour, bool) or int(colour) != colour or not 0 <= int(colour) < len(COLOURS):
        raise ValueError(f"unknown colour index {colour!r}; expected 0..{len(COLOURS) - 1}")
    return int(colour)
