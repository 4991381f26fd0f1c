"""The held-out comparison: every agent on every level's 300 `test` scenes, as tables.

    python -m analysis.heldout --sweeps results/sweeps/test_paper results/sweeps/test_levels

reads the shards of finished ``analysis.sweep`` runs on the test split (every row checked:
``analysis.sweep.load_done``), keeps each agent's default checkpoint (training seed 0) and
writes, under ``--out`` (default ``docs/results``):

- ``records/<level>__<agent>.json``: one result record per agent and level
  (``analysis.records``: the episodes with their provenance; the tables can be recomputed
  from them, and ``analysis.report`` merges them with anyone else's);
- ``heldout_summary.csv`` and ``heldout_paired.csv``: per level, the summary (with regret
  and expected regret, ``analysis.regret``) and each agent against ``aif`` (Wilcoxon,
  Holm over the level's table, TOST at ``equivalence_margin``);
- ``heldout_<level>.md``: each level's table with its caption.

With ``--records docs/results/records`` the tables are rebuilt from the shipped result
records (their episodes and expected regrets as recorded), and a sweep's (level, agent)
replaces that pair's record, said on the console: e.g. after retraining one agent, only
its test sweep is rerun.

The docs' comparative sentences come from these files; ``analysis.tables`` renders the
README's seed-0 table from ``heldout_summary.csv`` and docs/results.md's sentences from
``heldout_paired.csv``.
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import pandas as pd
import tyro
from tqdm import tqdm

from analysis.agents import agents_for, failure_reason, get_agent, table_order
from analysis.records import ResultRecord, make_record, merge, record_files, write_record
from analysis.regret import Limit, expected_regrets
from analysis.stats import (
    TOST_CAPTION,
    equivalence_margin,
    markdown_table,
    paired_against,
    summarise,
)
from envs.errors import UserError
from envs.io import atomic_write, atomic_write_text, read_json
from envs.levels import LEVELS, get_level
from envs.runs import git_commit, parse_args, run_cli
from envs.splits import parse_seeds
from envs.threads import free_cores

__all__ = [
    "known_failures",
    "level_tables",
    "load_sweeps",
    "policy_seed_spread",
    "sweep_commits",
    "sweep_record",
    "with_records",
]

OUT = Path("docs/results")


def _run_key(level: Any, agent: Any, training_seed: Any) -> str:
    """A run's key in a sweep's ``provenance.json``: ``<level>/<agent>/<training seed>``."""
    seed = pd.to_numeric(training_seed, errors="coerce")
    return f"{level}/{agent}/{None if pd.isna(seed) else int(seed)}"


def load_sweeps(folders: list[Path], every_training_seed: bool = False) -> pd.DataFrame:
    """The checked episodes of the sweeps' shards, default checkpoints only (training seed
    0; agents without training have none) unless ``every_training_seed``, each with its
    sweep's ``policy_seed``, its ``sweep`` folder and ``ran_commit`` (the commits that ran
    its run, from the sweep's ``commits.json``; None for a sweep made before it). An episode (level, agent, training
    seed, policy seed, scene) in two folders is refused."""
    from analysis.sweep import load_done

    frames = []
    for folder in folders:
        frame = load_done(folder)
        provenance = read_json(folder / "provenance.json", "sweep provenance")
        commits = folder / "commits.json"
        ran = read_json(commits, "sweep commit list") if commits.exists() else {}
        keys = [
            _run_key(*row)
            for row in zip(frame["level"], frame["agent"], frame["training_seed"], strict=True)
        ]
        frames.append(
            frame.assign(
                policy_seed=[int(provenance[key]["policy_seed"]) for key in keys],
                sweep=str(folder),
                ran_commit=[" + ".join(ran[key]) if ran.get(key) else None for key in keys],
            )
        )
    episodes = pd.concat(frames, ignore_index=True)
    seed = pd.to_numeric(episodes["training_seed"], errors="coerce")
    if not every_training_seed:
        episodes = episodes[seed.isna() | (seed == 0)]
    episodes = episodes.copy()
    for column in ("scene_seed", "steps", "target", "goal_index"):
        episodes[column] = episodes[column].astype(int)
    episodes["success"] = episodes["success"].map(lambda v: str(v) in ("1", "True", "true"))
    for column in ("travel_m", "decision_s"):
        episodes[column] = episodes[column].astype(float)
    key = episodes["training_seed"].astype("Float64").fillna(-1)
    repeated = episodes.assign(_seed=key).duplicated(
        ["level", "agent", "_seed", "policy_seed", "scene_seed"]
    )
    if repeated.any():
        row = episodes[repeated].iloc[0]
        raise UserError(
            f"{row.agent} on {row.level}, training seed {row.training_seed}, policy seed "
            f"{row.policy_seed}, scene {row.scene_seed}, is in two sweep folders"
        )
    return episodes


def sweep_commits(
    episodes: pd.DataFrame, given: dict[str, str] | None = None, default: str | None = None
) -> list[str]:
    """Each episode's commit: the one its sweep recorded (``ran_commit``); for a sweep
    that recorded none, the one ``given`` for its folder, else ``default``, else this
    checkout's. A given commit that contradicts a recorded one is refused."""
    given = given or {}
    unrecorded = episodes["ran_commit"].isna()
    if unrecorded.any() and default is None:  # one git call, not one per episode
        default = git_commit()
    out = []
    for folder, ran, bare in zip(
        episodes["sweep"], episodes["ran_commit"], unrecorded, strict=True
    ):
        named = given.get(str(Path(folder)))
        if not bare:
            if named is not None and named != ran:
                raise UserError(f"{folder} recorded that commit {ran} ran it, not {named}")
            out.append(str(ran))
        else:
            out.append(named or str(default))
    return out


