"""The one agent registry: every agent of the comparison, how to build it, what it is told.

Adding an agent is one ``AgentSpec`` entry in ``AGENTS``; the command-line choices,
the table's order and paper column, the golden set, the figures and the provenance
of a comparison all derive from it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aif.agent import AgentConfig
from aif.checkpoint import DEFAULT_MODEL, GQN_MODEL
from baselines.ppo.policy import DEFAULT_CHECKPOINT as PPO_CHECKPOINT
from envs.config import SearchConfig
from envs.levels import LEVELS, get_level
from envs.policy import Policy


@dataclass(frozen=True)
class BuildOptions:
    """What a caller may override when building an agent (None: the agent's own)."""

    level: str = "paper"
    """The task level it runs on (chooses its shipped checkpoint)."""

    model: Path | None = None
    """Generative model checkpoint stem for every active-inference agent."""
    ppo: Path | None = None
    """PPO checkpoint zip."""
    num_samples: int | None = None
    """Belief samples per candidate pose of the active-inference agents."""
    zoo_model: Path | None = None
    """An rl-baselines3-zoo PPO or RecurrentPPO model (``baselines/zoo/ppo.yml`` or
    ``ppo_lstm.yml``) for the ``zoo`` agent."""
    training_seed: int = 0
    """Which training seed's shipped checkpoint a learned agent loads (0: the default
    one; ``AgentSpec.checkpoint_for``). Agents without training ignore it."""


@dataclass(frozen=True)
class AgentSpec:
    """One agent of the comparison."""

    name: str
    """The name ``--agents`` takes and the tables show."""
    summary: str
    """What it is, in a line."""
    told: str
    """What it is told besides the observations (kept equal across comparable agents)."""
    build: Callable[[AgentSpec, Any, SearchConfig, BuildOptions], Policy]
    """Builds the policy from (spec, env, task configuration, overrides)."""
    checkpoint: Path | None = None
    """The shipped checkpoint it uses on the paper level (stem for models, zip for PPO)."""
    aif: AgentConfig | None = None
    """Scoring of an active-inference agent (None for the others)."""
    paper_steps: float | None = None
    """Steps-to-goal the paper reports for it (Section 4.2), if any."""
    golden: bool = False
    """Whether its validation step counts are pinned in tests/golden (deterministic given
    its seed, and cheap enough to rerun in every CI)."""
    only_levels: tuple[str, ...] | None = None
    """Levels it is limited to (None: every level; a learned agent also needs its
    checkpoint there, ``runs_on``)."""
    on_request: bool = False
    """Only run when named (it needs a user's file, e.g. ``zoo``): not in the defaults."""

    def runs_on(self, level: str) -> bool:
        """Whether it can run on ``level`` (allowed, and its checkpoint is shipped there)."""
        if self.only_levels is not None and level not in self.only_levels:
            return False
        path = self.checkpoint_for(level)
        return path is None or _exists(path)

    @property
    def levels(self) -> list[str]:
        """Every level it runs on."""
        return [name for name in LEVELS if self.runs_on(name)]

    @property
    def learned(self) -> bool:
        """Whether it loads a trained checkpoint (and so has training seeds)."""
        return self.checkpoint is not None

    def checkpoint_for(self, level: str, training_seed: int = 0) -> Path | None:
        """Its shipped checkpoint on ``level``: ``checkpoint`` on the paper level, the same
        name under ``<checkpoint folder>/<level>/`` on the others; training seed ``k > 0``
        lives beside it as ``seeds/<name>_seed<k>`` (made by ``analysis.sweep train``)."""
        if self.checkpoint is None:
            return None
        if training_seed < 0:
            raise ValueError(f"training seed must be non-negative, got {training_seed}")
        folder = self.checkpoint.parent if level == "paper" else self.checkpoint.parent / level
        if training_seed == 0:
            return folder / self.checkpoint.name
        name = f"{self.checkpoint.stem}_seed{training_seed}{self.checkpoint.suffix}"
        return folder / "seeds" / name

    def training_seeds(self, level: str) -> list[int]:
        """The training seeds whose checkpoints are shipped on ``level`` ([0, ...])."""
        if not self.runs_on(level):
            return []
        seeds = [0]
        while _exists(self.checkpoint_for(level, len(seeds))):
            seeds.append(len(seeds))
        return seeds


def _exists(path: Path | None) -> bool:
    """Whether a checkpoint (a zip, or a model stem with its JSON) is there."""
    return path is not None and (path.exists() or path.with_suffix(".json").exists())


def _grid(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.search import GridSearch

    return GridSearch(config)


def _random(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.search import RandomSearch

    return RandomSearch(config)


def _oracle(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.search import Oracle, privileged_goal

    return Oracle(privileged_goal(env))


def _heuristic(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.search import ColourHeuristic

    return ColourHeuristic(config)


def _template(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.template import TemplateHeuristic

    return TemplateHeuristic(config)


def _ppo(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.ppo.policy import load_ppo

    override = _ppo_override(spec, opts)
    policy = load_ppo(override or _shipped(spec, opts), expect=config)
    # a variant's model run under another's name gets the wrong observation and masking
    # (and its steps land in the other's row of the table)
    if policy.name != spec.name:
        if override is not None:
            raise ValueError(
                f"--ppo {override} holds a {policy.name} model, not a {spec.name} one: --ppo "
                f"replaces the {spec.name} agent's checkpoint only"
            )
        raise ValueError(f"the checkpoint shipped for {spec.name} holds a {policy.name} model")
    return policy


def _ppo_override(spec: AgentSpec, opts: BuildOptions) -> Path | None:
    """``--ppo`` replaces the checkpoint of the ``ppo`` agent only (not its variants)."""
    return opts.ppo if spec.name == "ppo" else None


def _shipped(spec: AgentSpec, opts: BuildOptions) -> Path:
    path = spec.checkpoint_for(opts.level, opts.training_seed)
    if path is None or not spec.runs_on(opts.level):
        raise ValueError(
            f"{spec.name} has no checkpoint for level {opts.level!r} (it runs on {list(spec.levels)})"
        )
    if not _exists(path):
        raise ValueError(
            f"{spec.name} has no checkpoint of training seed {opts.training_seed} on level "
            f"{opts.level!r} ({path}; shipped seeds: {spec.training_seeds(opts.level)}); "
            "make it with python -m analysis.sweep train"
        )
    return path


def _zoo(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.ppo.policy import load_zoo

    if opts.zoo_model is None:
        raise ValueError(
            "the zoo agent needs --zoo-model PATH (an rl-zoo PPO or RecurrentPPO model zip)"
        )
    return load_zoo(opts.zoo_model, config)


def _pymdp(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.pymdp_search import build_pymdp_policy

    return build_pymdp_policy(config)


def _bayes(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.bayes import BayesSearch, privileged_scene

    return BayesSearch(config, privileged_scene(env), get_level(opts.level).bayes_horizon)


def _aif(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from aif.agent import ActiveInferenceAgent
    from aif.checkpoint import load_model

    assert spec.aif is not None
    model, _ = load_model(opts.model or _shipped(spec, opts), expect=config)
    scoring = spec.aif
    if opts.num_samples is not None:
        scoring = dataclasses.replace(scoring, num_samples=opts.num_samples)
    return ActiveInferenceAgent(model, config, scoring, spec.name)


_SPECS = (
    AgentSpec(
        "aif",
        "active inference, Eq. 2 with a centre-weighted pixel likelihood and view memory",
        "target colour, preferred image",
        _aif,
        DEFAULT_MODEL,
        # the paper's clamp 0.25 (dev, GQN model: 4.88 steps; 0.05: 5.08; 0.01: 4.93);
        # reuse_unchanged, dev 40 scenes, off / on: paper 2.98 / 2.98, lookalike 3.52 / 3.40,
        # large 5.10 / 4.97, decisions 3.9x faster on large (docs/levels.md)
        AgentConfig(
            mode="centre", remember_views=True, visited_not_goal=True, reuse_unchanged=True
        ),
        paper_steps=3.7,
        golden=True,
    ),
    AgentSpec(
        "aif-gqn",
        "aif's scoring on the paper's GQN-like model (separates model from scoring)",
        "target colour, preferred image",
        _aif,
        GQN_MODEL,
        AgentConfig(mode="centre", remember_views=True, visited_not_goal=True),
        paper_steps=3.7,
        only_levels=("paper",),
    ),
    AgentSpec(
        "aif-no-memory",
        "aif without view memory: every pose predicted from the belief alone, as the paper",
        "target colour, preferred image",
        _aif,
        DEFAULT_MODEL,
        AgentConfig(mode="centre", remember_views=False),
        only_levels=("paper",),  # an ablation of the paper level
    ),
    AgentSpec(
        "aif-paper",
        "faithful to the paper: Eq. 2 with its uniform pixel likelihood (Appendix A)",
        "target colour, preferred image",
        _aif,
        GQN_MODEL,
        AgentConfig(mode="paper", remember_views=False),
        paper_steps=3.7,
        only_levels=("paper",),
    ),
    AgentSpec(
        "aif-explore",
        "epistemic term only (the paper's Section 4.1)",
        "nothing",
        _aif,
        GQN_MODEL,
        AgentConfig(mode="explore", remember_views=False),
        only_levels=("paper",),
    ),
    AgentSpec(
        "aif-pymdp",
        "pymdp active inference on a hand-specified discrete model (target cell, pose) "
        "with a colour/shape detector; 1-step expected free energy",
        "target colour, preferred image",
        _pymdp,
        golden=True,
    ),
    AgentSpec(
        "ppo",
        "Stable-Baselines3 PPO on a memory canvas of everything seen",
        "target colour",
        _ppo,
        PPO_CHECKPOINT,
        golden=True,
    ),
    AgentSpec(
        "ppo-mask",
        "sb3-contrib MaskablePPO on ppo's memory canvas, visited poses masked",
        "target colour",
        _ppo,
        PPO_CHECKPOINT.with_name("ppo_mask_default.zip"),
        golden=True,
    ),
    AgentSpec(
        "ppo-lstm",
        "sb3-contrib RecurrentPPO on the latest view, pose and colour: no canvas, its own memory",
        "target colour",
        _ppo,
        PPO_CHECKPOINT.with_name("ppo_lstm_default.zip"),
        golden=True,
    ),
    AgentSpec(
        "zoo",
        "a PPO or RecurrentPPO model trained by rl-baselines3-zoo with baselines/zoo/ppo.yml "
        "or ppo_lstm.yml (--zoo-model)",
        "target colour",
        _zoo,
        on_request=True,
    ),
    AgentSpec("random", "uniform over unvisited poses, seeded", "nothing", _random, golden=True),
    AgentSpec(
        "grid",
        "the paper's systematic grid search, serpentine order",
        "nothing",
        _grid,
        paper_steps=12.5,
        golden=True,
    ),
    AgentSpec(
        "heuristic",
        "sweeps the poses that reveal most unseen cells; goes to the target once its colour shows",
        "target colour",
        _heuristic,
        golden=True,
    ),
    AgentSpec(
        "heuristic-template",
        "colour and shape templates from the preferred image; looks from above first where it can",
        "target colour, preferred image",
        _template,
        golden=True,
    ),
    AgentSpec(
        "bayes",
        "the level's limit: perfect perception of each footprint, Bayes-optimal plan",
        "target colour, the scene (privileged)",
        _bayes,
        golden=True,
    ),
    AgentSpec(
        "oracle", "knows the goal pose: 1 step", "the goal pose (privileged)", _oracle, golden=True
    ),
)

AGENTS: dict[str, AgentSpec] = {spec.name: spec for spec in _SPECS}
"""Every agent ``python -m analysis.compare --agents`` accepts, in the tables' order."""

AGENT_NAMES: tuple[str, ...] = tuple(AGENTS)
GOLDEN_AGENTS: tuple[str, ...] = tuple(name for name, spec in AGENTS.items() if spec.golden)
PAPER_STEPS: dict[str, float] = {
    name: spec.paper_steps for name, spec in AGENTS.items() if spec.paper_steps is not None
}
"""Steps-to-goal the paper reports (Section 4.2): active inference 3.7, grid search 12.5.
The paper's agent is our ``aif-paper``; ``aif`` and ``aif-gqn`` show it for comparison."""


def check_agent_names(names: list[str]) -> list[str]:
    unknown = [n for n in names if n not in AGENTS]
    if unknown:
        raise ValueError(f"unknown agent(s) {unknown}; choose from {list(AGENTS)}")
    return names


def build_policy(
    name: str, env: Any, config: SearchConfig, options: BuildOptions | None = None
) -> Policy:
    """The named agent, using its shipped checkpoint unless ``options`` names another."""
    check_agent_names([name])
    spec = AGENTS[name]
    options = options or BuildOptions()
    if not spec.runs_on(options.level):
        raise ValueError(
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
    if not spec.runs_on(options.level):
        return []
    shipped = spec.checkpoint_for(options.level, options.training_seed)
    if spec.aif is not None:
        stem = Path(options.model or shipped or "")
        stem = stem.with_suffix("") if stem.suffix in (".json", ".safetensors") else stem
        return [stem.with_suffix(".safetensors"), stem.with_suffix(".json")]
    if spec.build is _zoo:
        return [] if options.zoo_model is None else [Path(options.zoo_model)]
    if shipped is not None:
        zip_path = Path(_ppo_override(spec, options) or shipped)
        return [zip_path, zip_path.with_suffix(".json")]
    return []
