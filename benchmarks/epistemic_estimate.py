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

``sampled`` is the paper's Monte Carlo KL (``aif``'s own); ``expected`` replaces the
mean shift's term by its expectation (``expected_epistemic_value`` below; tried, not
adopted: ``docs/experiments.md``). Before it runs, the benchmark checks that estimate
against the sampled KL's Monte Carlo mean under the filter's own predictive distribution.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from agent_speed import timed_decisions  # this folder: run as python benchmarks/...

from aif.agent import ActiveInferenceAgent, AgentConfig
from aif.belief import Belief, fuse
from aif.checkpoint import load_model
from aif.efe import epistemic_value
from analysis.agents import AGENTS
from analysis.regret import Limit, episode_expected_regret
from baselines.bayes import replay_beliefs, scene_facts
from envs.levels import bank_path, get_level
from envs.policy import episode_seed, run_episode
from envs.scene import sample_scene
from envs.splits import parse_seeds, target_for
from envs.threads import configure_threads
from envs.view_bank import ViewBank, ViewBankSearchEnv


def expected_epistemic_value(belief: Belief, obs_var: torch.Tensor, min_var: float) -> torch.Tensor:
    """``E_o[D_KL[Q(s | o, pi) || Q(s | pi)]]`` in closed form, given the imagined view's
    observation variance only (nats, >= 0).

    The sampled estimate (``epistemic_value``) draws the posterior mean shift ``mu' - mu``
    from one imagined view, and that draw is most of its noise. Under the filter's own
    linear-Gaussian model the shift has mean 0 and variance ``sigma^2 - sigma'^2`` per
    dimension (Kalman gain times the predictive variance of ``o``), so its term of the KL is
    replaced by that expectation (a Rao-Blackwellised estimate):

        0.5 * sum( r - 1 - log r + (sigma^2 - sigma'^2) / max(sigma^2, v) ),
        r = max(sigma'^2, v) / max(sigma^2, v),  v = ``min_var``

    Unclamped this is the mutual information ``0.5 * sum(log(sigma^2 / sigma'^2))``.
    ``belief``: (D,) or broadcastable; ``obs_var``: (..., D) encoder variances.
    """
    after = fuse(belief, torch.zeros_like(obs_var), obs_var)  # only its variance is used
    var_before = belief.var.expand_as(after.var)
    shift_var = var_before - after.var  # E[(mu' - mu)^2] under the filter's model
    clamped_before = var_before.clamp(min=min_var)
    ratio = after.var.clamp(min=min_var) / clamped_before
    return 0.5 * (ratio - 1.0 - torch.log(ratio) + shift_var / clamped_before).sum(dim=-1)


def check_expected_epistemic_value() -> None:
    """Drawn from the filter's predictive distribution (``o ~ N(mu, sigma^2 + sigma_o^2)``),
    the sampled KL averages to the closed form, clamp included."""
    gen = torch.Generator().manual_seed(0)
    belief = Belief(torch.tensor([0.3, -1.0, 0.0, 2.0]), torch.tensor([1.0, 0.6, 0.3, 0.26]))
    obs_var = torch.tensor([0.2, 2.0, 0.5, 0.05])
    for min_var in (1e-6, 0.25):
        draws = belief.mu + (belief.var + obs_var).sqrt() * torch.randn(400_000, 4, generator=gen)
        sampled = float(epistemic_value(belief, draws, obs_var.expand_as(draws), min_var).mean())
        closed = float(expected_epistemic_value(belief, obs_var, min_var))
        if abs(closed - sampled) > 0.01 * abs(sampled):
            raise SystemExit(f"expected_epistemic_value {closed} != Monte Carlo {sampled}")


