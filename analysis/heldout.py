"""The held-out comparison: every agent on every level's 300 `test` scenes, as tables.

    python -m analysis.heldout --sweeps results/sweeps/test_paper results/sweeps/test_levels

reads the shards of finished ``analysis.sweep`` runs on the test split (every row checked:
``analysis.sweep.load_done``), keeps each agent's default checkpoint (training seed 0) and
writes, under ``--out`` (default ``docs/results``):

- ``heldout_episodes.csv.gz``: the episodes (small: the tables can be recomputed from it);
- ``heldout_summary.csv`` and ``heldout_paired.csv``: per level, the summary (with regret
  and expected regret, ``analysis.regret``) and each agent against ``aif`` (Wilcoxon,
  Holm over the level's table, TOST at ``EQUIVALENCE_MARGIN_STEPS``);
- ``heldout_<level>.md``: each level's table with its caption.

The README's and docs' comparative sentences come from these files; ``analysis.tables``
renders the README's compact table from ``heldout_summary.csv``.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import time
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from analysis.regret import Limit
from analysis.stats import EQUIVALENCE_MARGIN_STEPS, markdown_table, paired_against, summarise
from envs.io import atomic_write, atomic_write_text
from envs.levels import LEVELS

__all__ = ["level_tables", "load_sweeps"]

OUT = Path("docs/results")


def load_sweeps(folders: list[Path]) -> pd.DataFrame:
    """The checked episodes of the sweeps' shards, default checkpoints only (training seed
    0; agents without training have none). An episode in two folders is refused."""
    from analysis.sweep import load_done

    frames = [load_done(folder) for folder in folders]
    episodes = pd.concat(frames, ignore_index=True)
    seed = pd.to_numeric(episodes["training_seed"], errors="coerce")
    episodes = episodes[seed.isna() | (seed == 0)].copy()
    for column in ("scene_seed", "steps", "target", "goal_index"):
        episodes[column] = episodes[column].astype(int)
    episodes["success"] = episodes["success"].map(lambda v: str(v) in ("1", "True", "true"))
    for column in ("travel_m", "decision_s"):
        episodes[column] = episodes[column].astype(float)
    repeated = episodes.duplicated(["level", "agent", "scene_seed"])
    if repeated.any():
        row = episodes[repeated].iloc[0]
        raise ValueError(
            f"{row.agent} on {row.level}, scene {row.scene_seed}, is in two sweep folders"
        )
    return episodes


def level_tables(
    episodes: pd.DataFrame, level: str, caption: str
) -> tuple[pd.DataFrame, pd.DataFrame, str]:
    """(summary, paired against aif, Markdown) of one level's episodes."""
    mine = episodes[episodes["level"] == level]
    summary = summarise(mine, paper_level=level == "paper", limit=Limit.of_level(level))
    paired = paired_against(mine, "aif")
    return summary, paired, markdown_table(summary, paired, caption)


def caption(level: str, episodes: pd.DataFrame) -> str:
    """The honest caption of one level's held-out table."""
    mine = episodes[episodes["level"] == level]
    scenes = sorted(set(mine["scene_seed"]))
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    return (
        f"Steps-to-goal on level {level}, the {len(scenes)} test scenes ({scenes[0]}-{scenes[-1]}), "
        "each with its fixed target colour; view-bank backend; learned agents' default "
        "checkpoints (training seed 0), policy seed 0; failures count at the 50-step limit. "
        "95% CI: percentile bootstrap of the mean over scenes (10,000 resamples, seed 0). "
        "Against aif: Wilcoxon signed-rank on per-scene steps; 'p (Holm)' corrects it over the "
        f"family of every agent of this table against aif; 'TOST p': paired two one-sided "
        f"t-tests that the mean difference lies within ±{EQUIVALENCE_MARGIN_STEPS:g} steps "
        "(small: equivalent within that margin). 'regret': mean steps minus bayes's expected "
        "steps on these scenes' target colours; 'expected regret': the mean over episodes of "
        "the summed decision gaps Q*(b, a) - V*(b) under bayes's programme (b: the "
        "perfect-perception belief after the episode's views; on large a one-step lookahead "
        "with greedy continuation), with a bootstrap 95% CI (analysis.regret). Not run on the "
        "test split: aif-paper and aif-explore (the paper's own likelihoods; 15 and 29 "
        "validation steps, decisions of a GQN model at every pose: hours here). Made by "
        f"analysis.heldout on {time.strftime('%Y-%m-%d')} at commit {commit or 'unknown'}, "
        f"{platform.machine()}."
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweeps", type=Path, nargs="+", required=True, help="sweep folders")
    parser.add_argument("--out", type=Path, default=OUT, help="where the tables go")
    args = parser.parse_args(argv)
    for folder in args.sweeps:
        if not (folder / "shards").is_dir():
            raise SystemExit(f"{folder} is not a sweep folder (no shards/): run analysis.sweep")
    episodes = load_sweeps(args.sweeps)
    args.out.mkdir(parents=True, exist_ok=True)
    summaries, pairs = [], []
    levels = [level for level in LEVELS if level in set(episodes["level"])]
    for level in tqdm(levels, desc="levels", unit="level"):
        summary, paired, table = level_tables(episodes, level, caption(level, episodes))
        summaries.append(summary.assign(level=level))
        pairs.append(paired.assign(level=level))
        atomic_write_text(args.out / f"heldout_{level}.md", table)
    summary = pd.concat(summaries, ignore_index=True)
    paired = pd.concat(pairs, ignore_index=True)
    atomic_write(args.out / "heldout_summary.csv", lambda p: summary.to_csv(p, index=False))
    atomic_write(args.out / "heldout_paired.csv", lambda p: paired.to_csv(p, index=False))
    atomic_write(
        args.out / "heldout_episodes.csv.gz",
        lambda p: episodes.to_csv(p, index=False, compression="gzip"),
    )
    print(f"{len(episodes)} episodes on {levels}: tables in {args.out}")


if __name__ == "__main__":
    main()
