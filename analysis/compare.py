"""The main job: every agent on the 30 held-out validation scenes, and the comparison tables.

    python -m analysis.compare                                  # all agents, live ManiSkill task
    python -m analysis.compare --agents aif grid --backend bank --scene-seeds 10000-10039

Writes into ``--out``:
  episodes.csv   one row per (agent, scene): steps, success, poses, travel_m, decision_s
  records/       <level>__<agent>.json: one result record per agent (analysis.records)
  summary.csv    per agent: mean/median steps, 95% bootstrap CI, success rate, travel, paper figure
  table.md       the same as Markdown, with a paired Wilcoxon test of each agent against aif
  steps_ecdf.png distribution of steps-to-goal per agent
  timing.csv     per agent: seconds spent in its episodes (episode_s, summed over the
                 worker threads that ran them) and the episodes run
Episodes are saved as they finish (atomic rewrite), so a killed run resumes without
losing or repeating an episode. One process writes a folder at a time (a second one is
refused), each episode's agent seed comes from its scene seed alone
(``envs.policy.episode_seed``), and ``provenance.json`` holds everything else that
decides an episode (checkpoints, agent settings, code), checked on every resume.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import platform
import queue
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import pandas as pd
from tqdm import tqdm

from analysis.agents import (
    agents_for,
    build_policy,
    check_agent_names,
    get_agent,
)
from analysis.compare_args import CompareArgs
from analysis.ecdf import plot_ecdf
from analysis.episodes import (
    EPISODE_COLUMNS,
    EPISODE_FIELDS,
    check_episodes,
    read_episode_file,
    with_checksum,
)
from analysis.records import make_record, write_record
from analysis.regret import Limit, expected_regrets
from analysis.run_provenance import (
    build_options,
    check_provenance,
    overrides_of,
    provenance,
)
from analysis.stats import (
    TOST_CAPTION,
    equivalence_margin,
    markdown_table,
    paired_against,
    summarise,
)
from envs.config import SearchConfig
from envs.errors import UserError
from envs.io import atomic_write, atomic_write_text
from envs.levels import bank_path, get_level, resolve_config, results_dir
from envs.policy import check_policy_seed, episode_seed, run_episode
from envs.runs import (
    WORKER_THREADS,
    command_line,
    exclusive_folder,
    parse_args,
    run_cli,
)
from envs.splits import (
    SPLITS,
    TRAINING_SPLITS,
    parse_seeds,
    refuse_splits,
    target_for,
    unique_in_order,
)
from envs.threads import GLOBAL_RANDOM_STREAM, configure_threads

if TYPE_CHECKING:
    from envs.view_bank import ViewBank


def load_episodes(path: Path, config: SearchConfig) -> pd.DataFrame:
    """The episodes kept from an earlier run into the same folder, every row checked
    (``analysis.episodes.check_episodes``: parses, obeys the task, matches its checksum,
    one row per agent and scene); empty if there is no file yet."""
    if not path.exists():
        return pd.DataFrame(columns=EPISODE_COLUMNS)
    df = read_episode_file(path, EPISODE_COLUMNS)
    return check_episodes(df, path, EPISODE_FIELDS, ("agent", "scene_seed"), lambda _: config)


def save_episodes(path: Path, df: pd.DataFrame) -> None:
    atomic_write(path, lambda p: df.to_csv(p, index=False))


def make_env(args: CompareArgs, seeds: list[int]) -> Any:
    return open_env(args.level, args.backend, args.bank, args.search, seeds, args.scene_seeds)


def open_env(
    level: str,
    backend: str,
    bank: Path | None,
    search: SearchConfig,
    seeds: list[int],
    scene_spec: str,
) -> Any:
    """The env episodes run in: the live task, or a view bank holding ``seeds``: ``bank``
    if given, else the level's default bank of ``scene_spec``; where that is not rendered,
    the rendered bank of an evaluation split holding every seed (``--scene-seeds
    20000-20004`` reads the validation bank), and only then a new one, rendered."""
    if backend == "live":
        import gymnasium as gym

        import envs  # noqa: F401

        return gym.make(get_level(level).env_id, search_config=search)
    if backend != "bank":
        raise UserError(f"--backend must be live or bank, got {backend!r}")
    from envs.view_bank import ViewBank, ViewBankSearchEnv, render_bank

    path = bank or bank_path(level, scene_spec)
    if bank is None and not path.exists():
        split_bank = split_bank_holding(level, seeds, search)
        if split_bank is not None:
            return ViewBankSearchEnv(split_bank)
    if path.exists():
        loaded = ViewBank.load(path, expect=search)
        absent = sorted(set(seeds) - set(loaded.seeds.tolist()))
        if absent:
            raise UserError(
                f"view bank {path} lacks scene seeds {absent[:5]}; render one with those seeds"
            )
    else:
        loaded = render_bank(seeds, search, path)
    return ViewBankSearchEnv(loaded)


def split_bank_holding(level: str, seeds: list[int], search: SearchConfig) -> ViewBank | None:
    """The level's rendered bank of an evaluation split that holds every one of ``seeds``
    and was made for ``search``, loaded (None: none is rendered). Its views of a scene are
    the ones a bank of that scene alone holds, so the episodes are the same."""
    from envs.view_bank import ViewBank, ViewBankError

    wanted = set(seeds)
    for split, split_seeds in SPLITS.items():
        candidate = bank_path(level, split)
        if split in TRAINING_SPLITS or not wanted <= set(split_seeds) or not candidate.exists():
            continue
        try:
            loaded = ViewBank.load(candidate, expect=search)
        except ViewBankError:  # another configuration's, or damaged: not these scenes
            continue
        if wanted <= set(loaded.seeds.tolist()):
            return loaded
    return None


def episode_row(agent: str, scene_seed: int, result: Any) -> dict[str, Any]:
    """One row of ``episodes.csv`` (``EPISODE_COLUMNS``, checksum included) from an
    ``EpisodeResult``."""
    return with_checksum(episode_fields(agent, scene_seed, result), EPISODE_FIELDS)


def episode_fields(agent: str, scene_seed: int, result: Any) -> dict[str, Any]:
    """An ``EpisodeResult``'s ``EPISODE_FIELDS``, rounded as they are stored."""
    return dict(
        agent=agent,
        scene_seed=scene_seed,
        target=result.target,
        steps=result.steps,
        success=result.success,
        poses=" ".join(map(str, result.poses)),
        travel_m=round(result.travel_m, 6),
        decision_s=round(result.decision_s, 6),
        goal_index=result.goal_index,
    )


