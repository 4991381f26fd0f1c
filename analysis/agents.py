"""The one agent registry: every agent of the comparison, how to build it, what it is told.

Adding an agent to the suite is one ``AgentSpec`` entry in ``AGENTS``; the command-line
choices, the table's order and paper column, the golden set, the figures and the
provenance of a comparison all derive from it.

Agents from outside the suite need no edit here (``get_agent``, docs/agents.md):
``--agents mypkg.module:make_agent`` names a factory ``make_agent(config, options) ->
Policy``, and an installed package can add named agents through the entry-point group
``yolo_active_search.agents`` (as gymnasium's envs are added). They join the tables after
the suite's agents, and provenance hashes their module's source or records their
distribution's version.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import re
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import Enum
from functools import cache
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from aif.agent import AgentConfig
from aif.checkpoint import DEFAULT_MODEL, GQN_MODEL
from analysis.outside_provenance import distribution_digest, module_digest
from baselines.ppo.policy import DEFAULT_CHECKPOINT as PPO_CHECKPOINT
from envs.config import SearchConfig
from envs.errors import AgentContractError, UserError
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


class Told(Enum):
    """What an agent may be told at run time besides each step's view (image and pose).

    The observation dict repeats the target index and the preferred image at every step:
    an agent is told them when it reads them, at ``reset`` or from the dict.
    """

    TARGET = "target colour"
    """The target's colour index."""
    PREFERRED = "preferred image"
    """The preferred image (the target cube alone, centred under the camera)."""
    PREFERRED_OFF_PAPER = "preferred image (not on paper)"
    """The preferred image on the levels with look-alikes or high poses only (on paper
    its detector reads the target index alone)."""
    SCENE = "the scene (privileged)"
    """Every object's cell and colour, the goal included."""
    GOAL = "the goal pose (privileged)"
    """The episode's goal pose."""

    @property
    def privileged(self) -> bool:
        """Whether it is the answer, or part of it, rather than a statement of the task."""
        return self in (Told.SCENE, Told.GOAL)


class TaskFact(Enum):
    """A fact of the task's configuration (``SearchConfig``, ``envs.scene``) an agent is
    built from: what it knows of the task without having looked."""

    POSE_COUNT = "pose count"
    GRID = "grid layout"
    """Rows, columns and where each cell lies (low pose ``i`` above cell ``i``)."""
    VIEWPOINTS = "poses' viewpoints"
    """Every pose's 7-D camera viewpoint (``envs.scene.camera_poses``)."""
    FOOTPRINTS = "footprints"
    """Which cells each pose's view shows (``envs.scene.footprints``)."""
    POSE_HEIGHTS = "pose heights"
    FOV = "field of view"
    CUBE_SIZE = "cube size"
    HIGH_POSES = "which poses are high"
    LOOKALIKES = "look-alikes per colour"
    """How many distractors share each target colour (``SearchConfig.distractors``)."""
    LOOKALIKE_SHAPES = "look-alikes' shapes"
    """The shapes of the distractors of each target colour (``SearchConfig.distractors``)."""


class Kind(Enum):
    """How a piece of the task's structure got into an agent."""

    LEARNED = "model learned"
    """Trained on train scenes."""
    GIVEN = "model given"
    """A generative model or world model written by hand."""
    RULES = "rules"
    """Hand-written decision or perception rules."""


@dataclass(frozen=True)
class Structure:
    """One piece of the task's structure written into an agent."""

    kind: Kind
    what: str
    """What it is, in a short phrase."""

    def __str__(self) -> str:
        return f"{self.kind.value}: {self.what}"