class ExpectedKLAgent(ActiveInferenceAgent):
    """``aif`` with the ``expected`` estimate of each imagined view's KL."""

    def _imagine(
        self, belief: Belief, latents: torch.Tensor, poses: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        p, k = len(poses), len(latents)
        z = latents.unsqueeze(0).expand(p, k, -1).reshape(p * k, -1)
        v = self.viewpoints[poses].unsqueeze(1).expand(p, k, -1).reshape(p * k, -1)
        imagined = self.model.decoder(z, v)
        _, obs_var = self.model.encoder(imagined, v)
        epistemic = expected_epistemic_value(belief, obs_var, self.config.min_var)
        return imagined.view(p, k, *imagined.shape[1:]), epistemic.view(p, k)


def coverage_misses(limit: Limit, scene_seed: int, poses: list[int]) -> tuple[int, int]:
    """(misses, decisions) of one episode before its target was in view: a miss reveals
    fewer never-seen cells than the best unvisited pose would."""
    target = target_for(scene_seed)
    facts = scene_facts(sample_scene(scene_seed, limit.config), limit.config, target)
    planner = limit.planner(target)
    misses, decisions = 0, 0
    for i, belief in enumerate(replay_beliefs(planner, facts, poses, limit.config)[:-1]):
        if belief.located:
            break
        fresh = [(planner.masks[p] & belief.unseen).bit_count() for p in range(len(planner.masks))]
        best = max(f for p, f in enumerate(fresh) if p not in poses[:i])
        misses += fresh[poses[i]] < best
        decisions += 1
    return misses, decisions


def probe(
    agent: ActiveInferenceAgent, probe_config: AgentConfig, redraws: int
) -> tuple[float, float, float, float]:
    """Median SD over unvisited candidates of G, of its epistemic and of its instrumental
    term (nats), and the share of redraws choosing the modal pose, of ``agent``'s current
    belief under ``probe_config``, every pose redrawn each time."""
    other = type(agent)(agent.model, agent.search_config, probe_config, "probe")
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
    parser.add_argument("--split", default="dev", help="dev, or train (a larger tuning set)")
    parser.add_argument("--scenes", type=int, default=40, help="first N scenes of --split")
    parser.add_argument("--csv", type=Path, default=None, help="write each episode here")
    parser.add_argument("--probe-scenes", type=int, default=8)
    parser.add_argument("--redraws", type=int, default=8)
    parser.add_argument("--threads", type=int, default=None, help="default: the free cores")
    args = parser.parse_args()
    unknown = sorted(set(args.estimates) - {"sampled", "expected"})
    if unknown:
        raise SystemExit(f"unknown --estimates {unknown}: choose sampled, expected")
    check_expected_epistemic_value()
    threads = configure_threads(args.threads)
    config = get_level(args.level).config
    if args.split not in ("dev", "train"):
        raise SystemExit(
            "--split must be dev or train: the validation and test scenes are held out"
        )
    bank = ViewBank.load(bank_path(args.level, args.split), expect=config)
    env = ViewBankSearchEnv(bank)
    limit = Limit.of_level(args.level)
    seeds = parse_seeds(args.split)[: args.scenes]
    episodes: list[dict[str, Any]] = []
    spec = AGENTS["aif"]
    assert spec.aif is not None
    stem = spec.checkpoint_for(args.level)
    assert stem is not None
    model, _ = load_model(stem, expect=config)
    print(
        f"level {args.level}; {len(seeds)} {args.split} scenes; torch threads {threads}; model {stem}"
    )
    header = (
        f"{'estimate':>9} {'K':>3} {'steps':>6} {'success':>7} {'exp_regret':>10} "
        f"{'cover_miss':>10} {'decision_s':>10} {'sd_G':>6} {'sd_epi':>6} {'sd_ins':>6} "
        f"{'stable':>6}"
    )
    print(header)
    for estimate in args.estimates:
        for k in args.samples:
            scoring = dataclasses.replace(spec.aif, num_samples=k, threads=threads)
            kind = ExpectedKLAgent if estimate == "expected" else ActiveInferenceAgent
            row, rows = run_config(kind(model, config, scoring, "aif"), env, limit, seeds, args)
            print(
                f"{estimate:>9} {k:>3} "
                + " ".join(f"{v:>{w}}" for v, w in zip(row, WIDTHS, strict=True)),
                flush=True,
            )
            episodes += [dict(estimate=estimate, samples=k, **r) for r in rows]
    if args.csv is not None:
        pd.DataFrame(episodes).to_csv(args.csv, index=False)
        print(f"wrote {args.csv}")


WIDTHS = (6, 7, 10, 10, 10, 6, 6, 6, 6)


def run_config(
    agent: ActiveInferenceAgent,
    env: ViewBankSearchEnv,
    limit: Limit,
    seeds: list[int],
    args: argparse.Namespace,
) -> tuple[list[str], list[dict[str, Any]]]:
    """One (estimate, samples) row, and its episodes: the episodes of ``seeds``, probing the first
    ``args.probe_scenes`` episodes' decisions."""
    probes: list[tuple[float, float, float, float]] = []
    times = timed_decisions(agent)
    score = agent.score_poses
    uncached = dataclasses.replace(agent.config, reuse_unchanged=False)

    def probed() -> Any:
        probes.append(probe(agent, uncached, args.redraws))
        return score()

    regrets, steps, success, misses, decisions = [], [], [], 0, 0
    rows: list[dict[str, Any]] = []
    for i, seed in enumerate(seeds):
        agent.score_poses = probed if i < args.probe_scenes else score  # type: ignore[method-assign]
        result = run_episode(env, agent, seed, policy_seed=episode_seed(seed))
        steps.append(result.steps)
        success.append(result.success)
        regrets.append(episode_expected_regret(limit, seed, result.poses))
        m, d = coverage_misses(limit, seed, list(result.poses))
        misses, decisions = misses + m, decisions + d
        rows.append(
            dict(
                scene_seed=seed,
                steps=result.steps,
                expected_regret=regrets[-1],
                misses=m,
                decisions=d,
            )
        )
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
    ], rows


if __name__ == "__main__":
    start = time.perf_counter()
    main()
    print(f"wall {time.perf_counter() - start:.0f} s")
