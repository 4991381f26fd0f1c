"""Episode rows as the comparison and the sweep store them, and their check on resume.

A resumed run keeps the rows already on disk, so a row that was edited, torn, doubled
or written by something else would silently change a table. Every row therefore
carries ``row_sha256``, a checksum of its other fields in a canonical text form, and
``check_episodes`` refuses, with one line naming the file and the row, any kept row
that does not parse, breaks the task's rules (``steps`` is the number of poses,
``success`` means the last pose is the goal and the only visit to it, a failure ran to
the step limit, the target and goal are the scene's own) or does not match its checksum.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from envs.config import COLOURS, SearchConfig
from envs.errors import UserError
from envs.io import sha256_bytes
from envs.scene import sample_scene
from envs.splits import target_for

EPISODE_FIELDS = [
    "agent",
    "scene_seed",
    "target",
    "steps",
    "success",
    "poses",
    "travel_m",
    "decision_s",
    "goal_index",
]
"""What one episode is: ``analysis.compare``'s row without its checksum."""
CHECKSUM_COLUMN = "row_sha256"
EPISODE_COLUMNS = [*EPISODE_FIELDS, CHECKSUM_COLUMN]
"""The columns of ``episodes.csv``."""
SWEEP_FIELDS = ["level", "training_seed", *EPISODE_FIELDS]
SWEEP_COLUMNS = [*SWEEP_FIELDS, CHECKSUM_COLUMN]
"""The columns of a sweep shard: the level and training seed first."""


