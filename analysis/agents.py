"""The one agent registry: every agent of the comparison, found by name and built.

``AGENTS`` indexes the suite's agents, declared in ``analysis.agent_entries``; the
command-line choices, the table's order and paper column, the golden set, the figures and
the provenance of a comparison all derive from it.

What an entry holds is ``analysis.agent_spec``'s; how each kind of agent is built,
``analysis.agent_builders``'. Agents from outside the suite need no edit here
(``get_agent``, ``analysis.agent_plugins``, docs/agents.md): they join the tables after
the suite's agents.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from analysis.agent_entries import SPECS
from analysis.agent_plugins import (
    ENTRY_POINT_GROUP,
    AgentFactory,
    entry_points_named,
    origin,
    outside_agent,
)
from analysis.agent_spec import (
    AgentSpec,
    BuildOptions,
    Kind,
    Structure,
    TaskFact,
    Told,
    checkpoint_exists,
    register_agent,
    registered_agents,
)
from envs.config import SearchConfig
from envs.errors import UserError
from envs.levels import get_level
from envs.policy import Policy

__all__ = [
    "AGENTS",
    "AGENT_NAMES",
    "ENTRY_POINT_GROUP",
    "GOLDEN_AGENTS",
    "OWN_CHECKPOINT",
    "OWN_SETTINGS",
    "PAPER_STEPS",
    "AgentFactory",
    "AgentSpec",
    "BuildOptions",
    "Kind",
    "Structure",
    "TaskFact",
    "Told",
    "agents_for",
    "base_name",
    "build_policy",
    "check_agent_names",
    "checkpoint_exists",
    "checkpoint_files",
    "failure_reason",
    "get_agent",
    "register_agent",
    "registered_agents",
    "table_order",
]


AGENTS: dict[str, AgentSpec] = {spec.name: spec for spec in SPECS}
"""Every agent ``python -m analysis.compare --agents`` accepts, in the tables' order."""

AGENT_NAMES: tuple[str, ...] = tuple(AGENTS)
GOLDEN_AGENTS: tuple[str, ...] = tuple(name for name, spec in AGENTS.items() if spec.golden)
PAPER_STEPS: dict[str, float] = {
    name: spec.paper_steps for name, spec in AGENTS.items() if spec.paper_steps is not None
}
"""Steps-to-goal the paper reports (Section 4.2): active inference 3.7, grid search 12.5.
The paper's agent is our ``aif-paper``; ``aif`` and ``aif-gqn`` show it for comparison."""


OWN_CHECKPOINT = " [own checkpoint]"
"""How a record of a built-in agent run on other checkpoints is shown (``analysis.records``)."""
OWN_SETTINGS = " [own settings]"
"""How a record of a built-in agent run with overridden settings is shown."""


def base_name(name: str) -> str:
    """``name`` without the label a record of another run of a built-in agent carries."""
    for label in (OWN_CHECKPOINT, OWN_SETTINGS):
        if name.endswith(label) and name.removesuffix(label) in AGENTS:
            return name.removesuffix(label)
    return name


def get_agent(name: str) -> AgentSpec:
    """The agent called ``name``: one of ``AGENTS``, an installed package's entry point in
    ``ENTRY_POINT_GROUP``, or ``module:attribute`` naming an ``AgentFactory``. A name that
    two installed packages register, or that an installed package registers over one of the
    suite's, is refused with both origins named (one of them used to run, unsaid)."""
    registered = entry_points_named(tuple(sys.path)).get(name, [])
    if name in AGENTS and registered:
        raise UserError(
            f"agent {name!r} is the suite's, and {origin(registered[0])} registers it too "
            f"(entry point {registered[0].value}): that package must rename its agent"
        )
    if len(registered) > 1:
        origins = " and ".join(f"{origin(ep)} ({ep.value})" for ep in registered)
        raise UserError(f"agent {name!r} is registered twice: by {origins}")
    if name in AGENTS:
        return AGENTS[name]
    if base_name(name) != name:  # a relabelled record's run of a built-in: describe it as that
        return AGENTS[base_name(name)]
    return outside_agent(name, tuple(AGENTS))


def failure_reason(name: str, level: str) -> str:
    """The registry's measured reason that agent ``name`` fails ``level`` ("": none recorded,
    or an agent from outside the suite, which records none)."""
    spec = AGENTS.get(name)
    return spec.failure_on(level) if spec is not None else ""


def table_order(names: Iterable[str]) -> list[str]:
    """``names`` in the tables' order: the suite's agents in ``AGENTS`` order, then agents
    from outside in the order they first appear."""
    present = list(dict.fromkeys(names))
    return [a for a in AGENTS if a in present] + [a for a in present if a not in AGENTS]


def check_agent_names(names: list[str]) -> list[str]:
    """``names``, each resolved (``get_agent``): an unknown one is refused in one line."""
    for name in names:
        get_agent(name)
    return names


def build_policy(
    name: str, env: Any, config: SearchConfig, options: BuildOptions | None = None
) -> Policy:
    """The named agent, using its shipped checkpoint unless ``options`` names another."""
    spec = get_agent(name)
    options = options or BuildOptions()
    if not spec.runs_on(options.level):
        raise UserError(
            f"{name} does not run on level {options.level!r} (only {list(spec.levels)})"
        )
    return spec.build(spec, env, config, options)


def agents_for(level: str) -> list[str]:
    """The agents that run on ``level``, in the tables' order."""
    get_level(level)
    return [name for name, spec in AGENTS.items() if spec.runs_on(level) and not spec.on_request]


def checkpoint_files(spec: AgentSpec, options: BuildOptions | None = None) -> list[Path]:
    """The files of the checkpoint an agent would load (what decides its episodes)."""
    options = options or BuildOptions()
    if spec.loads is None or not spec.runs_on(options.level):
        return []
    return spec.loads(spec, options)
