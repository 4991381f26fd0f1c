"""Evaluate an agent from Python (a notebook, your own script): one call, results back.

    from analysis.api import evaluate
    result = evaluate("mypkg.agents:make_agent", level="lookalike", scene_seeds="validation")
    result.summary            # one row: mean steps, CI, success, regret, expected regret
    result.episodes           # one row per scene, the columns of episodes.csv

The episodes are those ``python -m analysis.compare`` would write for the same agent,
scenes, backend and policy seed (the same episode loop, seeds and rows); nothing is
written to disk.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import pandas as pd
from tqdm import tqdm

from analysis.agents import AgentFactory, BuildOptions, build_policy, get_agent
from analysis.compare import episode_row, open_env
from analysis.regret import Limit
from analysis.stats import summarise
from envs.errors import AgentContractError
from envs.levels import get_level
from envs.policy import Policy, check_policy_seed, episode_seed, run_episode
from envs.splits import TRAINING_SPLITS, parse_seeds, refuse_splits, target_for

__all__ = ["Evaluation", "evaluate"]


class Evaluation(NamedTuple):
    """What ``evaluate`` returns."""

    episodes: pd.DataFrame
    """One row per scene (``analysis.episodes.EPISODE_COLUMNS``)."""
    summary: pd.DataFrame
    """One row (``analysis.stats.SUMMARY_COLUMNS``), regret and expected regret included."""


def evaluate(
    agent: str | AgentFactory,
    level: str = "paper",
    scene_seeds: str = "validation",
    backend: str = "bank",
    bank: Path | None = None,
    policy_seed: int = 0,
    training_seed: int = 0,
    name: str | None = None,
    progress: bool = True,
    model: Path | None = None,
) -> Evaluation:
    """Run ``agent`` on ``level``'s scenes and summarise it.

    ``agent``: a registered name, an installed entry point, ``"module:factory"``, or an
    ``AgentFactory`` itself (``factory(config, options) -> Policy``; ``name`` or its
    ``__name__`` labels it). ``backend``: ``bank`` (the level's view bank of the scenes,
    rendered once if missing; ``bank`` names another file of them) or ``live``. ``model``
    replaces an active-inference agent's shipped model (a checkpoint stem, as ``--model``).
    """
    check_policy_seed(policy_seed)
    seeds = parse_seeds(scene_seeds)
    refuse_splits(seeds, TRAINING_SPLITS, "evaluation")
    config = get_level(level).config
    options = BuildOptions(level=level, training_seed=training_seed, model=model)
    env = open_env(level, backend, bank, config, seeds, scene_seeds)
    try:
        if isinstance(agent, str):
            label = name or agent
            get_agent(agent)  # an unknown name: one line, before anything runs
            policy = build_policy(agent, env, config, options)  # refuses a level it skips
        else:
            label = name or str(getattr(agent, "__name__", "agent"))
            policy = agent(config, options)
        if not isinstance(policy, Policy):
            raise AgentContractError(
                f"agent {label!r}: its factory returned {type(policy).__name__}, not an envs.policy.Policy "
                "(name, reset(target, preferred, seed), act(obs) -> int)"
            )
        rows = []
        for seed in tqdm(seeds, desc=label, unit="ep", disable=not progress):
            result = run_episode(
                env,
                policy,
                seed,
                target=target_for(seed),
                policy_seed=episode_seed(seed, policy_seed),
            )
            rows.append(episode_row(label, seed, result))
    finally:
        env.close()
    episodes = pd.DataFrame(rows)
    summary = summarise(
        episodes, paper_level=get_level(str(level)).paper_figures, limit=Limit.of_level(level)
    )
    return Evaluation(episodes, summary)
