"""The task levels: named, complete task configurations, one gymnasium id each.

``paper`` is the paper's task, unchanged (``PandaActiveSearch-v1``). The others make
the search harder in one way each, keeping the observation and action conventions,
the splits (same seed ranges) and the success rule (reach the low pose above the
target cube):

- ``lookalike`` (``PandaActiveSearch-Lookalike-v1``): the paper's grid and camera, and
  besides the three target cubes six look-alikes, each on its own cell: a red sphere,
  a green cylinder and a blue tile (a target's colour, not its shape) and an orange,
  a teal and a purple cube (a nearby hue). Reaching a look-alike is not success.
- ``large`` (``PandaActiveSearch-Large-v1``): a 7 x 7 grid. At 0.1 m spacing the grid's
  far corners would lie 0.3 m from its centre, beyond the hand camera's straight-down
  reach, so spacing, camera height and object size are all scaled by 0.7 (0.07 m,
  0.154 m, 3.5 cm cubes): each view still shows the 3 x 3 cells around its pose. Five
  look-alikes (red sphere, green cylinder, blue tile, orange and teal cubes).
- ``zoom`` (``PandaActiveSearch-Zoom-v1``): the look-alike scene and the 25 low poses,
  plus a 3 x 3 grid of high poses at 0.37 m (1.7 times the height; at 0.44 m the cells
  0.3 m away would straddle the view's edge) whose views show 16 to 25 cells but at
  16 x 16 pixels: colour and size show, the outline does not (the size tells each
  target cube from its same-colour look-alike: docs/levels.md, "What a view shows"). One
  look from above, then the step to the cube, beats any low-only search.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from envs.config import SearchConfig
from envs.errors import UserError

LOOKALIKES: tuple[tuple[str, str], ...] = (
    ("sphere", "red"),
    ("cylinder", "green"),
    ("tile", "blue"),
    ("cube", "orange"),
    ("cube", "teal"),
    ("cube", "purple"),
)
"""Same colour as a target but another shape, then a nearby hue on a cube."""


@dataclass(frozen=True)
class Level:
    """One task level."""

    name: str
    """Short name (``--level``), also the results and checkpoint folder name."""
    env_id: str
    """Its gymnasium id."""
    config: SearchConfig
    """The full task configuration."""
    summary: str
    """What makes it hard, in a line."""
    bayes_horizon: int | None = None
    """Lookahead of the ``bayes`` reference agent's plan: None is exact dynamic
    programming; a number is depth-limited expectimax with a greedy leaf (its decisions
    are scored against the exact plan all the same: ``analysis.regret``)."""
    folder: str | None = None
    """Its subfolder under ``data/banks``, ``results`` and each checkpoint folder (None: its
    name; "" for the paper level, whose files predate the levels)."""
    bank_files: tuple[tuple[str, str], ...] = ()
    """(split, file name) where a view bank is not ``<split>.npz``."""
    golden_file: str | None = None
    """Its golden step counts under ``tests/golden`` (None: ``<name>_validation_steps.json``)."""
    regret_goal_steps: float | None = None
    """Issue #25's expected-regret goal in steps (None: a tenth of ``bayes``'s expected steps)."""
    paper_figures: bool = False
    """Whether the paper's reported steps (Section 4.2) are of this task: tables show them."""

    @property
    def subfolder(self) -> str:
        """``folder``, or its name."""
        return self.name if self.folder is None else self.folder

    @property
    def golden(self) -> str:
        """The golden file's name."""
        return self.golden_file or f"{self.name}_validation_steps.json"


LEVELS: dict[str, Level] = {
    level.name: level
    for level in (
        Level(
            "paper",
            "PandaActiveSearch-v1",
            SearchConfig(),
            "the paper's task",
            folder="",
            bank_files=(("train-large", "train_large.npz"),),
            golden_file="validation_steps.json",
            regret_goal_steps=0.10,
            paper_figures=True,
        ),
        Level(
            "lookalike",
            "PandaActiveSearch-Lookalike-v1",
            SearchConfig(distractors=LOOKALIKES),
            "six look-alikes: target colours on other shapes, nearby hues on cubes",
        ),
        Level(
            "large",
            "PandaActiveSearch-Large-v1",
            SearchConfig(
                grid_rows=7,
                grid_cols=7,
                spacing_m=0.07,
                height_m=0.154,
                cube_half_size_m=0.0175,
                cell_jitter_m=0.007,
                distractors=LOOKALIKES[:5],
            ),
            "a 7 x 7 grid (geometry scaled by 0.7) with five look-alikes",
            bayes_horizon=2,
        ),
        Level(
            "zoom",
            "PandaActiveSearch-Zoom-v1",
            SearchConfig(distractors=LOOKALIKES, high_grid=3),
            "look-alikes, plus 9 high poses that see most of the table at 16 x 16 px",
        ),
    )
}
"""Every level, by name (the one level registry)."""


def get_level(name: str) -> Level:
    """The level called ``name``; a clear error naming the levels otherwise."""
    if name not in LEVELS:
        raise UserError(f"unknown level {name!r}; choose from {list(LEVELS)}")
    return LEVELS[name]


def level_of(config: SearchConfig) -> str | None:
    """The name of the level whose configuration is ``config``, or None."""
    return next((lv.name for lv in LEVELS.values() if lv.config == config), None)


def resolve_config(level: str, config: SearchConfig) -> SearchConfig:
    """The task configuration a command runs: its ``--level``'s, or explicit
    ``--search``/``--config`` flags on the level that is the default task (the paper's);
    refuses both at once."""
    chosen = get_level(level).config
    if chosen != SearchConfig():
        if config != SearchConfig():
            raise UserError(
                f"give --level {level} or explicit task configuration flags, not both "
                f"(they differ in {SearchConfig().differences(config)[:3]})"
            )
        return chosen
    return config


def bank_path(level: str, split: str) -> Path:
    """Where a level's view bank of ``split`` lives by default."""
    spec = get_level(level)
    name = dict(spec.bank_files).get(split, f"{split.replace(',', '_')}.npz")
    return Path("data/banks") / spec.subfolder / name


def results_dir(level: str, split: str = "validation") -> Path:
    """Where ``analysis.compare`` writes a level's table by default:
    ``results/<level folder>/<split>`` (``results/<split>`` on the paper level)."""
    return Path("results") / get_level(level).subfolder / split.replace(",", "_")


def task_id(config: SearchConfig) -> str:
    """The gymnasium id naming a configuration in run folders: its level's, or the paper
    task's id for a custom configuration (its fingerprint tells them apart)."""
    level = level_of(config)
    return LEVELS[level].env_id if level else LEVELS["paper"].env_id
