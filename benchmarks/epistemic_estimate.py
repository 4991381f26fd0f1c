"""Benchmark: ``aif``'s epistemic estimate against its sample count, sampled or expected.

    python benchmarks/epistemic_estimate.py --level large [--samples 2 4 8 16] [--scenes 40]

Per (estimate, samples), ``aif`` (the registry's scoring, with only these two changed) runs
the first ``--scenes`` dev scenes of the level's view bank, and the benchmark prints:

* ``steps``, ``success``: as the tables count them;
* ``exp_regret``: the mean expected regret (summed ``Q* - V*`` gaps, ``analysis.regret``);
* ``cover_miss``: the share of decisions, before the target is in view, that reveal fewer
  never-seen cells than another unvisited pose would (perfect-perception bookkeeping);
* ``decision_s``: mean wall time of a decision;
* ``sd_G``, ``stable``: at the decisions of the first ``--probe-scenes`` episodes, the belief
  is scored ``--redraws`` more times with fresh draws and every pose redrawn: the median
  over candidates of the SD of G (nats), and the share of redraws whose choice is the modal
  one (1: the decision does not depend on the draw).

``sampled`` is the paper's Monte Carlo KL; ``expected`` is
``aif.efe.expected_epistemic_value`` (the mean shift's term in expectation).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import Counter
from typing import Any

import numpy as np
import torch
from agent_speed import timed_decisions  # this folder: run as python benchmarks/...

from aif.agent import ActiveInferenceAgent, AgentConfig
from aif.checkpoint import load_model
from analysis.agents import AGENTS
from analysis.regret import Limit, episode_expected_regret
from baselines.bayes import observe, prior_belief, scene_facts
from envs.levels import bank_path, get_level
from envs.policy import episode_seed, run_episode
from envs.scene import sample_scene
from envs.splits import parse_seeds, target_for
from envs.threads import configure_threads
from envs.view_bank import ViewBank, ViewBankSearchEnv


def coverage_misses(limit: Limit, scene_seed: int, poses: list[int]) -> tuple[int, int]:
    """(misses, decisions) of one episode before its target was in view: a miss reveals
    fewer never-seen cells than the best unvisited pose would."""
    target = target_for(scene_seed)
    facts = scene_facts(sample_scene(scene_seed, limit.config), limit.config, target)
    planner = limit.planner(target)
    belief, visited, misses, decisions = prior_belief(limit.config), set(), 0, 0
    for pose in poses:
        if belief.located:
            break
        fresh = [(planner.masks[p] & belief.unseen).bit_count() for p in range(len(planner.masks))]
        best = max(f for p, f in enumerate(fresh) if p not in visited)
        misses += fresh[pose] < best
        decisions += 1
        visited.add(pose)
        belief = observe(planner, belief, pose, facts)
    return misses, decisions


def probe(
    agent: ActiveInferenceAgent, probe_config: AgentConfig, redraws: int
) -> tuple[float, float, float, float]:
    """Median SD over unvisited candidates of G, of its epistemic and of its instrumental
    term (nats), and the share of redraws choosing the modal pose, of ``agent``'s current
    belief under ``probe_config``, every pose redrawn each time."""
    other = agent.with_config("probe", **dataclasses.asdict(probe_config))
    other.belief, other.preferred = agent.belief, agent.preferred
    other.recorded, other.visited = dict(agent.recorded), list(agent.visited)
    rows: list[list[np.ndarray]] = [[], [], []]
    choices = []
    for r in range(redraws):
        other.generator = torch.Generator().manual_seed(1_000_003 + r)
        terms = other.score_poses()
        for row, values in zip(
            rows, (terms.free_energy, terms.epistemic, terms.instrumental), strict=True
        ):
            row.append(values)
        choices.append(terms.action)
    unvisited = np.array([p not in agent.recorded for p in range(agent.num_poses)])
    sds = [float(np.median(np.array(row)[:, unvisited].std(axis=0))) for row in rows]
    return sds[0], sds[1], sds[2], Counter(choices).most_common(1)[0][1] / redraws


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--level", default="paper")
    parser.add_argument("--samples", type=int, nargs="+", default=[2, 4, 8, 16])
    parser.add_argument("--estimates", nargs="+", default=["sampled", "expected"])
    parser.add_argument("--scenes", type=int, default=40, help="first N dev scenes")
    parser.add_argument("--probe-scenes", type=int, default=8)
    parser.add_argument("--redraws", type=int, default=8)
    parser.add_argument("--threads", type=int, default=None, help="default: the free cores")
    args = parser.parse_args()
    threads = configure_threads(args.threads)
    config = get_level(args.level).config
    bank = ViewBank.load(bank_path(args.level, "dev"), expect=config)
    env = ViewBankSearchEnv(bank)
    limit = Limit.of_level(args.level)
    seeds = parse_seeds("dev")[: args.scenes]
    spec = AGENTS["aif"]
    assert spec.aif is not None
    stem = spec.checkpoint_for(args.level)
    assert stem is not None
    model, _ = load_model(stem, expect=config)
    print(f"level {args.level}; {len(seeds)} dev scenes; torch threads {threads}; model {stem}")
    header = (
        f"{'estimate':>9} {'K':>3} {'steps':>6} {'success':>7} {'exp_regret':>10} "
        f"{'cover_miss':>10} {'decision_s':>10} {'sd_G':>6} {'sd_epi':>6} {'sd_ins':>6} "
        f"{'stable':>6}"
    )
    print(header)
    for estimate in args.estimates:
        for k in args.samples:
            scoring = dataclasses.replace(
                spec.aif, epistemic_estimate=estimate, num_samples=k, threads=threads
            )
            row = run_config(
                ActiveInferenceAgent(model, config, scoring, "aif"), env, limit, seeds, args
            )
            print(
                f"{estimate:>9} {k:>3} "
                + " ".join(f"{v:>{w}}" for v, w in zip(row, WIDTHS, strict=True)),
                flush=True,
            )


WIDTHS = (6, 7, 10, 10, 10, 6, 6, 6, 6)


def run_config(
    agent: ActiveInferenceAgent,
    env: ViewBankSearchEnv,
    limit: Limit,
    seeds: list[int],
    args: argparse.Namespace,
) -> list[str]:
    """One (estimate, samples) row: the episodes of ``seeds``, probing the first
    ``args.probe_scenes`` episodes' decisions."""
    probes: list[tuple[float, float, float, float]] = []
    times = timed_decisions(agent)
    score = agent.score_poses
    uncached = dataclasses.replace(agent.config, reuse_unchanged=False)

    def probed() -> Any:
        probes.append(probe(agent, uncached, args.redraws))
        return score()

    regrets, steps, success, misses, decisions = [], [], [], 0, 0
    for i, seed in enumerate(seeds):
        agent.score_poses = probed if i < args.probe_scenes else score  # type: ignore[method-assign]
        result = run_episode(env, agent, seed, policy_seed=episode_seed(seed))
        steps.append(result.steps)
        success.append(result.success)
        regrets.append(episode_expected_regret(limit, seed, result.poses))
        m, d = coverage_misses(limit, seed, list(result.poses))
        misses, decisions = misses + m, decisions + d
    sd_g, sd_epi, sd_ins, stable = np.mean(np.array(probes), axis=0) if probes else [np.nan] * 4
    return [
        f"{np.mean(steps):.2f}",
        f"{np.mean(success):.0%}",
        f"{np.mean(regrets):.3f}",
        f"{misses / max(decisions, 1):.1%}",
        f"{np.mean(times):.3f}",
        f"{sd_g:.2f}",
        f"{sd_epi:.2f}",
        f"{sd_ins:.2f}",
        f"{stable:.2f}",
    ]


if __name__ == "__main__":
    start = time.perf_counter()
    main()
    print(f"wall {time.perf_counter() - start:.0f} s")
