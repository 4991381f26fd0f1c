"""The training recipes, typed: one per (agent, level), read from ``analysis/recipes.toml``
and validated on load (pydantic: an unknown key, agent, level or split is one clear error).

A recipe names the banks it trains on by split (``banks = { "--train-bank" = "train" }``);
``Recipe.argv`` resolves each to the level's file (``envs.levels.bank_path``), so the recipe
holds no path that could drift from where ``python -m envs.view_bank`` writes. pydantic
rather than hand-written checks: a wrong type, a missing field or a misspelt key is named
with its place in the file, and a new field is one line.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from envs.errors import UserError
from envs.levels import LEVELS, Level, bank_path
from envs.splits import SPLITS

__all__ = ["RECIPES", "Recipe", "load_recipes"]

RECIPES = Path(__file__).with_name("recipes.toml")

Flag = Annotated[str, Field(pattern=r"^--[a-z][a-z0-9-]*$")]


class Recipe(BaseModel):
    """How one learned agent is trained on one level."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    command: list[str] = Field(min_length=1)
    """``python -m <command...>``, without the seed, the runs folder and the banks."""
    runs_dir_flag: Flag
    """The command's option for the parent of its run folder."""
    banks: dict[Flag, str] = {}
    """Option -> split: the level's bank of that split is passed with the option."""
    export_flag: Flag | None = None
    """The command writes the checkpoint itself with ``<flag> STEM`` (``aif.train``)."""
    export_command: list[str] | None = None
    """Otherwise this command exports it: ``<export_command> --run RUN --to STEM``."""

    @model_validator(mode="after")
    def _one_export_and_known_splits(self) -> Recipe:
        if (self.export_flag is None) == (self.export_command is None):
            raise ValueError("give exactly one of export_flag and export_command")
        unknown = sorted(set(self.banks.values()) - set(SPLITS))
        if unknown:
            raise ValueError(f"unknown splits {unknown}; splits are {list(SPLITS)}")
        return self

    def bank_files(self, level: Level) -> list[Path]:
        """The level's banks this recipe trains on."""
        return [bank_path(level.name, split) for split in self.banks.values()]

    def argv(self, level: Level) -> list[str]:
        """The command with its banks resolved on ``level``."""
        flags = [
            a
            for flag, split in self.banks.items()
            for a in (flag, str(bank_path(level.name, split)))
        ]
        return [*self.command, *flags]


def load_recipes(path: Path = RECIPES) -> dict[str, dict[Level, Recipe]]:
    """``{agent: {level: recipe}}`` of the recipes file, every entry validated; agents are
    checked against the registry by the caller (``analysis.sweep_train``, tests/test_recipes.py)."""
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise UserError(f"cannot read training recipes {path}: {exc}") from exc
    recipes: dict[str, dict[Level, Recipe]] = {}
    for agent, levels in raw.items():
        if not isinstance(levels, dict):
            raise UserError(f"{path}: [{agent}] must be a table of levels")
        for name, entry in levels.items():
            if name not in LEVELS:
                raise UserError(
                    f"{path}: [{agent}.{name}] names no level; levels are {list(LEVELS)}"
                )
            try:
                recipe = Recipe.model_validate(entry)
            except ValidationError as exc:
                first = exc.errors()[0]
                where = ".".join(str(p) for p in first["loc"]) or "entry"
                raise UserError(f"{path}: [{agent}.{name}] {where}: {first['msg']}") from None
            recipes.setdefault(agent, {})[LEVELS[name]] = recipe
    return recipes
