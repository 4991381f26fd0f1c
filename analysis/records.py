"""Result records: one agent's episodes on one level, made to travel like leaderboard entries.

Every comparison writes ``records/<level>__<agent>.json`` beside its tables, and
``analysis.heldout`` writes the test split's under ``docs/results/records/``. A record is
self-contained: the suite's version and commit, the level and its fingerprint (everything
that changes a rendered view), the scenes' source, the agent's name, origin (``source``:
its module's hash or distribution, for agents from outside the suite) and what it is told
or has written into it, the seeds, the machine, and the episodes themselves (scene, steps,
success, poses), so any table can be recomputed from records alone.

``merge`` joins records from several people's runs (``python -m analysis.report``) and
refuses, naming the file: a record of another schema, one made under another fingerprint
of its level than this suite's (its scenes would not be these scenes), and two records
that disagree about the same episode.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from analysis.agents import AgentSpec
from analysis.record_model import validate_record
from envs.errors import UserError
from envs.io import atomic_write_text, file_part
from envs.levels import LEVELS, get_level
from envs.runs import git_commit, suite_version

__all__ = [
    "RECORD_SCHEMA",
    "RecordError",
    "ResultRecord",
    "make_record",
    "merge",
    "read_record",
    "record_files",
]

RECORD_SCHEMA = 1
EPISODE_KEYS = (
    "scene_seed",
    "target",
    "steps",
    "success",
    "poses",
    "travel_m",
    "goal_index",
    "expected_regret",
)
"""The episode columns a record carries (not the decision times: they are the machine's).
``expected_regret`` is derived from the poses (``analysis.regret``), kept so that a report
need not recompute it (seconds a scene on ``large``)."""


class RecordError(UserError):
    """A result record that cannot join a table."""


@dataclass(frozen=True)
class ResultRecord:
    """One agent's episodes on one level, with where they came from."""

    schema: int
    level: str
    level_fingerprint: str
    """``SearchConfig.fingerprint()`` of the level the episodes ran on."""
    scenes: str
    """The scene list as given (a split name, a range)."""
    scene_source: dict[str, str]
    """Where the views came from (``analysis.run_provenance.scene_source``)."""
    agent: str
    source: str
    """``suite`` for the suite's own agents; an outside agent's module hash or distribution."""
    told: list[str]
    written_in: list[str]
    dev_tuned: str
    privileged: bool
    policy_seed: int
    training_seed: int
    checkpoint_sha256: dict[str, str]
    """SHA-256 of each file of the checkpoint the agent loaded (empty: none)."""
    overrides: dict[str, str]
    """What the run replaced of the agent's own settings (``--model``, ``--ppo``,
    ``--num-samples``; empty: none)."""
    suite_version: str
    commit: str
    machine: str
    made: str
    episodes: dict[str, list[Any]]
    """Columnar: ``EPISODE_KEYS`` -> one value per episode."""

    def frame(self) -> pd.DataFrame:
        """The episodes as rows, with the agent's name and the level."""
        return pd.DataFrame(self.episodes).assign(agent=self.agent, level=self.level)


def make_record(
    spec: AgentSpec,
    level: str,
    episodes: pd.DataFrame,
    scenes: str,
    scene_source: dict[str, str],
    policy_seed: int,
    training_seed: int = 0,
    fingerprint: str | None = None,
    commit: str | None = None,
    checkpoint_sha256: dict[str, str] | None = None,
    overrides: dict[str, str] | None = None,
) -> ResultRecord:
    """The record of ``spec``'s ``episodes`` (rows of ``episodes.csv`` with an
    ``expected_regret`` column) on ``level``; ``commit``: the code that ran them (default:
    this checkout's)."""
    mine = episodes[episodes["agent"] == spec.name].sort_values("scene_seed")
    columns: dict[str, list[Any]] = {}
    for key in EPISODE_KEYS:
        values = mine[key].tolist()
        if key in ("scene_seed", "target", "steps", "goal_index"):
            values = [int(v) for v in values]
        elif key == "success":
            values = [str(v) in ("1", "True", "true") for v in values]
        elif key == "travel_m":
            values = [round(float(v), 6) for v in values]
        elif key == "expected_regret":  # unrounded (JSON floats round-trip): tables agree
            values = [float(v) for v in values]
        else:
            values = [str(v) for v in values]
        columns[key] = values
    return ResultRecord(
        schema=RECORD_SCHEMA,
        level=level,
        level_fingerprint=fingerprint or get_level(level).config.fingerprint(),
        scenes=scenes,
        scene_source=dict(scene_source),
        agent=spec.name,
        source=spec.source or "suite",
        told=[item.value for item in spec.told],
        written_in=[str(item) for item in spec.written_in],
        dev_tuned=spec.dev_tuned,
        privileged=spec.privileged,
        policy_seed=int(policy_seed),
        training_seed=int(training_seed),
        checkpoint_sha256=dict(checkpoint_sha256 or {}),
        overrides=dict(overrides or {}),
        suite_version=suite_version(),
        commit=commit or git_commit(),
        machine=f"{platform.machine()}, {platform.system()}, {os.cpu_count()} CPUs",
        made=time.strftime("%Y-%m-%d"),
        episodes=columns,
    )


def record_path(record: ResultRecord, folder: Path) -> Path:
    """Where ``write_record`` puts ``record`` in ``folder``."""
    seed = f"__train{record.training_seed}" if record.training_seed else ""
    seed += f"__policy{record.policy_seed}" if record.policy_seed else ""
    return folder / f"{record.level}__{file_part(record.agent)}{seed}.json"


def write_record(record: ResultRecord, folder: Path) -> Path:
    """Write ``record`` as ``<folder>/<level>__<agent>.json`` (atomically; another training
    seed than 0 adds ``__train<seed>``, another policy seed ``__policy<seed>``, so a run of
    several seeds keeps each one). The agent's name is written by ``envs.io.file_part``:
    distinct agents never share a file, and no name makes a folder."""
    path = record_path(record, folder)
    data = asdict(record)
    episodes = data.pop("episodes")
    head = json.dumps(data, indent=1)[:-2]  # one field a line; each episode column on one
    columns = ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in episodes.items())
    atomic_write_text(path, f'{head},\n "episodes": {{\n{columns}\n }}\n}}\n')
    return path