@dataclass
class Worker:
    """One worker's env and the policies built on it (an agent keeps episode state, so no
    two workers share a policy)."""

    env: Any
    policies: dict[str, Any] = field(default_factory=dict)

    def run(
        self, args: CompareArgs, agent: str, scenes: list[int]
    ) -> tuple[str, list[dict[str, Any]], float]:
        """Run ``agent`` on ``scenes``: its rows and their wall time."""
        if agent not in self.policies:  # a model's construction draws its initial weights
            with GLOBAL_RANDOM_STREAM:  # from torch's global stream (then loads its own)
                self.policies[agent] = build_policy(
                    agent, self.env, args.search, build_options(args)
                )
        rows, start = [], time.perf_counter()
        for seed in scenes:
            result = run_episode(
                self.env,
                self.policies[agent],
                seed,
                target=target_for(seed),
                policy_seed=episode_seed(seed, args.policy_seed),
            )
            rows.append(episode_row(agent, seed, result))
        return agent, rows, time.perf_counter() - start


class SerialEnv(gym.Wrapper):
    """An env whose resets and steps hold ``envs.threads.GLOBAL_RANDOM_STREAM``: the worker
    threads' decisions overlap, their calls into SAPIEN and PhysX (a millisecond a step)
    never do, nor ManiSkill's reseeding of torch's global stream (around each reset) with a
    sampling agent's draws from it (or a policy's construction, ``Worker.run``)."""

    def reset(self, **kwargs: Any) -> Any:
        with GLOBAL_RANDOM_STREAM:
            return self.env.reset(**kwargs)

    def step(self, action: Any) -> Any:
        with GLOBAL_RANDOM_STREAM:
            return self.env.step(action)


def make_workers(args: CompareArgs, seeds: list[int], workers: int) -> list[Worker]:
    """``workers`` envs, made one after another in this thread. On the live task the first
    pays the renderer's start-up (SAPIEN computes its BRDF lookup table, about 10 s of one
    core), which the others share: one process holds them all."""
    if workers <= 1:
        return [Worker(make_env(args, seeds))]
    made: list[Worker] = []
    try:
        for _ in range(workers):
            made.append(Worker(SerialEnv(make_env(args, seeds))))
    except BaseException:  # the envs already made are closed, not left to the interpreter
        for worker in made:
            worker.env.close()
        raise
    return made


class _Stopped(Exception):
    """An episode not started because an earlier one raised (``run_jobs``)."""


