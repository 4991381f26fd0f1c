"""Rescore result records: recompute each episode's expected regret from its poses.

    python -m analysis.rescore docs/results/records docs/results/seeds/records
    python -m analysis.rescore --check docs/results/records   # exit 2 if one would change

A record keeps ``expected_regret`` beside its episodes so that tables need not replay every
decision; it is derived from the poses alone (``analysis.regret``). When the scoring
changes, this rewrites the column of every record whose values differ (atomically, the
rest of the file as it was) and prints each record's old and new mean. The episodes, the
seeds and the provenance stay as they are: the steps came from the run, not the scoring.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import tyro
from tqdm import tqdm

from analysis.records import read_record, record_files, record_path, write_record
from analysis.regret import Limit, expected_regrets
from envs.errors import UserError
from envs.levels import get_level
from envs.runs import parse_args, run_cli

__all__ = ["rescore"]

TOLERANCE = 1e-9
"""A value within this of its recomputation is unchanged (float summation order)."""


def rescore(path: Path, write: bool) -> tuple[float, float, int]:
    """Old mean, new mean and number of changed episodes of the record at ``path``;
    ``write``: rewrite the record when any episode changed."""
    record = read_record(path)
    config = get_level(record.level).config
    if record.level_fingerprint != config.fingerprint():
        raise UserError(
            f"{path}: made under another task configuration than level {record.level!r}'s "
            f"(fingerprint {record.level_fingerprint}, the level's {config.fingerprint()}): "
            "its limit is not this level's, so it is not rescored"
        )
    episodes = pd.DataFrame(record.episodes)
    old = episodes["expected_regret"].to_numpy(dtype=float)
    new = expected_regrets(episodes, Limit.of_level(record.level))
    changed = int((np.abs(new - old) > TOLERANCE).sum())
    if changed and write:
        if record_path(record, path.parent) != path:  # its name follows from the record
            raise UserError(
                f"{path}: not the name of its record ({record_path(record, path.parent).name})"
            )
        kept = [
            float(n) if abs(n - o) > TOLERANCE else float(o) for n, o in zip(new, old, strict=True)
        ]
        columns = dict(record.episodes, expected_regret=kept)  # only what changed
        write_record(dataclasses.replace(record, episodes=columns), path.parent)
    return float(old.mean()), float(new.mean()), changed


@dataclass
class RescoreArgs:
    """Rescore result records' expected regret with today's exact limit."""

    paths: tyro.conf.Positional[list[Path]]
    """Record files or folders."""
    check: bool = False
    """Write nothing; exit 2 if a record would change."""
    progress: bool = True
    """Show a progress bar."""


def main(argv: list[str] | None = None) -> None:
    """Rescore the records in the given files and folders."""
    args = parse_args(RescoreArgs, argv, "analysis.rescore")
    if not args.paths:
        raise UserError("give the record files or folders to rescore")
    missing = [str(p) for p in args.paths if not p.exists()]
    if missing:
        raise UserError(f"no such record file or folder: {', '.join(missing)}")
    files = record_files(args.paths)
    if not files:
        raise UserError(f"no record files in {[str(p) for p in args.paths]}")
    stale = []
    for path in tqdm(files, desc="rescore", unit="record", disable=not args.progress):
        before, after, changed = rescore(path, write=not args.check)
        if changed:
            stale.append(path)
            tqdm.write(f"{path}: expected regret {before:.3f} -> {after:.3f} ({changed} episodes)")
    if args.check and stale:
        raise UserError(f"{len(stale)} of {len(files)} records score otherwise now: rescore them")
    print(f"{len(stale)} of {len(files)} records " + ("stale" if args.check else "rewritten"))


if __name__ == "__main__":
    run_cli(main)