def read_record(path: Path) -> ResultRecord:
    """A record file, validated (``analysis.record_model``: strict types, ranges and the
    task's rules for every episode), refused in one line naming the file and the field."""
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise RecordError(f"{path}: not a result record ({exc})") from exc
    if not isinstance(data, dict) or data.get("schema") != RECORD_SCHEMA:
        found = data.get("schema") if isinstance(data, dict) else None
        raise RecordError(f"{path}: record schema {found!r}, this suite reads {RECORD_SCHEMA}")
    fields = set(ResultRecord.__dataclass_fields__)
    if set(data) != fields:
        raise RecordError(
            f"{path}: fields {sorted(set(data) ^ fields)} differ from a result record's"
        )
    try:
        validate_record(data, path)
    except UserError as exc:
        raise RecordError(str(exc)) from None
    return ResultRecord(**data)


def record_files(paths: Iterable[Path]) -> list[Path]:
    """The record files among ``paths``: a file as given, a folder's ``*.json`` sorted."""
    return [f for p in paths for f in (sorted(p.glob("*.json")) if p.is_dir() else [p])]


def claimed_name(record: ResultRecord, path: Path) -> ResultRecord:
    """A record under a built-in agent's name must be that agent's: of source ``suite``
    (refused otherwise: rename the outside agent), and on the checkpoint the suite ships
    for its level and training seed, with none of its settings overridden. One run on other
    files (``--model``, ``--ppo``, or a record that only says so, or a checkpoint this
    checkout lacks) joins the tables as ``<name> [own checkpoint]``, one with other settings
    (``--num-samples``) as ``<name> [own settings]``, not as the suite's agent. A name that
    only looks like a built-in one (case, spaces, Unicode forms) or that carries one of
    those labels itself is refused."""
    import unicodedata

    from analysis.agents import (
        AGENTS,
        OWN_CHECKPOINT,
        OWN_SETTINGS,
        BuildOptions,
        base_name,
        checkpoint_files,
    )
    from envs.runs import file_sha256

    folded = unicodedata.normalize("NFKC", record.agent).strip().casefold()
    lookalike = next((a for a in AGENTS if a.casefold() == folded), None)
    if base_name(record.agent) != record.agent or (lookalike and lookalike != record.agent):
        raise RecordError(
            f"{path}: agent {record.agent!r} looks like the suite's "
            f"{lookalike or base_name(record.agent)!r}: an outside agent needs a name of its own"
        )
    spec = AGENTS.get(record.agent)
    if spec is None:
        return record
    if record.source != "suite":
        raise RecordError(
            f"{path}: agent {record.agent!r} is one of the suite's, but the record's source "
            f"is {record.source!r}: an outside agent needs a name of its own"
        )
    options = BuildOptions(level=record.level, training_seed=record.training_seed)
    files = checkpoint_files(spec, options)
    here = all(f.is_file() for f in files)
    shipped = {p.suffix.lstrip("."): file_sha256(p) for p in files} if here else None
    if record.checkpoint_sha256 == shipped and not record.overrides:
        return record
    label = OWN_SETTINGS if record.checkpoint_sha256 == shipped else OWN_CHECKPOINT
    why = (
        f"settings {record.overrides}"
        if label == OWN_SETTINGS
        else f"checkpoint {record.checkpoint_sha256} (the suite ships "
        + (f"{shipped})" if here else "none for this level and seed here)")
    )
    print(f"{path}: {record.agent} on {record.level} ran {why}: shown as {record.agent}{label}")
    return dataclasses.replace(record, agent=record.agent + label)


