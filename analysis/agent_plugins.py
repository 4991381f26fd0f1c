"""Agents from outside the suite: a ``module:attribute`` or an installed entry point.

``--agents mypkg.module:SPEC`` names an ``AgentSpec`` the module registered with
``register_agent``, as the suite's own agents are (checkpoints per level and training seed,
``stochastic``, ``only_levels``, what is written into it); ``--agents mypkg.module:make_agent``
names the short form, a factory ``make_agent(config, options) -> Policy``. An installed
package adds named agents through the entry-point group ``yolo_active_search.agents`` (as
gymnasium's envs are added), each naming either. ``outside_agent`` imports
one and describes it as an ``AgentSpec``, with its origin for provenance: the hash of its
module and every outside module it imports, or its distribution's files.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
from collections.abc import Callable
from functools import cache
from importlib.metadata import entry_points
from typing import Any

from analysis.agent_spec import AgentSpec, BuildOptions, Told, register_agent
from analysis.outside_provenance import distribution_digest, module_digest
from envs.config import SearchConfig
from envs.errors import AgentContractError, UserError
from envs.policy import Policy

__all__ = ["ENTRY_POINT_GROUP", "AgentFactory", "entry_points_named", "origin", "outside_agent"]


ENTRY_POINT_GROUP = "yolo_active_search.agents"
"""The entry-point group through which an installed package adds named agents: each entry
names an ``AgentFactory``."""

AgentFactory = Callable[[SearchConfig, BuildOptions], Policy]
"""What an outside agent is: given the level's task configuration and the build options
(``options.level``, ``options.training_seed``), a fresh ``envs.policy.Policy``. Optional
attributes describe it in the tables: ``told`` (``Told`` members or their values: what it
reads at run time besides each view) and ``dev_tuned`` (what was chosen on dev scenes)."""


@cache
def entry_points_named(path: tuple[str, ...]) -> dict[str, list[Any]]:
    """The installed agents' entry points by name (read once per ``sys.path``)."""
    named: dict[str, list[Any]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        named.setdefault(ep.name, []).append(ep)
    return named


def origin(ep: Any) -> str:
    dist = ep.dist
    return f"{dist.name}=={dist.version}" if dist is not None else "an entry point"


@cache
def outside_agent(name: str, builtin: tuple[str, ...]) -> AgentSpec:
    """The agent ``module:attribute`` or an installed entry point names (``builtin``: the
    suite's names, for the error that lists the choices)."""
    if ":" in name:
        module_name, _, attribute = name.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise UserError(
                f"agent {name!r}: cannot import module {module_name!r} ({exc}); put it on "
                "PYTHONPATH or install its package"
            ) from exc
        factory = getattr(module, attribute, None)
        if factory is None:
            raise UserError(f"agent {name!r}: module {module_name!r} has no {attribute!r}")
        source = module_digest(module_name)  # and every outside module it imports
    else:
        found = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
        if not found:
            installed = sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))
            raise UserError(
                f"unknown agent {name!r}; choose from {list(builtin)}"
                + (f", the installed {installed}" if installed else "")
                + ", or name a factory as module:attribute"
            )
        try:
            factory = found[0].load()
        except ImportError as exc:  # an entry point to a module that is not there
            raise UserError(
                f"agent {name!r}: its entry point {found[0].value} ({origin(found[0])}) "
                f"cannot be loaded ({exc})"
            ) from exc
        dist = found[0].dist
        where = found[0].module
        source = distribution_digest(dist, where) if dist is not None else module_digest(where)
    if isinstance(factory, AgentSpec):  # registered with register_agent, as the suite's
        if ":" not in name and factory.name != name:
            raise UserError(
                f"agent {name!r}: its entry point names an agent registered as {factory.name!r}"
            )
        return dataclasses.replace(register_agent(factory), name=name, source=source)
    if not callable(factory):
        raise UserError(f"agent {name!r} is not a factory: {factory!r} is not callable")
    doc = (inspect.getdoc(factory) or "an agent from outside the suite").strip().splitlines()[0]
    return AgentSpec(
        name,
        doc,
        tuple(Told(t.value if isinstance(t, Told) else t) for t in getattr(factory, "told", ())),
        outside_build(factory),
        reads=(),
        written_in=(),
        dev_tuned=str(getattr(factory, "dev_tuned", "")),
        source=source,
    )


def outside_build(factory: AgentFactory) -> Callable[..., Policy]:
    def build(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
        policy = factory(config, opts)
        if not isinstance(policy, Policy):
            raise AgentContractError(
                f"agent {spec.name!r}: its factory returned {type(policy).__name__}, not an "
                "envs.policy.Policy (name, reset(target, preferred, seed), act(obs) -> int)"
            )
        return policy

    return build
