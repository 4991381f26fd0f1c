"""The learned agents across training seeds on the 300 `test` scenes, as tables.

    python -m analysis.training_seeds --sweeps results/sweeps/seeds

reads finished ``analysis.sweep`` runs of the test split (view banks) that ran learned agents
under training seed 0 and others (every row checked: ``analysis.sweep.load_done``), joins
them with the held-out result records (``docs/results/records``: every agent of the level,
training seed 0, policy seed 0) and with the records of other seeds already shipped
(``<out>/records``), and writes, under ``--out`` (default ``docs/results/seeds``):

- ``records/<level>__<agent>__train<k>.json``: one result record per learned agent, level
  and training seed k other than 0 (seed 0's is the held-out record);
- ``seeds_summary.csv``: per level and agent, the mean over training seeds of each seed's
  mean steps, a Student-t interval across seeds (the seeds are the independent units), a
  bootstrap interval across scenes, the IQM with its seeds-and-scenes interval
  (``analysis.seed_stats.across_seeds``), the regret and the mean expected regret;
- ``seeds_paired.csv``: per level, each agent against ``aif``: ``mean_diff``, and
  ``two_way_*``, a t-test over new training runs and new scenes
  (``analysis.seed_stats.two_way_difference``: its interval, p, Holm over the level's table,
  a TOST within ``margin`` (``analysis.stats.equivalence_margin``) with its Holm p and
  power); ``wilcoxon_p``/``holm_p``/``tost_p``, the
  scene-level tests on per-scene steps averaged over each agent's seeds (these checkpoints
  only); ``p_aif_better`` over every pair of seeds;
- ``seeds_<level>.md``: each level's table with its caption;
- ``seeds_per_seed.csv`` and ``seeds_per_seed.md``: each learned agent with several seeds,
  seed by seed: mean steps, failures, expected regret and, on levels with high poses, the
  share of episodes that open from a high pose (where one seed parts from the others).

Refused, naming the run: a swept (level, agent) without its training seed 0, whose episodes
must be the held-out record's, scene for scene, with the same checkpoint (otherwise the two
tables would be of other code or models: rerun ``analysis.heldout`` first); a swept run on
other scenes than its held-out record; a sweep of another backend than the view bank. A
sweep's (level, agent, training seed) replaces that seed's shipped record, said on the
console. ``--records DIR`` rebuilds from other records than ``<out>/records``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from analysis.agents import get_agent, table_order
from analysis.heldout import expected_regret_column, load_sweeps, sweep_commits, sweep_record
from analysis.per_seed import per_seed_markdown, per_seed_table, with_shape
from analysis.records import ResultRecord, merge, record_files, write_record
from analysis.regret import Limit, limit_expected_steps
from analysis.seed_stats import across_seeds, improvement_table, steps_matrix, two_way_difference
from analysis.stats import (
    ALPHA,
    EQUIVALENCE_FRACTION,
    TOST_CAPTION,
    equivalence_cell,
    holm,
    paired_against,
    tost_power,
)
from envs.errors import UserError
from envs.io import atomic_write, atomic_write_text, read_json
from envs.levels import LEVELS
from envs.runs import parse_args, run_cli
from envs.threads import free_cores

__all__ = [
    "check_scene_sets",
    "check_seed_zero",
    "level_table",
    "load_seed_sweeps",
    "seed_tables",
    "write_seed_records",
]

HELDOUT_RECORDS = Path("docs/results/records")
OUT = Path("docs/results/seeds")
FULL_SEEDS = 5
"""Training seeds both learned agents need before a comparison of them is a claim: the
design's count. With fewer, the t reference has 2-3 degrees of freedom and the test
little power (``analysis.seed_stats.two_way_difference``, ``benchmarks/seed_test_null.py``)."""
RUN = ["level", "agent", "training_seed"]


def _records(paths: list[Path]) -> tuple[pd.DataFrame, list[ResultRecord]]:
    files = record_files(paths)
    if not files:
        return pd.DataFrame(), []
    episodes, records = merge(files)
    commits = {(r.level, r.agent, r.training_seed, r.policy_seed): r.commit for r in records}
    episodes = episodes[episodes["policy_seed"] == 0].drop(columns=["scenes"])
    return episodes.assign(
        commit=[
            commits[key]
            for key in zip(
                episodes["level"],
                episodes["agent"],
                episodes["training_seed"],
                episodes["policy_seed"],
                strict=True,
            )
        ]
    ), records


def check_seed_zero(
    swept: pd.DataFrame, heldout: pd.DataFrame, records: list[ResultRecord], loaded: dict
) -> None:
    """Refuse a sweep whose training-seed-0 episodes of a learned agent differ from that
    agent's held-out record (another checkpoint, or other steps on a scene), naming it.
    ``loaded``: (level, agent) -> the checkpoint hashes the sweep's seed-0 run loaded."""
    sha = {(r.level, r.agent): r.checkpoint_sha256 for r in records if r.training_seed == 0}
    zero = swept[swept["training_seed"] == 0]
    for (level, agent), mine in zero.groupby(["level", "agent"], sort=False):
        theirs = heldout[(heldout["level"] == level) & (heldout["agent"] == agent)]
        if theirs.empty:
            raise UserError(
                f"{agent} on {level}: no held-out record of training seed 0 to check the "
                "sweep's seed 0 against; run analysis.heldout first"
            )
        if loaded.get((level, agent)) != sha.get((level, agent)):
            raise UserError(
                f"{agent} on {level}, training seed 0: the sweep loaded checkpoint "
                f"{loaded.get((level, agent))}, its held-out record {sha.get((level, agent))}"
            )
        ours = mine.set_index("scene_seed")["steps"].astype(int)
        recorded = theirs.set_index("scene_seed")["steps"].astype(int)
        if set(ours.index) != set(recorded.index):
            raise UserError(
                f"{agent} on {level}, training seed 0: the sweep ran {len(ours)} scenes, its "
                f"held-out record {len(recorded)}: sweep the record's scenes (--scene-seeds "
                "test)"
            )
        differ = [int(s) for s in ours.index if ours[s] != recorded[s]]
        if differ:
            raise UserError(
                f"{agent} on {level}, training seed 0: the sweep's episodes differ from its "
                f"held-out record on {len(differ)} scene(s) (e.g. {differ[:3]}): the record "
                "was made by other code; rerun analysis.heldout first"
            )
    for (level, agent), mine in swept.groupby(["level", "agent"], sort=False):
        if 0 not in set(mine["training_seed"]):
            raise UserError(
                f"{agent} on {level}: the sweep lacks training seed 0, whose episodes are "
                "checked against the held-out record: sweep --training-seeds 0-4"
            )
        scenes = mine.groupby("training_seed")["scene_seed"].apply(frozenset)
        if scenes.nunique() != 1:
            raise UserError(
                f"{agent} on {level}: the sweep's training seeds ran different scenes "
                f"({dict(scenes.map(len))} scenes per seed)"
            )