def recompute_expected_regret(episodes: pd.DataFrame, progress: bool = True) -> pd.DataFrame:
    """``episodes`` (of ``merge``) with ``expected_regret`` recomputed from each episode's
    poses under its level's limit (``analysis.regret``), never read from the record (a
    record can say anything; seconds a record on ``large``)."""
    from tqdm import tqdm

    from analysis.regret import Limit, expected_regrets

    out = episodes.copy()
    runs = episodes.groupby(["level", "agent", "policy_seed", "training_seed"], sort=False)
    bar = tqdm(total=len(episodes), desc="expected regret", unit="ep", disable=not progress)
    for (level, *_), rows in runs:
        out.loc[rows.index, "expected_regret"] = expected_regrets(rows, Limit.of_level(str(level)))
        bar.update(len(rows))
    bar.close()
    return out


def merge(paths: Iterable[Path]) -> tuple[pd.DataFrame, list[ResultRecord]]:
    """The episodes of every record (columns ``EPISODE_KEYS``, ``agent``, ``level``,
    ``policy_seed``), and the records. Refused: an unknown level, a record made under another
    level fingerprint than this suite's, and two records with other steps for one episode."""
    records, frames = [], []
    seen: dict[tuple[Any, ...], tuple[Path, Any]] = {}
    made_by: dict[tuple[Any, ...], tuple[Path, Any]] = {}
    for path in sorted(paths):
        record = claimed_name(read_record(path), path)
        if record.level not in LEVELS:
            raise RecordError(f"{path}: unknown level {record.level!r}; levels: {list(LEVELS)}")
        expected = get_level(record.level).config.fingerprint()
        if record.level_fingerprint != expected:
            raise RecordError(
                f"{path}: made under level {record.level!r} fingerprint "
                f"{record.level_fingerprint}, this suite's is {expected}: its scenes are not "
                "these scenes"
            )
        run = (record.level, record.agent, record.scenes, record.policy_seed, record.training_seed)
        what = (record.checkpoint_sha256, record.overrides, record.source)
        if run in made_by and made_by[run][1] != what:
            raise RecordError(
                f"{path}: {record.agent} on {record.level} was made with another checkpoint, "
                f"settings or source than in {made_by[run][0]}: rename one of the two agents"
            )
        made_by.setdefault(run, (path, what))
        frame = record.frame().assign(
            policy_seed=record.policy_seed,
            training_seed=record.training_seed,
            scenes=record.scenes,
        )
        for row in frame.itertuples():
            key = (
                record.level,
                record.agent,
                record.policy_seed,
                record.training_seed,
                row.scene_seed,
            )
            mine = (row.steps, row.success, row.poses)
            if key in seen and seen[key][1] != mine:
                raise RecordError(
                    f"{path}: {record.agent} on {record.level}, scene {row.scene_seed}, has "
                    f"other steps or success than in {seen[key][0]}"
                )
            seen.setdefault(key, (path, mine))
        records.append(record)
        frames.append(frame)
    if not frames:
        raise RecordError("no result records given")
    episodes = pd.concat(frames, ignore_index=True)
    episodes = episodes.drop_duplicates(
        ["level", "agent", "policy_seed", "training_seed", "scene_seed"]
    )
    return episodes, records
