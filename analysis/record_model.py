"""A result record as validated data: what a record from anyone must be before it joins a
table (issue #45).

``analysis.report`` merges records from people the suite does not control, so a record
is untrusted input. pydantic checks its types strictly (``"False"`` is not a boolean,
``NaN`` and ``1.5`` are not steps, ``true`` is not a seed) and its shape (no field missing
or extra, episode columns of one length); ``check_episodes`` then applies the task's own
rules to every episode under the record's level, the same rules a resumed run's rows obey
(``analysis.episodes.parse_row``): poses within the level's pose count, steps the number
of poses and at most the step limit, the target and goal the scene's own, success exactly
when the last pose is the goal (and its only visit), a failure at the step limit, and
distinct scenes. A refusal is one line naming the file, the field and, for an episode,
its scene.

pydantic rather than hand-written checks: strict types, unknown-field refusal and the
path of the failing field come with it, and the model is the record's schema in one
place (``RecordModel.model_json_schema()``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import ErrorDetails

from analysis.episodes import parse_row
from envs.errors import UserError
from envs.levels import LEVELS

__all__ = ["EpisodeColumns", "RecordModel", "check_episodes", "validate_record"]

Seed = Annotated[int, Field(ge=0, le=2**32 - 1)]
Text = Annotated[str, Field(max_length=10_000)]


class EpisodeColumns(BaseModel):
    """The episodes, one list per field, one entry per episode."""

    model_config = ConfigDict(strict=True, extra="forbid")

    scene_seed: list[Seed]
    target: list[Annotated[int, Field(ge=0, le=2)]]
    steps: list[Annotated[int, Field(ge=1)]]
    success: list[bool]
    poses: list[Annotated[str, Field(pattern=r"^\d+( \d+)*$", max_length=1_000)]]
    travel_m: list[Annotated[float, Field(ge=0, allow_inf_nan=False)]]
    goal_index: list[Annotated[int, Field(ge=0)]]
    expected_regret: list[Annotated[float, Field(allow_inf_nan=False)]]

    @model_validator(mode="after")
    def _one_length(self) -> EpisodeColumns:
        lengths = {name: len(getattr(self, name)) for name in type(self).model_fields}
        if len(set(lengths.values())) != 1 or not lengths["scene_seed"]:
            raise UserError(f"episode columns of unequal or zero length {lengths}")
        if len(set(self.scene_seed)) != len(self.scene_seed):
            raise UserError("a scene appears twice")
        return self


class RecordModel(BaseModel):
    """Every field of ``analysis.records.ResultRecord``, typed strictly."""

    model_config = ConfigDict(strict=True, extra="forbid")

    schema_: int = Field(alias="schema")
    level: Text
    level_fingerprint: Text
    scenes: Text
    scene_source: dict[Text, Text]
    agent: Annotated[str, Field(min_length=1, max_length=200)]
    source: Text
    told: list[Text]
    written_in: list[Text]
    dev_tuned: Text
    privileged: bool
    policy_seed: Seed
    training_seed: Seed
    checkpoint_sha256: dict[Text, Text]
    overrides: dict[Text, Text]
    suite_version: Text
    commit: Text
    machine: Text
    made: Text
    episodes: EpisodeColumns

    @model_validator(mode="after")
    def _known_level(self) -> RecordModel:
        if self.level not in LEVELS:
            raise UserError(f"unknown level {self.level!r}; levels: {list(LEVELS)}")
        return self


def _location(error: ErrorDetails) -> str:
    where = ".".join(str(part) for part in error["loc"] if part != "schema_")
    return where or "record"


def validate_record(data: Any, path: Path) -> RecordModel:
    """``data`` (a parsed JSON record) as a ``RecordModel``, its episodes checked by the
    task's rules; a ``RecordError``-style ``UserError`` naming the file and field otherwise."""
    try:
        model = RecordModel.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise UserError(
            f"{path}: field {_location(first)}: {first['msg']} "
            f"({len(exc.errors())} problem(s) in all)"
        ) from None
    check_episodes(model, path)
    return model


def check_episodes(model: RecordModel, path: Path) -> None:
    """Every episode of ``model`` under the task's rules of its level (``parse_row``)."""
    config = LEVELS[model.level].config
    columns = model.episodes
    for i, scene in enumerate(columns.scene_seed):
        row = dict(
            agent=model.agent,
            scene_seed=str(scene),
            target=str(columns.target[i]),
            steps=str(columns.steps[i]),
            success=str(columns.success[i]),
            poses=columns.poses[i],
            travel_m=repr(columns.travel_m[i]),
            decision_s="0",
            goal_index=str(columns.goal_index[i]),
        )
        try:
            parse_row(row, config)
        except ValueError as exc:
            raise UserError(f"{path}: episode of scene {scene}: {exc}") from None
        if not math.isfinite(columns.expected_regret[i]):  # pydantic refuses it; kept explicit
            raise UserError(f"{path}: episode of scene {scene}: expected_regret not finite")