def check_scene_sets(episodes: pd.DataFrame) -> None:
    """Refuse a level whose runs (agent, training seed) ran different scenes: every row of
    its table must be over the same scenes (the held-out record's)."""
    for level, mine in episodes.groupby("level", sort=False):
        sets = mine.groupby(["agent", "training_seed"])["scene_seed"].apply(frozenset)
        if sets.nunique() > 1:
            common = max(set(sets), key=lambda ran: int((sets == ran).sum()))
            odd = [f"{a}/{k} ({len(ran)} scenes)" for (a, k), ran in sets.items() if ran != common]
            raise UserError(
                f"{level}: {', '.join(odd[:3])} ran other scenes than the level's "
                f"{len(common)}: sweep the held-out record's scenes (--scene-seeds test)"
            )


def _seed_averaged(episodes: pd.DataFrame) -> pd.DataFrame:
    """Each agent's steps per scene averaged over its training seeds (the scenes every seed
    ran), as rows for ``paired_against``."""
    rows = []
    for agent in table_order(episodes["agent"]):
        steps, _, scenes = steps_matrix(episodes[episodes["agent"] == agent])
        rows.append(pd.DataFrame({"agent": agent, "scene_seed": scenes, "steps": steps.mean(0)}))
    return pd.concat(rows, ignore_index=True)