def run_jobs(
    args: CompareArgs, todo: list[tuple[str, int]], workers: list[Worker]
) -> Iterator[tuple[str, list[dict[str, Any]], float]]:
    """The episodes of ``todo`` as (agent, rows, wall seconds), one episode each, in
    ``todo``'s order: here with one worker; else in one thread per worker, each taking the
    next episode (torch releases the GIL in its operations, so the threads' decisions run on
    the cores side by side)."""
    if len(workers) == 1:
        for agent, seed in todo:
            yield workers[0].run(args, agent, [seed])
        return
    idle: queue.SimpleQueue[Worker] = queue.SimpleQueue()
    for worker in workers:
        idle.put(worker)
    failed: list[BaseException] = []  # the first episode that raised: no other starts after it

    def job(agent: str, seed: int) -> tuple[str, list[dict[str, Any]], float]:
        if failed:
            raise _Stopped
        worker = idle.get()  # as many threads as workers: one is always free
        try:
            return worker.run(args, agent, [seed])
        except BaseException as error:
            failed.append(error)
            raise
        finally:
            idle.put(worker)

    # one episode a job: an aif-explore episode costs 100 times a grid search's, and the
    # last jobs of a few long chunks left one worker idle
    pool = concurrent.futures.ThreadPoolExecutor(len(workers), thread_name_prefix=WORKER_THREADS)
    interrupted = False
    try:
        pending = [pool.submit(job, a, s) for a, s in todo]
        for future in pending:  # in submission order: the file grows in the table's order
            try:
                result = future.result()
            except _Stopped:  # an episode after the failed one: raise the failure itself
                raise failed[0] from None
            yield result
    except (KeyboardInterrupt, GeneratorExit):  # Ctrl-C here, or in the caller's loop
        interrupted = True
        raise
    finally:  # on an error: no new episode starts, the running ones end; on Ctrl-C no
        # wait for them (an agent may never answer): run_cli ends the process at once,
        # the rows already written kept
        pool.shutdown(wait=not interrupted, cancel_futures=True)


def compare(args: CompareArgs, argv: list[str] | None = None) -> tuple[pd.DataFrame, str]:
    """Run the comparison; returns the summary DataFrame and the Markdown table.

    Holds ``args.out`` exclusively while it runs: a second comparison into the same
    folder is refused before it writes anything. ``argv`` is recorded in command.txt
    (None: the process's own arguments).
    """
    names = agents_for(args.level) if args.agents is None else args.agents
    agents = unique_in_order(check_agent_names(names), "--agents", agents_for(args.level))
    check_policy_seed(args.policy_seed)
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be at least 1 (threads), got {args.workers}")
    if args.num_samples is not None and args.num_samples < 1:
        raise UserError(
            "--num-samples must be a positive integer (belief samples per candidate pose), "
            f"got {args.num_samples}"
        )
    for name in agents:
        if not get_agent(name).runs_on(args.level):
            raise UserError(
                f"{name} does not run on level {args.level!r} (no shipped checkpoint there); "
                f"agents on it: {agents_for(args.level)}"
            )
    seeds = parse_seeds(args.scene_seeds)
    refuse_splits(seeds, TRAINING_SPLITS, "evaluation")
    out = args.out or results_dir(args.level, args.scene_seeds)
    search = resolve_config(args.level, args.search)
    workers = args.workers or 1
    args = dataclasses.replace(args, agents=agents, out=out, search=search, workers=workers)
    with exclusive_folder(out, "comparison folder"):
        if workers > 1:  # one torch, BLAS and JAX thread per worker thread, for good:
            configure_threads(1, render_threads=workers)  # llvmpipe reads its count once
        runners = make_workers(args, seeds, workers)
        try:
            return _compare(args, seeds, argv, runners)
        finally:
            for runner in runners:
                runner.env.close()