def policy_seed_spread(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per stochastic agent (``AgentSpec.stochastic``) and level run under several policy
    seeds: each seed's mean steps and mean expected regret, their mean and their SD across
    seeds (the agent's own randomness, which a bootstrap over scenes leaves out; a
    deterministic agent's is 0 by its registry test). Every seed must have run the same
    scenes."""
    rows = []
    for (level, agent), mine in episodes.groupby(["level", "agent"], sort=False):
        mine = mine.sort_values(["policy_seed", "scene_seed"])  # one float sum order
        by_seed = mine.groupby("policy_seed")
        if by_seed.ngroups < 2 or not get_agent(str(agent)).stochastic:
            continue
        scenes = {seed: frozenset(rows_["scene_seed"]) for seed, rows_ in by_seed}
        if len(set(scenes.values())) != 1:
            raise UserError(f"{agent} on {level}: its policy seeds ran different scenes")
        steps = by_seed["steps"].mean()
        regret = by_seed["expected_regret"].mean()
        rows.append(
            dict(
                level=level,
                agent=agent,
                policy_seeds=" ".join(str(int(s)) for s in steps.index),
                scenes=len(next(iter(scenes.values()))),
                steps_per_seed=" ".join(f"{v:.2f}" for v in steps),
                mean_steps=float(steps.mean()),
                sd_steps_across_seeds=float(steps.std(ddof=1)),
                mean_expected_regret=float(regret.mean()),
                sd_expected_regret_across_seeds=float(regret.std(ddof=1)),
            )
        )
    if not rows:
        return pd.DataFrame(rows)
    spread = pd.DataFrame(rows)
    order = {agent: i for i, agent in enumerate(table_order(spread["agent"]))}
    # the tables' order, whatever order the sweeps and records came in
    return spread.sort_values(
        ["level", "agent"],
        key=lambda c: c.map(list(LEVELS).index) if c.name == "level" else c.map(order),
    ).reset_index(drop=True)


def spread_markdown(spread: pd.DataFrame) -> str:
    """One level's across-policy-seed rows as a Markdown table with its caption."""
    lines = [
        "Across policy seeds (the agents whose choices draw on the episode seed, each seed on "
        "the same scenes; SD: of the seeds' means, n - 1):",
        "",
        "| agent | policy seeds | mean steps per seed | mean | SD across seeds "
        "| expected regret (mean, SD) |",
        "|---|---|---|---:|---:|---|",
    ]
    for r in spread.itertuples():
        lines.append(
            f"| {r.agent} | {r.policy_seeds} | {r.steps_per_seed} | {r.mean_steps:.2f} | "
            f"{r.sd_steps_across_seeds:.3f} | {r.mean_expected_regret:.2f}, "
            f"{r.sd_expected_regret_across_seeds:.3f} |"
        )
    return "\n".join(lines) + "\n"


def level_tables(
    episodes: pd.DataFrame, level: str, caption: str
) -> tuple[pd.DataFrame, pd.DataFrame, str]:
    """(summary, paired against aif, Markdown) of one level's episodes."""
    mine = episodes[episodes["level"] == level]
    limit = Limit.of_level(level)
    if "expected_regret" not in mine:
        mine = mine.assign(expected_regret=expected_regrets(mine, limit))
    summary = summarise(mine, paper_level=get_level(str(level)).paper_figures, limit=limit)
    margin = equivalence_margin(limit, mine["scene_seed"].astype(int).unique())
    paired = paired_against(mine, "aif", margin=margin)
    return summary, paired, markdown_table(summary, paired, caption)


def caption(level: str, episodes: pd.DataFrame, commit: str | None = None) -> str:
    """The honest caption of one level's held-out table (``commit``: the code that ran
    episodes with no ``commit`` column of their own)."""
    mine = episodes[episodes["level"] == level]
    scenes = sorted(set(mine["scene_seed"]))
    commit = commit or git_commit()
    if "commit" in mine:  # records keep the commit that ran them: name each one
        ran = mine["commit"].fillna(commit).groupby(mine["agent"]).first()
        most = ran.value_counts().index[0]
        others = ", ".join(f"{agent} at {c}" for agent, c in ran.items() if c != most)
        commit = f"{most}" + (f" ({others})" if others else "")
    return (
        f"Steps-to-goal on level {level}, the {len(scenes)} test scenes ({scenes[0]}-{scenes[-1]}), "
        "each with its fixed target colour; view-bank backend; learned agents' default "
        "checkpoints (training seed 0), policy seed 0; failures count at the 50-step limit. "
        "95% CI: percentile bootstrap of the mean over scenes (10,000 resamples, seed 0). "
        "Against aif: Wilcoxon signed-rank on per-scene steps; 'p (Holm)' corrects it over the "
        f"family of every agent of this table against aif. {TOST_CAPTION} 'regret': mean steps minus bayes's expected "
        "steps on these scenes' target colours; 'expected regret': the mean over episodes of "
        "the summed decision gaps Q*(b, a) - V*(b) of the exact Bayes-optimal plan (b: the "
        "perfect-perception belief after the episode's views), with a bootstrap 95% CI "
        "(analysis.regret); blank for the "
        f"oracle, whose choices depend on the goal it is told.{not_run(level, mine)}"
        f"{known_failures(level, mine)} Made by "
        f"analysis.heldout on {time.strftime('%Y-%m-%d')}; episodes run at commit {commit}, "
        f"{platform.machine()}."
    )


NOT_RUN_WHY: dict[str, str] = {}
"""Why an agent of a level has no test-split row, where that is known."""


def known_failures(level: str, episodes: pd.DataFrame) -> str:
    """The caption's sentence giving the measured reason of each agent here that the
    registry records as failing the level (``AgentSpec.failures``; "": none)."""
    failing = [
        f"{a} ({episodes.loc[episodes['agent'] == a, 'success'].mean():.0%} success): {why}"
        for a in table_order(set(episodes["agent"]))
        if (why := failure_reason(a, level))
    ]
    return f" Why it fails here: {'; '.join(failing)}." if failing else ""


def not_run(level: str, episodes: pd.DataFrame) -> str:
    """The caption's sentence naming the level's agents without episodes here ("": none)."""
    ran = set(episodes["agent"])
    missing = [a for a in agents_for(level) if a not in ran]
    if not missing:
        return ""
    named = ", ".join(f"{a} ({NOT_RUN_WHY[a]})" if a in NOT_RUN_WHY else a for a in missing)
    return f" Not run on the test split: {named}."


def _gaps(level: str, rows: pd.DataFrame) -> pd.Series:
    return pd.Series(expected_regrets(rows, Limit.of_level(level)), index=rows.index)


def expected_regret_column(episodes: pd.DataFrame, workers: int) -> pd.Series:
    """Each episode's expected regret (``analysis.regret``), one (level, agent) group per
    task, in ``workers`` 1-thread processes (the gaps on ``large`` take seconds a scene)."""
    groups = [(str(lv), rows) for (lv, _), rows in episodes.groupby(["level", "agent"])]
    if workers <= 1:
        parts = [_gaps(lv, rows) for lv, rows in tqdm(groups, desc="expected regret")]
    else:
        import multiprocessing

        with multiprocessing.get_context("forkserver").Pool(workers) as pool:
            jobs = [pool.apply_async(_gaps, group) for group in groups]
            parts = [job.get() for job in tqdm(jobs, desc="expected regret")]
    return pd.concat(parts).reindex(episodes.index)


def with_records(
    episodes: pd.DataFrame | None, record_paths: list[Path]
) -> tuple[pd.DataFrame, dict[tuple[str, str, int], ResultRecord]]:
    """The sweeps' ``episodes`` (None: none) joined with the default-checkpoint episodes of
    the result records at ``record_paths`` (files or folders of them), and the records kept,
    by (level, agent, policy seed).

    A (level, agent, policy seed) the sweeps ran replaces that record, printed; records of
    other training seeds than 0 are left out, as ``load_sweeps`` leaves them out.
    """
    files = record_files(record_paths)
    recorded, records = merge(files)
    ran: set[tuple[str, str, int]] = set()
    if episodes is not None:
        ran = set(zip(episodes["level"], episodes["agent"], episodes["policy_seed"], strict=True))
    kept: dict[tuple[str, str, int], ResultRecord] = {}
    for record in records:
        run = (record.level, record.agent, record.policy_seed)
        if record.training_seed != 0:
            continue
        if run in ran:
            print(
                f"{record.agent} on {record.level} (policy seed {record.policy_seed}): "
                "the sweep's episodes replace its record"
            )
            continue
        kept[run] = record
    runs = list(zip(recorded["level"], recorded["agent"], recorded["policy_seed"], strict=True))
    recorded = recorded[[run in kept for run in runs]]  # kept: training seed 0 only
    recorded = recorded.assign(
        commit=[
            kept[run].commit
            for run in zip(
                recorded["level"], recorded["agent"], recorded["policy_seed"], strict=True
            )
        ]
    ).drop(columns=["scenes"])
    if episodes is None:
        return recorded.reset_index(drop=True), kept
    return pd.concat([episodes, recorded], ignore_index=True), kept


def write_records(
    episodes: pd.DataFrame,
    folder: Path,
    kept: dict[tuple[str, str, int], ResultRecord] | None = None,
) -> None:
    """One result record per (level, agent, policy seed): a kept record as it was, the
    others with their sweep's commit (the ``commit`` column) and scene source."""
    provenances: dict[str, dict[str, Any]] = {}
    groups = episodes.groupby(["level", "agent", "policy_seed"], sort=False)
    for (level, agent, policy_seed), mine in groups:
        run = (str(level), str(agent), int(policy_seed))
        if kept and run in kept:
            write_record(kept[run], folder)
            continue
        sweep = str(mine["sweep"].iloc[0])
        if sweep not in provenances:  # one read per sweep folder
            provenances[sweep] = json.loads((Path(sweep) / "provenance.json").read_text())
        key = _run_key(level, agent, mine["training_seed"].iloc[0])
        entry = provenances[sweep][key]
        write_record(sweep_record(mine, entry, int(policy_seed), training_seed=0), folder)


def sweep_record(
    mine: pd.DataFrame, entry: dict[str, Any], policy_seed: int, training_seed: int
) -> ResultRecord:
    """The result record of one sweep run's episodes (one level and agent, a ``commit``
    column), ``entry`` its ``provenance.json`` entry: the scenes named ``test`` where they
    are the test split, else by their range and count."""
    ran = set(mine["scene_seed"])
    test = set(parse_seeds("test"))
    scenes = "test" if ran == test else f"{min(ran)}-{max(ran)} ({len(ran)} scenes)"
    return make_record(
        get_agent(str(mine["agent"].iloc[0])),
        str(mine["level"].iloc[0]),
        mine,
        scenes,
        entry["scenes"],
        policy_seed,
        training_seed=training_seed,
        commit=str(mine["commit"].iloc[0]),
        checkpoint_sha256=entry["checkpoint_sha256"],
    )


@dataclass
class HeldoutArgs:
    """The held-out comparison's tables from sweeps and result records."""

    sweeps: list[Path] = field(default_factory=list)
    """Sweep folders."""
    records: list[Path] = field(default_factory=list)
    """Result records (files or folders) to rebuild the tables from; a sweep's (level,
    agent) replaces its record."""
    out: Path = OUT
    """Where the tables go."""
    commit: str | None = None
    """The commit that ran sweeps that recorded none in their commits.json (older sweeps;
    default: this checkout)."""
    sweep_commit: Annotated[list[tuple[Path, str]], tyro.conf.UseAppendAction] = field(
        default_factory=list
    )
    """FOLDER COMMIT: the commit that ran one sweep that recorded none, where it differs
    from --commit (repeatable)."""


def main(argv: list[str] | None = None) -> None:
    args = parse_args(HeldoutArgs, argv, "analysis.heldout")
    for folder in args.sweeps:
        if not (folder / "shards").is_dir():
            raise UserError(f"{folder} is not a sweep folder (no shards/): run analysis.sweep")
    if not args.sweeps and not args.records:
        raise UserError("give --sweeps, --records or both")
    episodes = load_sweeps(args.sweeps) if args.sweeps else None
    if episodes is not None:
        episodes["expected_regret"] = expected_regret_column(episodes, free_cores())
        ran_at = {str(Path(folder)): commit for folder, commit in args.sweep_commit}
        unknown = set(ran_at) - {str(folder) for folder in args.sweeps}
        if unknown:
            raise UserError(f"--sweep-commit names folders not in --sweeps: {sorted(unknown)}")
        episodes["commit"] = sweep_commits(episodes, ran_at, args.commit)
    kept: dict[tuple[str, str, int], ResultRecord] = {}
    if args.records:
        episodes, kept = with_records(episodes, args.records)
    assert episodes is not None
    args.out.mkdir(parents=True, exist_ok=True)
    levels = [level for level in LEVELS if level in set(episodes["level"])]
    first = episodes[episodes["policy_seed"] == 0]  # the tables: policy seed 0, as before
    spread = policy_seed_spread(episodes)
    summaries, pairs = [], []
    for level in levels:
        summary, paired, table = level_tables(first, level, caption(level, first, args.commit))
        summaries.append(summary.assign(level=level))
        pairs.append(paired.assign(level=level))
        if len(spread) and (spread["level"] == level).any():
            table += "\n" + spread_markdown(spread[spread["level"] == level])
        atomic_write_text(args.out / f"heldout_{level}.md", table)
    summary = pd.concat(summaries, ignore_index=True)
    paired = pd.concat(pairs, ignore_index=True)
    atomic_write(args.out / "heldout_summary.csv", lambda p: summary.to_csv(p, index=False))
    atomic_write(args.out / "heldout_paired.csv", lambda p: paired.to_csv(p, index=False))
    if len(spread):
        path = args.out / "heldout_policy_seeds.csv"
        atomic_write(path, lambda p: spread.to_csv(p, index=False))
    write_records(episodes, args.out / "records", kept)
    print(f"{len(episodes)} episodes on {levels}: tables in {args.out}")


if __name__ == "__main__":
    run_cli(main)