def seed_tables(episodes: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(summary, paired against aif) of the episodes (policy seed 0; one level or more)."""
    summaries, pairs = [], []
    for level in [lv for lv in LEVELS if lv in set(episodes["level"])]:
        mine = episodes[episodes["level"] == level].sort_values(RUN + ["scene_seed"])
        summary = across_seeds(mine)
        scenes = sorted(set(mine["scene_seed"]))
        bayes = float(limit_expected_steps(Limit.of_level(level), scenes).mean())
        regret = mine.groupby(["agent", "training_seed"])["expected_regret"].mean()
        summary["regret"] = summary["mean_of_means"] - bayes
        summary["expected_regret"] = [
            float(regret.loc[agent].mean()) if agent != "oracle" else float("nan")
            for agent in summary["agent"]
        ]
        margin = EQUIVALENCE_FRACTION * bayes
        paired = paired_against(_seed_averaged(mine), "aif", margin=margin)
        reference = mine[mine["agent"] == "aif"]
        better = improvement_table(mine).set_index("agent")["p_reference_better"]
        paired["p_aif_better"] = paired["agent"].map(better)
        tests = []
        for agent in paired["agent"]:
            other = mine[mine["agent"] == agent]
            shared = sorted(set(steps_matrix(reference)[2]) & set(steps_matrix(other)[2]))
            tests.append(
                two_way_difference(
                    steps_matrix(reference, shared)[0], steps_matrix(other, shared)[0], margin
                )
            )
        paired["two_way_ci_low"] = [t.ci_low for t in tests]
        paired["two_way_ci_high"] = [t.ci_high for t in tests]
        paired["two_way_p"] = [t.p for t in tests]
        paired["two_way_holm_p"] = holm(paired["two_way_p"].to_numpy(dtype=float))
        paired["two_way_dof"] = [t.dof for t in tests]
        paired["two_way_tost_p"] = [t.tost_p for t in tests]
        paired["two_way_tost_holm_p"] = holm(paired["two_way_tost_p"].to_numpy(dtype=float))
        family = len(tests)
        paired["two_way_tost_power"] = [
            tost_power(margin, t.se, t.dof, ALPHA / family) for t in tests
        ]
        summaries.append(summary)
        pairs.append(paired.assign(level=level))
    summary = pd.concat(summaries, ignore_index=True)
    paired = pd.concat(pairs, ignore_index=True)
    paired = paired[["level", *[c for c in paired if c != "level"]]]
    return summary, paired


def _per_seed_cell(r: Any) -> str:
    """The per-seed means, and where a seed is stuck (``analysis.per_seed``) the median
    and which seeds."""
    if r.n_seeds < 2:
        return ""
    stuck = r.stuck_seeds if isinstance(r.stuck_seeds, str) else ""
    if not stuck:
        return str(r.seed_means)
    return f"{r.seed_means}; median {r.median_of_means:.2f}; stuck: seed {stuck}"


def level_table(summary: pd.DataFrame, paired: pd.DataFrame, level: str, commits: str) -> str:
    """One level's across-seed table as Markdown, with its caption."""
    rows = summary[summary["level"] == level]
    against = paired[paired["level"] == level].set_index("agent")
    # no aif on the level: no comparison, and no margin to name
    margin = f" within ±{against['margin'].iloc[0]:.2f}" if len(against) else ""

    def ci(low: float, high: float) -> str:
        return "" if pd.isna(low) else f"[{low:.2f}, {high:.2f}]"

    lines = [
        "| agent | training seeds | mean steps | 95% CI across seeds | 95% CI across scenes "
        "| per-seed means | IQM [95% CI] | expected regret | Δ vs aif [95% CI] "
        f"| p (Holm) | TOST{margin}: p (Holm), power "
        "| these checkpoints: p (Holm) | P(aif better) |",
        "|---|---:|---:|---|---|---|---|---:|---|---:|---|---:|---:|",
    ]
    for r in rows.itertuples():
        a = against.loc[r.agent] if r.agent in against.index else None
        lines.append(
            f"| {r.agent} | {r.n_seeds} | {r.mean_of_means:.2f} | "
            f"{ci(r.seed_ci_low, r.seed_ci_high)} | {ci(r.scene_ci_low, r.scene_ci_high)} | "
            f"{_per_seed_cell(r)} | "
            f"{r.iqm:.2f} {ci(r.iqm_ci_low, r.iqm_ci_high)} | "
            f"{'' if pd.isna(r.expected_regret) else f'{r.expected_regret:.2f}'} | "
            + (
                " | | | | | |"
                if a is None
                else f"{a.mean_diff:+.2f} {ci(a.two_way_ci_low, a.two_way_ci_high)} | "
                f"{a.two_way_holm_p:.2g} | "
                f"{equivalence_cell(a.two_way_tost_holm_p, a.two_way_tost_power)} | "
                f"{a.holm_p:.2g} | "
                f"{a.p_aif_better:.2f} |"
            )
        )
    n = int(rows["n_scenes"].max())
    caption = (
        f"Steps-to-goal on level {level}, the {n} test scenes, each with its fixed target "
        "colour; view-bank backend; policy seed 0; failures count at the 50-step limit. "
        "Learned agents: one row over their shipped training seeds (seed 0 is the held-out "
        "table's default checkpoint); 'mean steps' is the mean over seeds of each seed's "
        "mean, 'CI across seeds' a Student-t interval over those seed means (the seeds are "
        "the independent units; blank for one seed), 'CI across scenes' a bootstrap of the "
        "mean over scenes of the seed-averaged steps; where a seed is stuck (its expected "
        "regret above 1.5 times the median seed's, or it never opens high where the median "
        "seed does; analysis.per_seed), the median seed's mean and the stuck seeds follow "
        "the per-seed means; IQM: interquartile mean of every "
        "(seed, scene) episode with a bootstrap resampling seeds and scenes. 'expected "
        "regret': the mean over seeds of the mean summed decision gaps Q*(b, a) - V*(b) "
        "under bayes's programme (analysis.regret). Against aif: 'Δ' with its 95% "
        "interval (not adjusted), 'p (Holm)' and the TOST from a t-test whose variance adds "
        "each agent's seed means' variance (a new training run) and the per-scene paired "
        "differences' (new scenes), on Welch-Satterthwaite's degrees of freedom "
        "(analysis.seed_stats.two_way_difference: 3-7% false rejections at 0.05 in simulation "
        "over the shipped records' variance shares); a learned agent with one seed adds no "
        "training spread, which is unknown for it; Holm over every agent of this table "
        f"against aif. {TOST_CAPTION} A claim needs "
        f"{FULL_SEEDS} seeds of each learned agent compared. 'these "
        "checkpoints': Wilcoxon signed-rank on each agent's per-scene steps averaged over "
        "its seeds, Holm-corrected; it holds the seeds drawn fixed. "
        "'P(aif better)': the probability that aif needs fewer steps on a scene (ties "
        "half) over every pair of the two agents' seeds (Agarwal et al. 2021). Made by "
        f"analysis.training_seeds on {time.strftime('%Y-%m-%d')} from result records "
        f"(each names its machine); episodes run at {commits}."
    )
    return "\n".join(lines) + "\n\n" + caption + "\n"


def _commits(episodes: pd.DataFrame, level: str) -> str:
    """The commits that ran one level's episodes, with the runs of each."""
    mine = episodes[episodes["level"] == level]
    ran = mine.groupby("commit").apply(
        lambda g: sorted(
            {f"{a}/{int(s)}" for a, s in zip(g["agent"], g["training_seed"], strict=True)}
        )
    )
    most = mine["commit"].value_counts().index[0]
    others = "; ".join(f"{c} ({', '.join(ran[c])})" for c in ran.index if c != most)
    return f"commit {most}" + (f" (and {others})" if others else "")


def load_seed_sweeps(
    folders: list[Path],
) -> tuple[pd.DataFrame, dict[tuple[str, str, int], dict[str, Any]]]:
    """The learned agents' checked episodes of the sweeps (policy seed 0, every training
    seed), and each run's provenance by (level, agent, training seed)."""
    swept = load_sweeps(folders, every_training_seed=True)
    seed = pd.to_numeric(swept["training_seed"], errors="coerce")
    learned = np.array([get_agent(str(a)).learned for a in swept["agent"]], dtype=bool)
    keep = (swept["policy_seed"] == 0).to_numpy() & learned & seed.notna().to_numpy()
    left = sorted(set(swept.loc[~keep, "agent"]))
    if left:
        print(f"left out (no training, or a policy seed other than 0): {', '.join(left)}")
    swept = swept[keep]
    swept = swept.assign(training_seed=seed[swept.index].astype(int))
    provenance: dict[tuple[str, str, int], dict[str, Any]] = {}
    for folder in sorted(set(swept["sweep"])):
        runs = read_json(Path(folder) / "provenance.json", "sweep provenance")
        for key, value in runs.items():
            level, agent, training_seed = key.split("/")
            if value.get("backend") != "bank":
                raise UserError(
                    f"{folder}: {key} ran on the {value.get('backend')!r} backend; the "
                    "tables are of the view-bank backend (analysis.sweep --backend bank)"
                )
            if training_seed != "None":
                provenance[(level, agent, int(training_seed))] = value
    return swept, provenance


def write_seed_records(
    swept: pd.DataFrame,
    provenance: dict[tuple[str, str, int], dict[str, Any]],
    kept: list[ResultRecord],
    folder: Path,
) -> None:
    """One record per (level, agent, training seed other than 0): a kept record as it was,
    each of the sweeps' runs new, with its commit (the ``commit`` column)."""
    for record in kept:
        write_record(record, folder)
    for (level, agent, seed), mine in swept.groupby(RUN, sort=False):
        entry = provenance[(str(level), str(agent), int(seed))]
        write_record(sweep_record(mine, entry, policy_seed=0, training_seed=int(seed)), folder)


@dataclass
class TrainingSeedsArgs:
    """The learned agents across training seeds on the 300 `test` scenes, as tables."""

    sweeps: list[Path] = field(default_factory=list)
    """Sweep folders."""
    records: list[Path] = field(default_factory=list)
    """Result records of training seeds other than 0 (files or folders; default:
    <out>/records); a sweep's (level, agent, training seed) replaces its record."""
    heldout_records: Path = HELDOUT_RECORDS
    """The held-out records (training seed 0, every agent)."""
    out: Path = OUT
    """Where the tables go."""
    commit: str | None = None
    """The commit that ran sweeps that recorded none in their commits.json (older sweeps;
    default: this checkout)."""


def main(argv: list[str] | None = None) -> None:
    """Build the across-seed tables from sweeps and records (the module's docstring)."""
    args = parse_args(TrainingSeedsArgs, argv, "analysis.training_seeds")
    for folder in args.sweeps:
        if not (folder / "shards").is_dir():
            raise UserError(f"{folder} is not a sweep folder (no shards/): run analysis.sweep")
    if not args.records and (args.out / "records").is_dir():
        args.records = [args.out / "records"]  # the shipped seeds stay in the tables
    if not args.sweeps and not args.records:
        raise UserError(f"give --sweeps or --records (no records in {args.out / 'records'})")
    heldout, heldout_records = _records([args.heldout_records])
    if heldout.empty:
        raise UserError(f"no result records in {args.heldout_records}: run analysis.heldout")
    heldout = heldout[heldout["training_seed"] == 0]
    recorded, records = _records(args.records)
    records = [r for r in records if r.training_seed != 0 and r.policy_seed == 0]
    if len(recorded):
        recorded = recorded[recorded["training_seed"] != 0]
    frames = [heldout]
    if args.sweeps:
        swept, provenance = load_seed_sweeps(args.sweeps)
        loaded = {(lv, a): v["checkpoint_sha256"] for (lv, a, s), v in provenance.items() if s == 0}
        check_seed_zero(swept, heldout, heldout_records, loaded)
        swept = swept[swept["training_seed"] != 0].copy()
        if swept.empty:
            raise UserError("the sweeps hold no learned agent's training seed other than 0")
        swept["expected_regret"] = expected_regret_column(swept, free_cores())
        swept["commit"] = sweep_commits(swept, default=args.commit)
        runs = set(zip(swept["level"], swept["agent"], swept["training_seed"], strict=True))
        for record in records:
            if (record.level, record.agent, record.training_seed) in runs:
                print(
                    f"{record.agent} on {record.level} (training seed "
                    f"{record.training_seed}): the sweep's episodes replace its record"
                )
        records = [r for r in records if (r.level, r.agent, r.training_seed) not in runs]
        if len(recorded):
            keys = zip(recorded["level"], recorded["agent"], recorded["training_seed"], strict=True)
            recorded = recorded[[key not in runs for key in keys]]
        frames.append(swept)
    else:
        swept, provenance = pd.DataFrame(columns=RUN), {}
    if len(recorded):
        frames.append(recorded)
    columns = [*RUN, "scene_seed", "steps", "success", "poses", "expected_regret", "commit"]
    episodes = pd.concat([f[columns] for f in frames], ignore_index=True)
    episodes["training_seed"] = episodes["training_seed"].astype(int)
    several = episodes.groupby("level")["training_seed"].nunique()
    levels = [lv for lv in LEVELS if lv in several.index and several[lv] > 1]
    if not levels:
        raise UserError("no learned agent here has more than one training seed")
    episodes = episodes[episodes["level"].isin(levels)]
    check_scene_sets(episodes)
    summary, paired = seed_tables(episodes)
    per_seed = per_seed_table(episodes)
    summary = with_shape(summary, per_seed)  # median and stuck seeds beside the t-interval
    args.out.mkdir(parents=True, exist_ok=True)
    # the records first: the tables are a function of them, never ahead of them
    write_seed_records(swept, provenance, records, args.out / "records")
    for level in levels:
        table = level_table(summary, paired, level, _commits(episodes, level))
        atomic_write_text(args.out / f"seeds_{level}.md", table)
    atomic_write(args.out / "seeds_summary.csv", lambda p: summary.to_csv(p, index=False))
    atomic_write(args.out / "seeds_paired.csv", lambda p: paired.to_csv(p, index=False))
    atomic_write(args.out / "seeds_per_seed.csv", lambda p: per_seed.to_csv(p, index=False))
    atomic_write_text(args.out / "seeds_per_seed.md", per_seed_markdown(per_seed))
    print(f"{len(episodes)} episodes on {levels}: tables in {args.out}")


if __name__ == "__main__":
    run_cli(main)
