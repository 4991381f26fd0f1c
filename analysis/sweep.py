"""Sweeps on Ray: levels x agents x training seeds x scenes, from one machine to a cluster.

    python -m analysis.sweep --levels paper --agents aif ppo heuristic bayes \\
        --training-seeds 0-4 --scene-seeds test --out results/sweeps/seeds
    python -m analysis.sweep --address auto ...      # on an existing Ray cluster
    python -m analysis.sweep train --levels paper --agents aif ppo --training-seeds 1-4

The work is split into shards, one Ray task per (level, agent, training seed, scene
shard), each building its own env (a view bank by default) and agent, and running the
same episode loop as ``analysis.compare`` with the same per-scene episode seeds, so a
sweep's episodes equal a comparison's. Agents without training ignore the training seeds.
Each finished shard is written at once to ``<out>/shards/`` (atomic), so a killed sweep
resumes where it stopped: what is done is skipped, nothing is counted twice, and
``provenance.json`` (checkpoints, agent settings, task, code; per level, agent and seed)
refuses a resume that would mix conditions; ``commits.json`` names the commits whose code
ran each run's shards. ``--engine local`` runs the same shards in
this process without Ray (for debugging, and as the reference of the overhead benchmark).

Writes into ``--out``: ``episodes.csv`` (``analysis.compare``'s columns plus ``level`` and
``training_seed``), ``summary.csv`` (per level, agent and training seed), ``seeds.csv``
(across training seeds: mean of the seed means with its t-interval, scene interval, IQM),
``improvement.csv`` (probability that aif needs fewer steps) and ``table.md``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm import tqdm

from analysis.agents import BuildOptions, agents_for, check_agent_names, get_agent
from analysis.episodes import (
    SWEEP_COLUMNS,
    SWEEP_FIELDS,
    EpisodeFileError,
    check_episodes,
    read_episode_file,
)
from analysis.ray_cluster import check_num_cpus, start_ray
from analysis.regret import Limit, limit_expected_steps
from analysis.run_provenance import checkpoint_sha256, policy_code_sha256, scene_source
from analysis.seed_stats import across_seeds, improvement_table
from analysis.stats import summarise
from analysis.sweep_shards import Shard, ShardSettings, run_shard
from envs.errors import UserError
from envs.io import atomic_write, atomic_write_json, atomic_write_text
from envs.levels import bank_path, get_level
from envs.policy import check_policy_seed
from envs.runs import command_line, exclusive_folder, git_commit, parse_args, run_cli
from envs.splits import TRAINING_SPLITS, parse_seeds, refuse_splits, unique_in_order


@dataclass
class SweepArgs:
    """Run every (level, agent, training seed) on a scene set as Ray tasks; gather tables."""

    levels: list[str] = field(default_factory=lambda: ["paper"])
    """Task levels (``envs.levels.LEVELS``)."""
    agents: list[str] | None = None
    """Agents (default: every agent of ``analysis.agents`` that runs on each level); an
    agent that does not run on a level is skipped there, with a warning."""
    training_seeds: str = "0"
    """Training seeds of the learned agents: '0-4' or '0,2' (``AgentSpec.checkpoint_for``);
    an agent with fewer shipped seeds runs those it has, with a warning. Agents without
    training run once."""
    scene_seeds: str = "test"
    """Scenes: a split name (test, validation, dev), a range 'a-b' or a list; never train."""
    out: Path = Path("results/sweep")
    """Output folder (episodes.csv, summary.csv, seeds.csv, improvement.csv, table.md)."""
    banks: Path | None = None
    """Folder of the view banks, ``<banks>/<level>/<scene seeds>.npz`` (default: each
    level's ``envs.levels.bank_path``)."""
    shard_size: int = 50
    """Scenes per shard (one Ray task runs one agent and training seed on a shard)."""
    backend: str = "bank"
    """bank: each level's view bank of the scenes (``envs.levels.bank_path``, rendered once
    by this process if missing); live: ManiSkill rendering in every task."""
    engine: str = "ray"
    """ray: Ray tasks; local: the same shards one after another in this process."""
    num_cpus: int | None = None
    """CPUs of the local Ray instance it starts (default: all); not with --address."""
    address: str | None = None
    """Address of an existing Ray cluster ('auto', or 'ray://host:10001') instead of
    starting one here; its nodes need the suite installed (scripts/setup.sh) and the banks."""
    policy_seed: int = 0
    """Seed of the agents' own randomness (``envs.policy.episode_seed``), as in compare."""
    progress_bar: bool = True
    """Show shards finishing as a tqdm bar."""


def plan(args: SweepArgs) -> tuple[list[tuple[str, str, int | None]], list[int]]:
    """The (level, agent, training seed) runs and the scene seeds; refuses bad input."""
    if args.shard_size < 1:
        raise UserError(f"--shard-size must be at least 1, got {args.shard_size}")
    if args.address is not None and args.num_cpus is not None:
        raise UserError("--num-cpus caps a local Ray instance; not with --address")
    check_num_cpus(args.num_cpus)
    check_policy_seed(args.policy_seed)
    if args.engine not in ("ray", "local"):
        raise UserError(f"--engine must be ray or local, got {args.engine!r}")
    levels = unique_in_order(args.levels, "--levels")
    for level in levels:
        get_level(level)
    if args.agents is not None:
        check_agent_names(args.agents)
    training_seeds = parse_seeds(args.training_seeds)
    scenes = parse_seeds(args.scene_seeds)
    refuse_splits(scenes, TRAINING_SPLITS, "evaluation")
    runs: list[tuple[str, str, int | None]] = []
    for level in levels:
        names = (
            agents_for(level)
            if args.agents is None
            else unique_in_order(args.agents, "--agents", agents_for(level))
        )
        for name in names:
            spec = get_agent(name)
            if spec.on_request:
                raise UserError(f"{name} needs a user's file; run it with analysis.compare")
            if not spec.runs_on(level):
                warnings.warn(f"{name} does not run on level {level!r}: skipped", stacklevel=2)
                continue
            if not spec.learned:
                runs.append((level, name, None))
                continue
            shipped = spec.training_seeds(level)
            have = [s for s in training_seeds if s in shipped]
            if not have:
                raise UserError(
                    f"{name} on level {level!r} has no checkpoint of training seed(s) "
                    f"{training_seeds} (shipped: {shipped}); make them with python -m "
                    "analysis.sweep train"
                )
            if len(have) < len(training_seeds):
                warnings.warn(
                    f"{name} on level {level!r} has only training seeds {have} of "
                    f"{training_seeds}: it runs those",
                    stacklevel=2,
                )
            runs.extend((level, name, s) for s in have)
    if not runs:
        raise UserError("nothing to run: no agent runs on the chosen levels")
    return runs, scenes


def provenance(
    runs: list[tuple[str, str, int | None]], args: SweepArgs, scenes: dict[str, dict[str, str]]
) -> dict[str, Any]:
    """What each (level, agent, training seed) run's episodes depend on, keyed by run:
    the task, checkpoints, agent settings, code, and where the views come from
    (``scenes``: per level, ``analysis.run_provenance.scene_source``)."""
    code = policy_code_sha256()
    out: dict[str, Any] = {}
    for level, name, seed in runs:
        spec = get_agent(name)
        options = BuildOptions(level=level, training_seed=seed or 0)
        out[f"{level}/{name}/{seed}"] = dict(
            search_fingerprint=get_level(level).config.fingerprint(),
            backend=args.backend,
            scenes=scenes[level],
            policy_seed=args.policy_seed,
            checkpoint_sha256=checkpoint_sha256(spec, options),
            aif=dataclasses.asdict(spec.aif) if spec.aif else None,
            policy_code_sha256=code,
            **({"source": spec.source} if spec.source else {}),
        )
    return out


def merge_provenance(out: Path, current: dict[str, Any]) -> dict[str, Any]:
    """Refuse a resume where a run already in ``out`` was made under other conditions;
    runs new to the folder are added (a sweep may be extended by more seeds or agents)."""
    path = out / "provenance.json"
    saved = json.loads(path.read_text()) if path.exists() else {}
    if not path.exists() and any((out / "shards").glob("*.csv")):
        raise UserError(f"{out}/shards has results but no provenance.json; use a new --out")
    changed = sorted(k for k in set(saved) & set(current) if saved[k] != current[k])
    if changed:
        fields = sorted(
            {f for k in changed for f in current[k] if saved[k].get(f) != current[k][f]}
        )
        raise UserError(
            f"{out} holds episodes of {', '.join(changed[:3])} made with other "
            f"{', '.join(fields)}: resuming would mix them; use a new --out folder"
        )
    return {**saved, **current}


def record_commits(out: Path, shards: list[Shard], commit: str) -> dict[str, list[str]]:
    """Add ``commit`` to ``out/commits.json`` for each run with shards to run now: per run
    key (as in ``provenance.json``), every commit whose code ran some of its shards, in
    order. Kept apart from the provenance, which a resume must match: a commit that leaves
    the policy code alone may finish a sweep, and the records still name both."""
    path = out / "commits.json"
    commits: dict[str, list[str]] = json.loads(path.read_text()) if path.exists() else {}
    for key in dict.fromkeys(f"{s.level}/{s.agent}/{s.training_seed}" for s in shards):
        if commit not in commits.setdefault(key, []):
            commits[key].append(commit)
    atomic_write_json(path, commits)
    return commits


SWEEP_KEY = ("level", "agent", "training_seed", "scene_seed")


def load_done(out: Path) -> pd.DataFrame:
    """Every episode of the finished shards in ``out/shards``, every row checked
    (``analysis.episodes.check_episodes``: parses, obeys its level's task, matches its
    checksum) and no episode in two rows, within a shard or across shards."""
    files = sorted((out / "shards").glob("*.csv"))
    if not files:
        return pd.DataFrame(columns=SWEEP_COLUMNS)
    frames = []
    first_file: dict[tuple[Any, ...], Path] = {}
    for path in files:
        shard = check_episodes(
            read_episode_file(path, SWEEP_COLUMNS),
            path,
            SWEEP_FIELDS,
            SWEEP_KEY,
            lambda row: get_level(row["level"]).config,
        )
        for ident in shard[list(SWEEP_KEY)].itertuples(index=False, name=None):
            ident = tuple(None if pd.isna(v) else v for v in ident)
            if ident in first_file:
                raise EpisodeFileError(
                    f"{path} repeats an episode of {first_file[ident]} "
                    f"({dict(zip(SWEEP_KEY, ident, strict=True))}); delete one of the two files"
                )
            first_file[ident] = path
        frames.append(shard)
    return pd.concat(frames, ignore_index=True)


def make_shards(
    runs: list[tuple[str, str, int | None]], scenes: list[int], done: pd.DataFrame, size: int
) -> list[Shard]:
    """Shards of the episodes not yet done (whatever shard size made those)."""
    finished = set(
        zip(
            done["level"],
            done["agent"],
            [None if pd.isna(s) else int(s) for s in done["training_seed"]],
            done["scene_seed"].astype(int),
            strict=True,
        )
    )
    shards = []
    for level, agent, seed in runs:
        todo = [s for s in scenes if (level, agent, seed, s) not in finished]
        for i in range(0, len(todo), size):
            shards.append(Shard(level, agent, seed, tuple(todo[i : i + size])))
    return shards


def ensure_banks(
    args: SweepArgs, levels: list[str], scenes: list[int]
) -> tuple[dict[str, str], dict[str, dict[str, str]]]:
    """Each level's view bank of the scenes, rendered here once if missing (absolute paths,
    so Ray workers find them whatever their working folder), and each level's
    ``analysis.run_provenance.scene_source`` (the bank's checksum, or the live renderer's versions)."""
    if args.backend != "bank":
        return {}, {level: scene_source(None) for level in levels}
    from envs.view_bank import ViewBank, render_bank

    banks, sources = {}, {}
    for level in levels:
        default = bank_path(level, args.scene_seeds)
        # absolute (Ray workers start in other folders), its own name kept: a node's
        # YOLO_BANKS folder holds it under that name
        path = (default if args.banks is None else args.banks / level / default.name).absolute()
        config = get_level(level).config
        if path.exists():
            bank = ViewBank.load(path, expect=config)
            absent = sorted(set(scenes) - set(bank.seeds.tolist()))
            if absent:
                raise UserError(f"view bank {path} lacks scene seeds {absent[:5]}")
        else:
            bank = render_bank(scenes, config, path)
        banks[level] = str(path)
        sources[level] = scene_source(bank)
    return banks, sources


def execute(shards: list[Shard], settings: ShardSettings, args: SweepArgs, out: Path) -> None:
    """Run the shards on Ray (or here), writing each one's episodes as it finishes."""
    bar = tqdm(total=len(shards), desc="shards", unit="shard", disable=not args.progress_bar)

    def finish(shard: Shard, rows: list[dict[str, Any]]) -> None:
        frame = pd.DataFrame(rows, columns=SWEEP_COLUMNS)
        atomic_write(out / "shards" / f"{shard.key}.csv", lambda p: frame.to_csv(p, index=False))
        bar.update(1)
        bar.set_postfix_str(f"{shard.level}/{shard.agent}/{shard.training_seed}")

    if args.engine == "local":
        for shard in shards:
            finish(shard, run_shard(shard, settings))
        bar.close()
        return
    import ray

    started = start_ray(args.address, args.num_cpus)
    try:
        remote = ray.remote(num_cpus=1)(run_shard)
        # the workers of the local instance started here read the driver's files
        copies: dict[str, Any] | None = None
        if not started or args.address or os.environ.get("RAY_ADDRESS"):
            # nested in a dict, the references reach the tasks unresolved: a node fetches
            # a bank's bytes only if it lacks the file
            banks = settings.banks.items() if shards else ()
            copies = {level: ray.put(Path(path).read_bytes()) for level, path in banks}
        pending = {remote.remote(shard, settings, copies): shard for shard in shards}
        failed: list[str] = []
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                shard = pending.pop(ref)
                try:
                    finish(shard, ray.get(ref))
                except Exception as exc:  # the others go on; finished shards are kept
                    failed.append(f"{shard.key}: {str(exc).strip().splitlines()[-1]}")
        if failed:
            raise RuntimeError(
                f"{len(failed)} shard(s) failed (the rest are saved; rerun to retry): {failed[0]}"
            )
    finally:
        bar.close()
        if started:
            ray.shutdown()


def gather(
    out: Path, done: pd.DataFrame, runs: list[tuple[str, str, int | None]], scenes: list[int]
) -> str:
    """Write episodes.csv, summary.csv, seeds.csv, improvement.csv and table.md of the
    sweep's own runs and scenes (a folder may hold more); returns the Markdown table."""
    wanted = {(lv, a, s) for lv, a, s in runs}
    chosen = set(scenes)
    seeds_col = [None if pd.isna(s) else int(s) for s in done["training_seed"]]
    mask = [
        (lv, a, s) in wanted and int(sc) in chosen
        for lv, a, s, sc in zip(
            done["level"], done["agent"], seeds_col, done["scene_seed"], strict=True
        )
    ]
    episodes = done[mask].sort_values(["level", "agent", "training_seed", "scene_seed"])
    atomic_write(out / "episodes.csv", lambda p: episodes.to_csv(p, index=False))
    summaries = []
    for (level, _agent, seed), group in episodes.groupby(
        ["level", "agent", "training_seed"], dropna=False, sort=False
    ):
        row = summarise(
            group, paper_level=get_level(str(level)).paper_figures, limit=Limit.of_level(level)
        )
        summaries.append(row.assign(level=level, training_seed=seed))
    summary = pd.concat(summaries, ignore_index=True)
    optimum = {  # bayes's expected steps on the scenes (analysis.regret), per level
        level: float(limit_expected_steps(Limit.of_level(level), scenes).mean())
        for level in episodes["level"].unique()
    }
    summary = summary[
        ["level", "training_seed", *[c for c in summary if c not in ("level", "training_seed")]]
    ]
    atomic_write(out / "summary.csv", lambda p: summary.to_csv(p, index=False))
    seeds = across_seeds(episodes)
    seeds["regret"] = seeds["mean_of_means"] - seeds["level"].map(optimum)
    atomic_write(out / "seeds.csv", lambda p: seeds.to_csv(p, index=False))
    improvement = improvement_table(episodes)
    atomic_write(out / "improvement.csv", lambda p: improvement.to_csv(p, index=False))
    table = seeds_table(seeds, improvement, len(scenes))
    atomic_write_text(out / "table.md", table)
    return table


def seeds_table(seeds: pd.DataFrame, improvement: pd.DataFrame, n_scenes: int) -> str:
    """The across-seed table as Markdown, with its caption."""
    poi = {(r.level, r.agent): r.p_reference_better for r in improvement.itertuples()}
    lines = [
        "| level | agent | seeds | mean steps (mean of seed means) | 95% CI across seeds | 95% CI across scenes | per-seed means | IQM [95% CI] | regret | P(aif better) |",
        "|---|---|---:|---:|---|---|---|---|---:|---:|",
    ]

    def ci(low: float, high: float) -> str:
        return "" if pd.isna(low) else f"[{low:.2f}, {high:.2f}]"

    for r in seeds.itertuples():
        p = poi.get((r.level, r.agent))
        lines.append(
            f"| {r.level} | {r.agent} | {r.n_seeds} | {r.mean_of_means:.2f} | "
            f"{ci(r.seed_ci_low, r.seed_ci_high)} | {ci(r.scene_ci_low, r.scene_ci_high)} | "
            f"{r.seed_means if r.n_seeds > 1 else ''} | {r.iqm:.2f} {ci(r.iqm_ci_low, r.iqm_ci_high)} | "
            f"{'' if pd.isna(r.regret) else f'{r.regret:+.2f}'} | {'' if p is None else f'{p:.2f}'} |"
        )
    caption = (
        f"Steps-to-goal over {n_scenes} scenes, each with its fixed target colour; failures count "
        "at the step limit. Learned agents: one row over their training seeds; 'mean steps' is the "
        "mean over seeds of each seed's mean, 'CI across seeds' a Student-t interval over those "
        "seed means (the seeds are the independent units), 'CI across scenes' a bootstrap of the "
        "mean over scenes of the seed-averaged steps. IQM: interquartile mean of all (seed, scene) "
        "episodes with a bootstrap interval resampling seeds and scenes (2,000 resamples). "
        "P(aif better): probability that aif needs fewer steps than the agent on a scene (ties "
        "half), over every pair of training seeds, averaged over scenes (Agarwal et al. 2021). "
        "Regret: mean steps minus bayes's expected steps (the level's limit) on the same scenes' "
        "target colours. "
        f"Made by analysis.sweep on {time.strftime('%Y-%m-%d')}, {os.cpu_count()} CPU cores."
    )
    return "\n".join(lines) + "\n\n" + caption + "\n"


def sweep(args: SweepArgs, argv: list[str] | None = None) -> str:
    """Run a sweep (resuming one in ``args.out``); returns the across-seed Markdown table."""
    runs, scenes = plan(args)
    levels = list(dict.fromkeys(level for level, _, _ in runs))
    with exclusive_folder(args.out, "sweep folder"):
        banks, sources = ensure_banks(args, levels, scenes)
        current = provenance(runs, args, sources)
        merged = merge_provenance(args.out, current)
        atomic_write_json(args.out / "provenance.json", merged)
        settings = ShardSettings(
            args.backend,
            banks,
            args.scene_seeds,
            args.policy_seed,
            sources,
            tuple(os.path.abspath(p or os.curdir) for p in sys.path),
        )
        shards = make_shards(runs, scenes, load_done(args.out), args.shard_size)
        print(
            f"{len(runs)} runs x {len(scenes)} scenes: {len(shards)} shards to run",
            file=sys.stderr,
        )
        record_commits(args.out, shards, git_commit())
        execute(shards, settings, args, args.out)
        atomic_write_text(args.out / "command.txt", command_line("analysis.sweep", argv) + "\n")
        return gather(args.out, load_done(args.out), runs, scenes)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["train"]:
        from analysis.sweep_train import main as train_main

        train_main(argv[1:])
        return
    args = parse_args(SweepArgs, argv, "analysis.sweep")
    t0 = time.perf_counter()
    print(sweep(args, argv))
    print(
        f"total wall time {time.perf_counter() - t0:.1f} s; results in {args.out}", file=sys.stderr
    )


if __name__ == "__main__":
    run_cli(main)
