"""``python -m analysis.sweep train``: the suite's own training commands, one Ray task per
(agent, level, training seed).

    python -m analysis.sweep train --levels paper --agents aif ppo --training-seeds 1-4 --ship

Nothing about training changes, only where it runs: each task runs the recipe of
``analysis/recipes.toml`` as a subprocess (``python -m aif.train ...`` or ``python -m
baselines.ppo train ...``) with ``--seed`` and a runs folder added, writing its normal run
folder (config, command, log) under ``--runs-dir/<level>/`` and its output to
``<run>.log`` beside it. With ``--ship`` the trained model is exported to the checkpoint
the comparison and the sweep load for that seed (``AgentSpec.checkpoint_for``). A seed
whose checkpoint is already shipped is skipped unless ``--retrain`` is given.
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from tqdm import tqdm

from analysis.agents import AGENTS
from analysis.ray_cluster import check_num_cpus, start_ray
from analysis.recipes import RECIPES, Recipe, load_recipes
from envs.errors import UserError
from envs.levels import Level, get_level
from envs.runs import parse_args
from envs.splits import parse_seeds, unique_in_order

PYTHON = "{python}"
"""Stands for the interpreter of the process that runs a job (a cluster node's own)."""
REPO = Path(__file__).resolve().parent.parent


@dataclass
class TrainSweepArgs:
    """Train learned agents for several seeds as Ray tasks (the suite's own commands)."""

    levels: list[str] = field(default_factory=lambda: ["paper"])
    """Task levels to train on."""
    agents: list[str] = field(default_factory=lambda: ["aif", "ppo"])
    """Learned agents with a recipe in analysis/recipes.toml (aif: its map model; ppo)."""
    training_seeds: str = "1-4"
    """Seeds to train: '1-4' or '0,3'."""
    runs_dir: Path = Path("runs/sweep")
    """Parent of the run folders (``<runs_dir>/<level>/<task>__<agent>__<seed>__<time>``)."""
    ship: bool = False
    """Export each trained model to its shipped checkpoint path for that seed."""
    retrain: bool = False
    """Train seeds whose checkpoint is already shipped too (and overwrite it with --ship)."""
    engine: str = "ray"
    """ray: Ray tasks (one CPU each); local: one after another in this process."""
    num_cpus: int | None = None
    """CPUs of the local Ray instance (default: all); not with --address."""
    address: str | None = None
    """Address of an existing Ray cluster instead of a local one."""
    dry_run: bool = False
    """Print the commands and exit."""
    recipes: Path = RECIPES
    """The recipes file (analysis/recipes.toml)."""


class TrainJob(NamedTuple):
    agent: str
    level: str
    seed: int
    commands: list[list[str]]
    log: Path


def plan_jobs(args: TrainSweepArgs) -> list[TrainJob]:
    """The training jobs and their exact commands; refuses what cannot run."""
    if args.engine not in ("ray", "local"):
        raise UserError(f"--engine must be ray or local, got {args.engine!r}")
    if args.ship and args.address is not None:
        raise UserError(
            "--ship writes into this checkout, but on a cluster a job runs on another node: "
            "train there without --ship, then export the run folders here"
        )
    recipes = load_recipes(args.recipes)
    unknown = sorted(set(recipes) - set(AGENTS))
    if unknown:
        raise UserError(f"{args.recipes}: recipes for agents the registry lacks: {unknown}")
    seeds = parse_seeds(args.training_seeds)
    jobs = []
    for name in unique_in_order(args.levels, "--levels"):
        level = get_level(name)  # where a level's name enters
        for agent in unique_in_order(args.agents, "--agents", choices=list(recipes)):
            recipe = recipes.get(agent, {}).get(level)
            if recipe is None:
                have = [f"{a}/{lv.name}" for a, lvs in recipes.items() for lv in lvs]
                raise UserError(f"no training recipe for {agent} on {name!r}; recipes: {have}")
            named = [Path(a) for a in recipe.command if a.endswith(".npz")]
            for path in [*named, *recipe.bank_files(level)]:
                if not (REPO / path).exists():
                    raise UserError(
                        f"{agent} on {name!r} trains on {path}, which is missing: "
                        "render it first (make banks, make banks-levels)"
                    )
            spec = AGENTS[agent]
            for seed in seeds:
                target = spec.checkpoint_for(name, seed)
                assert target is not None  # a recipe exists only for learned agents
                if not args.retrain and (target.exists() or target.with_suffix(".json").exists()):
                    print(f"skip {agent}/{level}/seed {seed}: {target} is shipped", file=sys.stderr)
                    continue
                jobs.append(job(agent, level, seed, recipe, target, args))
    return jobs


def job(
    agent: str, level: Level, seed: int, recipe: Recipe, target: Path, args: TrainSweepArgs
) -> TrainJob:
    runs = (args.runs_dir / level.name).resolve()
    stem = target.with_suffix("") if target.suffix == ".zip" else target
    train = [
        PYTHON,
        "-m",
        *recipe.argv(level),
        "--seed",
        str(seed),
        recipe.runs_dir_flag,
        str(runs),
    ]
    commands = [train]
    if args.ship and recipe.export_flag is not None:
        train += [recipe.export_flag, str(stem)]
    elif args.ship and recipe.export_command is not None:
        # the run folder is only known after training: "{run}" is the newest of this seed
        commands.append([PYTHON, "-m", *recipe.export_command, "--run", "{run}", "--to", str(stem)])
    log = runs / f"{agent}__seed{seed}.log"
    return TrainJob(agent, level.name, seed, commands, log)


def run_job(job: TrainJob) -> str:
    """Run one job's commands (in a Ray worker or here); its output goes to ``job.log``."""
    job.log.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    pattern = f"*__{job.agent}__{job.seed}__*"
    before = set(job.log.parent.glob(pattern))
    with job.log.open("a") as log:
        for command in job.commands:
            if "{run}" in command:  # the one run folder this job's training made
                new = sorted(set(job.log.parent.glob(pattern)) - before)
                if len(new) != 1:
                    raise UserError(
                        f"{job.agent}/{job.level}/seed {job.seed}: expected one new run folder "
                        f"{pattern} in {job.log.parent}, found {len(new)}; export it by hand"
                    )
                command = [str(new[0]) if a == "{run}" else a for a in command]
            command = [sys.executable if a == PYTHON else a for a in command]
            log.write(" ".join(command) + "\n")
            log.flush()
            done = subprocess.run(command, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
            if done.returncode != 0:
                raise UserError(f"{job.agent}/{job.level}/seed {job.seed} failed; see {job.log}")
    return f"{job.agent}/{job.level}/seed {job.seed}: {time.perf_counter() - t0:.0f} s"


def train_sweep(args: TrainSweepArgs) -> list[str]:
    """Run the jobs; returns one line per finished job."""
    jobs = plan_jobs(args)
    if args.dry_run:
        return [
            " && ".join(
                " ".join(sys.executable if a == PYTHON else a for a in c) for c in j.commands
            )
            for j in jobs
        ]
    done: list[str] = []
    bar = tqdm(total=len(jobs), desc="training runs", unit="run")
    if args.engine == "local":
        for j in jobs:
            done.append(run_job(j))
            bar.update(1)
        bar.close()
        return done
    import ray

    started = start_ray(args.address, args.num_cpus)
    try:
        remote = ray.remote(num_cpus=1)(run_job)
        pending = [remote.remote(j) for j in jobs]
        failed: list[str] = []
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                try:
                    done.append(ray.get(ref))
                except Exception as exc:  # the other runs go on
                    failed.append(str(exc).strip().splitlines()[-1])
            bar.update(len(ready))
        if failed:
            raise UserError(f"{len(failed)} training run(s) failed: {'; '.join(failed)}")
    finally:
        bar.close()
        if started:
            ray.shutdown()
    return done


def main(argv: list[str]) -> None:
    args = parse_args(TrainSweepArgs, argv, "analysis.sweep train")
    if args.address is not None and args.num_cpus is not None:
        raise UserError("--num-cpus caps a local Ray instance; not with --address")
    check_num_cpus(args.num_cpus)
    for line in train_sweep(args):
        print(line)