@dataclass(frozen=True)
class AgentSpec:
    """One agent of the comparison, with what it is told and what is written into it.

    ``told``, ``reads``, ``written_in`` and ``dev_tuned`` state what the code does
    (tests/test_tables.py checks some of it against the agents); the README's agent
    table is generated from them (``python -m analysis.tables``).
    """

    name: str
    """The name ``--agents`` takes and the tables show."""
    summary: str
    """What it is, in a line."""
    told: tuple[Told, ...]
    """What it reads at run time besides each step's view and pose (empty: nothing)."""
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
    stochastic: bool = False
    """Whether its choices draw on the episode seed (``envs.policy.episode_seed``, from the
    scene and ``--policy-seed``): its held-out row is reported over several policy seeds."""
    reads: tuple[TaskFact, ...] = field(kw_only=True)
    """The facts of the task's configuration it is built from (empty: none)."""
    written_in: tuple[Structure, ...] = field(kw_only=True)
    """The task's structure written into it: models learned or given, rules (empty: none)."""
    dev_tuned: str = field(kw_only=True)
    """What of it was chosen by its results on dev scenes, as the repository records it
    ("": nothing)."""
    failures: tuple[tuple[str, str], ...] = field(default=(), kw_only=True)
    """(level, measured reason) where it is known to fail the level (below 90% success):
    each level's held-out caption and the README's table give the reason with the number."""
    source: str = field(default="", kw_only=True)
    """An outside agent's origin, for provenance: ``sha256:<hex>`` of its module's source
    file, or ``<distribution>==<version>`` for an entry point ("": one of the suite's)."""

    @property
    def privileged(self) -> bool:
        """Whether it is told part of the answer (the scene or the goal)."""
        return any(item.privileged for item in self.told)

    @property
    def tuned_on_dev(self) -> bool:
        """Whether anything of it was chosen by its results on dev scenes."""
        return bool(self.dev_tuned)

    def failure_on(self, level: str) -> str:
        """The measured reason it fails ``level`` ("": none recorded)."""
        return dict(self.failures).get(level, "")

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
            raise UserError(f"training seed must be non-negative, got {training_seed}")
        folder = self.checkpoint.parent if level == "paper" else self.checkpoint.parent / level
        if training_seed == 0:
            return folder / self.checkpoint.name
        name = f"{self.checkpoint.stem}_seed{training_seed}{self.checkpoint.suffix}"
        return folder / "seeds" / name

    def training_seeds(self, level: str) -> list[int]:
        """The training seeds whose checkpoints are shipped on ``level`` ([0, ...], sorted).

        Every ``seeds/<name>_seed<k>`` counts, gaps included: seeds trained out of order
        (seed 3 shipped before seed 2) are listed as soon as they land."""
        if not self.runs_on(level):
            return []
        if self.checkpoint is None:  # nothing trained: its one "seed" is the agent itself
            return [0]
        seed_one = self.checkpoint_for(level, 1)
        assert seed_one is not None
        folder = seed_one.parent  # seeds/ beside the level's seed 0
        # <name>_seed<k> with any one extension (.zip, .json, .pt); _exists checks each
        pattern = re.compile(rf"{re.escape(self.checkpoint.stem)}_seed([1-9][0-9]*)(\.[a-z]+)?")
        found = (
            {int(m.group(1)) for f in folder.iterdir() if (m := pattern.fullmatch(f.name))}
            if folder.is_dir()
            else set()
        )
        return [0, *sorted(s for s in found if _exists(self.checkpoint_for(level, s)))]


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


def _ppo_override(spec: AgentSpec, opts: BuildOptions) -> Path | None:
    """``--ppo`` replaces the checkpoint of the ``ppo`` agent only (not its variants)."""
    return opts.ppo if spec.name == "ppo" else None


def _shipped(spec: AgentSpec, opts: BuildOptions) -> Path:
    path = spec.checkpoint_for(opts.level, opts.training_seed)
    if path is None or not spec.runs_on(opts.level):
        raise UserError(
            f"{spec.name} has no checkpoint for level {opts.level!r} (it runs on {list(spec.levels)})"
        )
    if not _exists(path):
        raise UserError(
            f"{spec.name} has no checkpoint of training seed {opts.training_seed} on level "
            f"{opts.level!r} ({path}; shipped seeds: {spec.training_seeds(opts.level)}); "
            "make it with python -m analysis.sweep train"
        )
    return path


