"""How each of the suite's agents is built: one ``build_*`` function per kind of agent.

Each takes ``(spec, env, task configuration, options)`` and returns a fresh
``envs.policy.Policy``; the learned ones load the checkpoint their spec ships for the
level and training seed (``shipped_checkpoint``) unless the options name another. The
``*_files`` functions list what each kind loads (``AgentSpec.loads``), for provenance.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from analysis.agent_spec import AgentSpec, BuildOptions, checkpoint_exists
from envs.config import SearchConfig
from envs.errors import UserError
from envs.levels import get_level
from envs.policy import Policy


def build_grid(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.search import GridSearch

    return GridSearch(config)


def build_random(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.search import RandomSearch

    return RandomSearch(config)


def build_oracle(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.search import Oracle, privileged_goal

    return Oracle(privileged_goal(env))


def build_heuristic(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.search import ColourHeuristic

    return ColourHeuristic(config)


def build_template(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.template import TemplateHeuristic

    return TemplateHeuristic(config)


def build_ppo(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.ppo.policy import load_ppo

    override = ppo_override(spec, opts)
    policy = load_ppo(override or shipped_checkpoint(spec, opts), expect=config)
    policy.sample = spec.stochastic  # a stochastic PPO agent draws its actions, seeded
    # a variant's model run under another's name gets the wrong observation and masking
    # (and its steps land in the other's row of the table)
    if policy.name != spec.name:
        if override is not None:
            raise UserError(
                f"--ppo {override} holds a {policy.name} model, not a {spec.name} one: --ppo "
                f"replaces the {spec.name} agent's checkpoint only"
            )
        raise UserError(f"the checkpoint shipped for {spec.name} holds a {policy.name} model")
    return policy


def ppo_override(spec: AgentSpec, opts: BuildOptions) -> Path | None:
    """``--ppo`` replaces the checkpoint of an agent that takes it (``ppo``; not its variants)."""
    return opts.ppo if "ppo" in spec.options else None


def shipped_checkpoint(spec: AgentSpec, opts: BuildOptions) -> Path:
    path = spec.checkpoint_for(opts.level, opts.training_seed)
    if path is None or not spec.runs_on(opts.level):
        raise UserError(
            f"{spec.name} has no checkpoint for level {opts.level!r} (it runs on {list(spec.levels)})"
        )
    if not checkpoint_exists(path):
        raise UserError(
            f"{spec.name} has no checkpoint of training seed {opts.training_seed} on level "
            f"{opts.level!r} ({path}; shipped seeds: {spec.training_seeds(opts.level)}); "
            "make it with python -m analysis.sweep train"
        )
    return path


def build_zoo(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.ppo.policy import load_zoo

    if opts.zoo_model is None:
        raise UserError(
            "the zoo agent needs --zoo-model PATH (an rl-zoo PPO or RecurrentPPO model zip)"
        )
    return load_zoo(opts.zoo_model, config)


def build_pymdp(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.pymdp_search import build_pymdp_policy

    return build_pymdp_policy(config)


def build_bayes(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.bayes import BayesSearch, privileged_scene

    return BayesSearch(config, privileged_scene(env), get_level(opts.level).bayes_horizon)


def build_aif(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from aif.agent import ActiveInferenceAgent
    from aif.checkpoint import load_model

    assert spec.aif is not None
    model, _ = load_model(opts.model or shipped_checkpoint(spec, opts), expect=config)
    scoring = spec.aif
    if opts.num_samples is not None:
        scoring = dataclasses.replace(scoring, num_samples=opts.num_samples)
    return ActiveInferenceAgent(model, config, scoring, spec.name)


def aif_files(spec: AgentSpec, opts: BuildOptions) -> list[Path]:
    """An active-inference agent's model: its weights and its JSON (config, log, hashes)."""
    stem = Path(opts.model or spec.checkpoint_for(opts.level, opts.training_seed) or "")
    stem = stem.with_suffix("") if stem.suffix in (".json", ".safetensors") else stem
    return [stem.with_suffix(".safetensors"), stem.with_suffix(".json")]


def ppo_files(spec: AgentSpec, opts: BuildOptions) -> list[Path]:
    """A PPO agent's zip and its JSON (``--ppo`` replaces the ``ppo`` agent's)."""
    shipped = spec.checkpoint_for(opts.level, opts.training_seed)
    zip_path = Path(ppo_override(spec, opts) or shipped or "")
    return [zip_path, zip_path.with_suffix(".json")]


def zoo_files(spec: AgentSpec, opts: BuildOptions) -> list[Path]:
    """The rl-zoo model the user named (none shipped)."""
    return [] if opts.zoo_model is None else [Path(opts.zoo_model)]