def _canonical(name: str, value: Any) -> str:
    """A field as the text its checksum covers, the same before and after a CSV round trip."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if name in ("travel_m", "decision_s"):
        return f"{float(value):.6f}"
    if name == "success":
        return "1" if bool(value) else "0"
    if name in ("scene_seed", "target", "steps", "goal_index", "training_seed"):
        return str(int(value))
    return str(value)


def row_checksum(row: Mapping[str, Any], fields: Sequence[str]) -> str:
    """SHA-256 (16 hex digits) of ``fields`` of ``row`` in canonical form."""
    text = "\x1f".join(f"{name}={_canonical(name, row[name])}" for name in fields)
    return sha256_bytes(text.encode())[:16]


def with_checksum(row: dict[str, Any], fields: Sequence[str]) -> dict[str, Any]:
    """``row`` with its ``row_sha256`` added."""
    return {**row, CHECKSUM_COLUMN: row_checksum(row, fields)}


class EpisodeFileError(UserError):
    """A results file whose rows cannot be trusted on resume."""


def read_episode_file(path: Path, columns: Sequence[str]) -> pd.DataFrame:
    """Read a results CSV of exactly ``columns`` (as text, so no field is coerced silently)."""
    try:
        df = pd.read_csv(path, dtype=str, keep_default_na=False)
    except Exception as exc:
        raise EpisodeFileError(f"{path} is damaged ({exc}); move it away to start afresh") from exc
    if list(df.columns) != list(columns):
        missing = sorted(set(columns) - set(df.columns))
        foreign = sorted(set(df.columns) - set(columns))
        raise EpisodeFileError(
            f"{path} has other columns than this code writes (missing {missing}, foreign "
            f"{foreign}); move it away to start afresh"
        )
    return df


def _int(text: str, name: str, low: int | None = None, high: int | None = None) -> int:
    value = int(text)  # refuses '', '3.5', 'nan'
    if (low is not None and value < low) or (high is not None and value > high):
        raise UserError(f"{name} {value} outside [{low}, {high}]")
    return value


def _float(text: str, name: str) -> float:
    value = float(text)
    if not math.isfinite(value) or value < 0:
        raise UserError(f"{name} {text!r} is not a finite number >= 0")
    return value


def parse_row(row: Mapping[str, str], config: SearchConfig) -> dict[str, Any]:
    """One stored row's fields as values, checked against the task's rules for ``config``.

    Raises ``ValueError`` saying which rule the row breaks.
    """
    n = config.num_poses
    if not row["agent"]:
        raise UserError("agent is empty")
    values: dict[str, Any] = dict(agent=row["agent"])
    values["scene_seed"] = _int(row["scene_seed"], "scene_seed", 0)
    values["target"] = _int(row["target"], "target", 0, len(COLOURS) - 1)
    values["steps"] = _int(row["steps"], "steps", 1, config.max_steps)
    if row["success"] not in ("True", "False"):
        raise UserError(f"success {row['success']!r} is not True or False")
    values["success"] = row["success"] == "True"
    poses = [_int(p, "pose", 0, n - 1) for p in row["poses"].split()]
    values["poses"] = row["poses"]
    values["travel_m"] = _float(row["travel_m"], "travel_m")
    values["decision_s"] = _float(row["decision_s"], "decision_s")
    goal = values["goal_index"] = _int(row["goal_index"], "goal_index", 0, n - 1)
    if values["steps"] != len(poses):
        raise UserError(f"steps {values['steps']} but {len(poses)} poses")
    if values["target"] != target_for(values["scene_seed"]):
        raise UserError(
            f"target {values['target']} is not scene {values['scene_seed']}'s "
            f"({target_for(values['scene_seed'])})"
        )
    scene_goal = int(sample_scene(values["scene_seed"], config).goal_index[values["target"]])
    if goal != scene_goal:
        raise UserError(f"goal {goal} is not scene {values['scene_seed']}'s ({scene_goal})")
    reached = goal in poses
    if values["success"] != (poses[-1] == goal) or (
        reached and poses.index(goal) != len(poses) - 1
    ):
        raise UserError(f"success {values['success']} disagrees with goal {goal} and the poses")
    if not values["success"] and len(poses) != config.max_steps:
        raise UserError(f"a failure of {len(poses)} steps, short of the limit {config.max_steps}")
    for name in ("level", "training_seed"):
        if name in row:
            values[name] = row[name]
    if "training_seed" in values:
        values["training_seed"] = (
            None if values["training_seed"] == "" else _int(values["training_seed"], "seed", 0)
        )
    return values


def check_episodes(
    df: pd.DataFrame,
    path: Path,
    fields: Sequence[str],
    key: Sequence[str],
    config_for: Callable[[Mapping[str, str]], SearchConfig],
) -> pd.DataFrame:
    """Check every row of ``df`` (read as text from ``path``) and return it typed.

    Each row must parse, obey the task's rules under ``config_for(row)``, match its
    ``row_sha256`` over ``fields``, and be the only row of its ``key``. The first row
    that does not is refused in one line naming the file and the row (1 = first data row).
    """
    rows: list[dict[str, Any]] = []
    seen: dict[tuple[Any, ...], int] = {}
    for number, raw in enumerate(df.to_dict("records"), start=1):
        where = f"{path} row {number}"
        try:
            values = parse_row(raw, config_for(raw))
        except (ValueError, KeyError) as exc:
            raise EpisodeFileError(
                f"{where} is not a valid episode ({exc}); move the file away "
                "or delete that row to rerun it"
            ) from None
        if raw[CHECKSUM_COLUMN] != row_checksum(values, fields):
            raise EpisodeFileError(
                f"{where} does not match its checksum (edited or torn); move the file away "
                "or delete that row to rerun it"
            )
        ident = tuple(values[k] for k in key)
        if ident in seen:
            raise EpisodeFileError(
                f"{where} repeats the episode of row {seen[ident]} "
                f"({', '.join(f'{k}={v}' for k, v in zip(key, ident, strict=True))}); "
                "delete one of them"
            )
        seen[ident] = number
        rows.append({**values, CHECKSUM_COLUMN: raw[CHECKSUM_COLUMN]})
    typed = pd.DataFrame(rows, columns=list(df.columns))
    if "training_seed" in typed:
        typed["training_seed"] = typed["training_seed"].astype("Int64")
    return typed