def _zoo(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
    from baselines.ppo.policy import load_zoo

    if opts.zoo_model is None:
        raise UserError(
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


_MAP_MODEL = Structure(
    Kind.LEARNED,
    "map model (a view reads and writes its pose's 3 x 3 cells; zoom's high views 5 x 5) "
    "trained on the level's 3,000 train-large scenes",
)
_GQN_MODEL = Structure(
    Kind.LEARNED,
    "GQN-like model (one 32-D latent, no map) trained on the 250 train scenes, then "
    "fine-tuned on 3,000 train-large",
)
_AIF_RULES = Structure(
    Kind.RULES, "a visited pose is not the goal; the scene is static (view memory)"
)
_MAP_DEV = "the map model (3.16 dev steps against 3.79-4.23 for the others)"
_GQN_DEV = "the model's training recipe (dev SSE and steps)"
_PPO_READS = (
    TaskFact.GRID,
    TaskFact.POSE_COUNT,
    TaskFact.HIGH_POSES,
    TaskFact.FOOTPRINTS,
    TaskFact.POSE_HEIGHTS,
    TaskFact.FOV,
)
_PPO_POLICY = Structure(
    Kind.LEARNED,
    "policy trained for 1 M steps on the level's train scenes (250; zoom: the 3,000 of "
    "train-large), over a hand-built canvas: each view pasted at its pose's cell (high views "
    "projected)",
)

_SPECS = (
    AgentSpec(
        "aif",
        "active inference, Eq. 2 with a centre-weighted pixel likelihood and view memory "
        "(the suite's default)",
        (Told.PREFERRED,),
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
        stochastic=True,
        reads=(TaskFact.VIEWPOINTS,),
        written_in=(_MAP_MODEL, _AIF_RULES),
        dev_tuned=f"{_MAP_DEV}; the variance clamp (the paper's kept) and reuse_unchanged",
    ),
    AgentSpec(
        "aif-gqn",
        "aif's scoring on the paper's GQN-like model (separates model from scoring)",
        (Told.PREFERRED,),
        _aif,
        GQN_MODEL,
        AgentConfig(mode="centre", remember_views=True, visited_not_goal=True),
        paper_steps=3.7,
        only_levels=("paper",),
        stochastic=True,
        reads=(TaskFact.VIEWPOINTS,),
        written_in=(_GQN_MODEL, _AIF_RULES),
        dev_tuned=f"{_GQN_DEV}; the variance clamp (the paper's kept)",
    ),
    AgentSpec(
        "aif-no-memory",
        "aif without view memory: every pose predicted from the belief alone, as the paper",
        (Told.PREFERRED,),
        _aif,
        DEFAULT_MODEL,
        AgentConfig(mode="centre", remember_views=False),
        only_levels=("paper",),  # an ablation of the paper level
        stochastic=True,
        reads=(TaskFact.VIEWPOINTS,),
        written_in=(_MAP_MODEL,),
        dev_tuned=_MAP_DEV,
    ),
    AgentSpec(
        "aif-paper",
        "faithful to the paper: Eq. 2 with its uniform pixel likelihood (Appendix A)",
        (Told.PREFERRED,),
        _aif,
        GQN_MODEL,
        AgentConfig(mode="paper", remember_views=False),
        paper_steps=3.7,
        only_levels=("paper",),
        stochastic=True,
        reads=(TaskFact.VIEWPOINTS,),
        written_in=(_GQN_MODEL,),
        dev_tuned=_GQN_DEV,
    ),
    AgentSpec(
        "aif-explore",
        "epistemic term only (the paper's Section 4.1)",
        (),
        _aif,
        GQN_MODEL,
        AgentConfig(mode="explore", remember_views=False),
        only_levels=("paper",),
        stochastic=True,
        reads=(TaskFact.VIEWPOINTS,),
        written_in=(_GQN_MODEL,),
        dev_tuned=_GQN_DEV,
    ),
    AgentSpec(
        "aif-pymdp",
        "pymdp active inference on a hand-specified discrete model (target cell, pose) "
        "with a colour/shape detector; 1-step expected free energy",
        (Told.TARGET, Told.PREFERRED_OFF_PAPER),
        _pymdp,
        golden=True,
        reads=(
            TaskFact.FOOTPRINTS,
            TaskFact.LOOKALIKES,
            TaskFact.LOOKALIKE_SHAPES,
            TaskFact.GRID,
            TaskFact.HIGH_POSES,
            TaskFact.POSE_HEIGHTS,
            TaskFact.FOV,
            TaskFact.CUBE_SIZE,
        ),
        written_in=(
            Structure(
                Kind.GIVEN,
                "a POMDP written from the footprints and the look-alike count (uniform "
                "prior over the target's cell, joint with the look-alike's where that fits: "
                "600 states on lookalike and zoom); detector error 0.02",
            ),
            Structure(
                Kind.RULES,
                "the goal is the cell under a low pose; a high pose is never the goal; "
                "a visited pose is not the goal; from above, the look-alikes' shapes say "
                "whether the cube is the larger blob or the smaller",
            ),
        ),
        dev_tuned="the template detector's thresholds (lookalike dev views); planning "
        "horizon 1 (2 no better on dev)",
    ),
    AgentSpec(
        "ppo",
        "Stable-Baselines3 PPO on a memory canvas of everything seen",
        (Told.TARGET,),
        _ppo,
        PPO_CHECKPOINT,
        golden=True,
        reads=_PPO_READS,
        written_in=(_PPO_POLICY,),
        dev_tuned="",
    ),
    AgentSpec(
        "ppo-mask",
        "sb3-contrib MaskablePPO on ppo's memory canvas, visited poses masked (action_masks())",
        (Told.TARGET,),
        _ppo,
        PPO_CHECKPOINT.with_name("ppo_mask_default.zip"),
        golden=True,
        reads=_PPO_READS,
        written_in=(_PPO_POLICY, Structure(Kind.RULES, "a visited pose is not the goal (masked)")),
        dev_tuned="",
    ),
    AgentSpec(
        "ppo-lstm",
        "sb3-contrib RecurrentPPO on the latest view (8 x 8 px), pose and colour: no canvas, "
        "its own memory; actions sampled from its policy, seeded",
        (Told.TARGET,),
        _ppo,
        PPO_CHECKPOINT.with_name("ppo_lstm_default.zip"),
        golden=True,
        stochastic=True,  # greedy, its LSTM policy repeats poses (docs/experiments.md)
        reads=(TaskFact.GRID, TaskFact.POSE_COUNT, TaskFact.HIGH_POSES),
        written_in=(
            Structure(
                Kind.LEARNED,
                "policy trained for 1 M steps on the level's train scenes (250; zoom: the 3,000 "
                "of train-large); its LSTM is its only memory",
            ),
            Structure(
                Kind.RULES,
                "action head: each pose also scored by its offset from the latest view's cell "
                "(the 3 x 3 cells around a low pose, 5 x 5 around a high one's)",
            ),
        ),
        dev_tuned="sampled, not greedy, actions (lookalike dev: 11.7 steps against 29.4)",
        failures=(
            (
                "large",
                "measured on 40 dev scenes, two training seeds each: ppo's own per-cell head "
                "on the LSTM, its grid given a per-cell projection of the LSTM's state, "
                "collapses as ppo-lstm's head does (32.3 and 34.0 steps, 55-57% success), "
                "and learns large when ppo's visited mask is handed to it instead (14.1 and "
                "18.0 steps, 100%): in ppo's 1 M-step budget the LSTM does not learn the "
                "memory of where it looked (benchmarks/lstm_head_check.py, "
                "docs/experiments.md)",
            ),
        ),
    ),
    AgentSpec(
        "zoo",
        "a PPO or RecurrentPPO model trained by rl-baselines3-zoo with baselines/zoo/ppo.yml "
        "or ppo_lstm.yml (--zoo-model)",
        (Told.TARGET,),
        _zoo,
        on_request=True,
        reads=(TaskFact.GRID, TaskFact.POSE_COUNT),
        written_in=(
            Structure(
                Kind.LEARNED, "the user's policy, over ppo's canvas or ppo-lstm's latest view"
            ),
        ),
        dev_tuned="",
    ),
    AgentSpec(
        "random",
        "uniform over unvisited poses, seeded",
        (),
        _random,
        golden=True,
        stochastic=True,
        reads=(TaskFact.POSE_COUNT,),
        written_in=(Structure(Kind.RULES, "uniform over the poses not yet visited"),),
        dev_tuned="",
    ),
    AgentSpec(
        "grid",
        "the paper's systematic grid search, serpentine order",
        (),
        _grid,
        paper_steps=12.5,
        golden=True,
        reads=(TaskFact.GRID,),
        written_in=(Structure(Kind.RULES, "one serpentine sweep of the low poses"),),
        dev_tuned="",
    ),
    AgentSpec(
        "heuristic",
        "sweeps the poses that reveal most unseen cells; goes to the target once its colour shows",
        (Told.TARGET,),
        _heuristic,
        golden=True,
        reads=(
            TaskFact.FOOTPRINTS,
            TaskFact.GRID,
            TaskFact.HIGH_POSES,
            TaskFact.POSE_HEIGHTS,
            TaskFact.FOV,
            TaskFact.CUBE_SIZE,
        ),
        written_in=(
            Structure(
                Kind.RULES,
                "the target is where its colour channel dominates, on the cell under the "
                "nearest low pose; sweep the low pose showing most unseen cells; never a "
                "high pose",
            ),
        ),
        dev_tuned="",
    ),
    AgentSpec(
        "heuristic-template",
        "colour and shape templates from the preferred image; looks from above first where it can",
        (Told.TARGET, Told.PREFERRED),
        _template,
        golden=True,
        reads=(
            TaskFact.FOOTPRINTS,
            TaskFact.GRID,
            TaskFact.HIGH_POSES,
            TaskFact.POSE_HEIGHTS,
            TaskFact.FOV,
            TaskFact.CUBE_SIZE,
        ),
        written_in=(
            Structure(
                Kind.RULES,
                "the goal is the cell under a low pose, judged from a low view only (its rule "
                "reads colour, not size, from a high view); widest high view first; nearest "
                "candidate next",
            ),
        ),
        dev_tuned="shape thresholds (area ratio, squareness; lookalike dev views)",
    ),
    AgentSpec(
        "bayes",
        "the level's limit: perfect perception of each footprint, Bayes-optimal plan",
        (Told.TARGET, Told.SCENE),
        _bayes,
        golden=True,
        reads=(TaskFact.FOOTPRINTS, TaskFact.LOOKALIKES, TaskFact.GRID, TaskFact.HIGH_POSES),
        written_in=(
            Structure(
                Kind.GIVEN,
                "the exact prior (objects on distinct uniform cells) and perception (a view "
                "shows which object stands on each cell of its footprint); its Bayes-optimal "
                "plan (on large depth 2, whose decisions score 0 against the exact plan)",
            ),
        ),
        dev_tuned="",
    ),
    AgentSpec(
        "oracle",
        "knows the goal pose: 1 step",
        (Told.GOAL,),
        _oracle,
        golden=True,
        reads=(),
        written_in=(),
        dev_tuned="",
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


ENTRY_POINT_GROUP = "yolo_active_search.agents"
"""The entry-point group through which an installed package adds named agents: each entry
names an ``AgentFactory``."""

AgentFactory = Callable[[SearchConfig, BuildOptions], Policy]
"""What an outside agent is: given the level's task configuration and the build options
(``options.level``, ``options.training_seed``), a fresh ``envs.policy.Policy``. Optional
attributes describe it in the tables: ``told`` (``Told`` members or their values: what it
reads at run time besides each view) and ``dev_tuned`` (what was chosen on dev scenes)."""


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
    registered = _entry_points_named(tuple(sys.path)).get(name, [])
    if name in AGENTS and registered:
        raise UserError(
            f"agent {name!r} is the suite's, and {_origin(registered[0])} registers it too "
            f"(entry point {registered[0].value}): that package must rename its agent"
        )
    if len(registered) > 1:
        origins = " and ".join(f"{_origin(ep)} ({ep.value})" for ep in registered)
        raise UserError(f"agent {name!r} is registered twice: by {origins}")
    if name in AGENTS:
        return AGENTS[name]
    if base_name(name) != name:  # a relabelled record's run of a built-in: describe it as that
        return AGENTS[base_name(name)]
    return _outside_agent(name)


@cache
def _entry_points_named(path: tuple[str, ...]) -> dict[str, list[Any]]:
    """The installed agents' entry points by name (read once per ``sys.path``)."""
    named: dict[str, list[Any]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        named.setdefault(ep.name, []).append(ep)
    return named


def _origin(ep: Any) -> str:
    dist = ep.dist
    return f"{dist.name}=={dist.version}" if dist is not None else "an entry point"


@cache
def _outside_agent(name: str) -> AgentSpec:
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
                f"unknown agent {name!r}; choose from {list(AGENTS)}"
                + (f", the installed {installed}" if installed else "")
                + ", or name a factory as module:attribute"
            )
        try:
            factory = found[0].load()
        except ImportError as exc:  # an entry point to a module that is not there
            raise UserError(
                f"agent {name!r}: its entry point {found[0].value} ({_origin(found[0])}) "
                f"cannot be loaded ({exc})"
            ) from exc
        dist = found[0].dist
        where = found[0].module
        source = distribution_digest(dist, where) if dist is not None else module_digest(where)
    if not callable(factory):
        raise UserError(f"agent {name!r} is not a factory: {factory!r} is not callable")
    doc = (inspect.getdoc(factory) or "an agent from outside the suite").strip().splitlines()[0]
    return AgentSpec(
        name,
        doc,
        tuple(Told(t.value if isinstance(t, Told) else t) for t in getattr(factory, "told", ())),
        _outside_build(factory),
        reads=(),
        written_in=(),
        dev_tuned=str(getattr(factory, "dev_tuned", "")),
        source=source,
    )


def _outside_build(factory: AgentFactory) -> Callable[..., Policy]:
    def build(spec: AgentSpec, env: Any, config: SearchConfig, opts: BuildOptions) -> Policy:
        policy = factory(config, opts)
        if not isinstance(policy, Policy):
            raise AgentContractError(
                f"agent {spec.name!r}: its factory returned {type(policy).__name__}, not an "
                "envs.policy.Policy (name, reset(target, preferred, seed), act(obs) -> int)"
            )
        return policy

    return build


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