def _compare(
    args: CompareArgs, seeds: list[int], argv: list[str] | None, workers: list[Worker]
) -> tuple[pd.DataFrame, str]:
    out, agents = args.out, args.agents
    assert out is not None and agents is not None  # set by compare()
    episodes_path = out / "episodes.csv"
    episodes = load_episodes(episodes_path, args.search)
    current = provenance(args, workers[0].env)
    check_provenance(out, episodes, current)
    kept = json.loads((out / "provenance.json").read_text()) if len(episodes) else {}
    outside = {**kept.get("outside_agents", {}), **current.get("outside_agents", {})}
    recorded = {**current, **({"outside_agents": outside} if outside else {})}
    atomic_write_text(out / "provenance.json", json.dumps(recorded, indent=2) + "\n")
    done = set(zip(episodes["agent"], episodes["scene_seed"].astype(int), strict=True))
    todo = [(a, s) for a in agents for s in seeds if (a, s) not in done]
    timing: dict[str, float] = {}
    counts: dict[str, int] = {}
    bar = tqdm(total=len(todo), desc="episodes", unit="ep", mininterval=2.0)
    for agent, rows, wall_s in run_jobs(args, todo, workers):
        timing[agent] = timing.get(agent, 0.0) + wall_s
        counts[agent] = counts.get(agent, 0) + len(rows)
        episodes = pd.concat([episodes, pd.DataFrame(rows)], ignore_index=True)
        save_episodes(episodes_path, episodes)
        bar.update(len(rows))
        bar.set_postfix(agent=agent)
    bar.close()
    episodes = episodes[
        episodes["agent"].isin(agents) & episodes["scene_seed"].astype(int).isin(seeds)
    ]
    limit = Limit.of_level(args.level, args.search)
    episodes = episodes.assign(expected_regret=expected_regrets(episodes, limit))
    summary = summarise(episodes, paper_level=get_level(args.level).paper_figures, limit=limit)
    margin = equivalence_margin(limit, seeds)
    paired = paired_against(episodes, "aif", margin=margin)
    caption = (
        f"Steps-to-goal on level {args.level}, {len(seeds)} scenes ({args.scene_seeds}), each with its fixed target colour; "
        f"{args.backend} backend; episodes truncate at {args.search.max_steps} steps and failures count "
        f"as {args.search.max_steps}. 95% CI: percentile bootstrap of the mean (10,000 resamples, seed 0). "
        "Paired test: Wilcoxon signed-rank on per-scene steps against aif; 'p (Holm)' corrects it over "
        f"the family of every agent of this table against aif. {TOST_CAPTION} 'paper' is the figure the paper "
        "reports (its aif = our aif-paper; it has no centred-likelihood variant). 'regret': mean steps "
        "minus bayes's expected steps (perfect perception, Bayes-optimal plan) on the same scenes' "
        "target colours; 'expected regret': the mean over episodes of the summed gaps Q*(b, a) - V*(b) "
        "of the episode's decisions under bayes's programme (b: the perfect-perception belief after "
        "the views so far), free of scene luck, with a bootstrap 95% CI (analysis.regret; blank for "
        "an agent told the goal). "
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} with {__import__('os').cpu_count()} CPU cores."
    )
    table = markdown_table(summary, paired, caption)
    for agent in agents:  # one result record per agent (analysis.records): they travel
        record = make_record(
            get_agent(agent),
            args.level,
            episodes,
            args.scene_seeds,
            current["scenes"],
            args.policy_seed,
            fingerprint=args.search.fingerprint(),
            checkpoint_sha256=current["checkpoint_sha256"].get(agent, {}),
            overrides=overrides_of(args, agent),
        )
        write_record(record, out / "records")
    atomic_write(out / "summary.csv", lambda p: summary.to_csv(p, index=False))
    atomic_write_text(out / "table.md", table)
    if timing:
        # with --workers the agents' episodes overlap in time: seconds in episodes, not wall
        timing_df = pd.DataFrame(
            [dict(agent=a, episodes=counts[a], episode_s=round(t, 2)) for a, t in timing.items()]
        )
        atomic_write(out / "timing.csv", lambda p: timing_df.to_csv(p, index=False))
    atomic_write_text(
        out / "args.json", json.dumps(dataclasses.asdict(args), default=str, indent=2) + "\n"
    )
    atomic_write_text(out / "command.txt", command_line("analysis.compare", argv) + "\n")
    if args.figures:
        plot_ecdf(
            episodes,
            out / "steps_ecdf.png",
            f"level {args.level}, {args.scene_seeds} scenes, {args.backend} backend",
        )
    return summary, table


def main(argv: list[str] | None = None) -> None:
    args = parse_args(CompareArgs, argv, "analysis.compare")
    free = configure_threads()  # from the cores free now: two threads on one free core stall
    if args.workers is None:  # one 1-thread worker per free core (one: in this thread)
        args = dataclasses.replace(args, workers=free)
    t0 = time.perf_counter()
    _, table = compare(args, argv)
    print(table)
    print(
        f"total wall time {time.perf_counter() - t0:.1f} s; results in "
        f"{args.out or results_dir(args.level, args.scene_seeds)}",
        file=sys.stderr,
    )


if __name__ == "__main__":
    run_cli(main)
