"""Build any agent of the comparison by name, through the shared ``Policy`` interface."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from envs.config import SearchConfig
from envs.policy import Policy

AGENTS: tuple[str, ...] = (
    "aif",
    "aif-gqn",
    "aif-no-memory",
    "aif-paper",
    "aif-explore",
    "ppo",
    "random",
    "grid",
    "heuristic",
    "oracle",
)
"""Every agent name ``python -m analysis.compare --agents`` accepts."""

PAPER_STEPS: dict[str, float] = {"aif-paper": 3.7, "aif": 3.7, "aif-gqn": 3.7, "grid": 12.5}
"""Steps-to-goal the paper reports (Section 4.2): active inference 3.7, grid search 12.5."""


def check_agent_names(names: list[str]) -> list[str]:
    unknown = [n for n in names if n not in AGENTS]
    if unknown:
        raise ValueError(f"unknown agent(s) {unknown}; choose from {list(AGENTS)}")
    return names


def build_policy(
    name: str,
    env: Any,
    config: SearchConfig,
    model_path: Path | None = None,
    ppo_path: Path | None = None,
    num_samples: int | None = None,
) -> Policy:
    """The named agent, using the shipped checkpoints unless paths are given.

    ``model_path`` replaces the generative model of every active-inference agent
    (by default each uses its own, ``aif.agent.NAMED_AGENT_MODELS``).
    """
    check_agent_names([name])
    from baselines.search import ColourHeuristic, GridSearch, Oracle, RandomSearch, privileged_goal

    if name == "grid":
        return GridSearch(config)
    if name == "random":
        return RandomSearch(config)
    if name == "oracle":
        return Oracle(privileged_goal(env))
    if name == "heuristic":
        return ColourHeuristic(config)
    if name == "ppo":
        from baselines.ppo import DEFAULT_CHECKPOINT, load_ppo

        return load_ppo(ppo_path or DEFAULT_CHECKPOINT, expect=config)
    from aif.agent import NAMED_AGENT_MODELS, NAMED_AGENTS, ActiveInferenceAgent
    from aif.checkpoint import load_model

    model, _ = load_model(model_path or NAMED_AGENT_MODELS[name], expect=config)
    agent_config = NAMED_AGENTS[name]
    if num_samples is not None:
        agent_config = dataclasses.replace(agent_config, num_samples=num_samples)
    return ActiveInferenceAgent(model, config, agent_config, name)
