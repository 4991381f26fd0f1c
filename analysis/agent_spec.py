"""The agent registry's types: what an agent is, is told, reads and has written into it.

``AgentSpec`` is one agent of the comparison (``analysis.agents`` lists the suite's;
``analysis.agent_plugins`` makes one for an agent from outside); ``BuildOptions`` is what a
caller may override when building it; ``Told``, ``TaskFact``, ``Kind`` and ``Structure``
describe it in the agent table.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from aif.agent import AgentConfig
from envs.config import SearchConfig
from envs.errors import UserError
from envs.levels import LEVELS, get_level
from envs.policy import Policy

__all__ = [
    "OPTION_NAMES",
    "AgentSpec",
    "BuildOptions",
    "Kind",
    "Structure",
    "TaskFact",
    "Told",
    "checkpoint_exists",
    "register_agent",
    "registered_agents",
]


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
    POSE_POSITIONS = "poses' positions"
    """Where each pose lies over the table (``envs.scene.pose_xy``)."""
    STEP_LIMIT = "step limit"
    """The episode's step limit (``SearchConfig.max_steps``)."""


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
    loads: Callable[[AgentSpec, BuildOptions], list[Path]] | None = field(
        default=None, kw_only=True
    )
    """The files it would load under given options, whose hashes decide its episodes
    (``checkpoint_files``; None: none)."""
    options: tuple[str, ...] = field(default=(), kw_only=True)
    """The ``BuildOptions`` overrides it honours (of ``OPTION_NAMES``): what a comparison's
    ``--model``, ``--num-samples``, ``--ppo`` or ``--zoo-model`` replaces of it, recorded in
    its result as its overrides."""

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
        return path is None or checkpoint_exists(path)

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
        folder = self.checkpoint.parent / get_level(level).subfolder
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
        # <name>_seed<k> with any one extension (.zip, .json, .pt); checkpoint_exists checks each
        pattern = re.compile(rf"{re.escape(self.checkpoint.stem)}_seed([1-9][0-9]*)(\.[a-z]+)?")
        found = (
            {int(m.group(1)) for f in folder.iterdir() if (m := pattern.fullmatch(f.name))}
            if folder.is_dir()
            else set()
        )
        return [0, *sorted(s for s in found if checkpoint_exists(self.checkpoint_for(level, s)))]


def checkpoint_exists(path: Path | None) -> bool:
    """Whether a checkpoint (a zip, or a model stem with its JSON) is there."""
    return path is not None and (path.exists() or path.with_suffix(".json").exists())


OPTION_NAMES = ("model", "num_samples", "ppo", "zoo_model")
"""The ``BuildOptions`` fields an agent may honour (``AgentSpec.options``)."""

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._:-]{0,99}")
_REGISTRY: dict[str, AgentSpec] = {}


def register_agent(spec: AgentSpec) -> AgentSpec:
    """Register an agent: the one call the suite's agents (``analysis.agent_entries``) and
    an outside package's make alike, beside their code. Returns ``spec``, checked:

    - its name is one word of letters, digits and ``._:-``, registered once;
    - ``told``, ``reads`` and ``written_in`` hold ``Told``, ``TaskFact`` and ``Structure``
      members; ``only_levels`` names levels; ``options`` names ``OPTION_NAMES``;
    - ``build`` and ``loads`` are callables ``build(spec, env, config, options) -> Policy``
      and ``loads(spec, options) -> [paths]``.

    A learned agent declares ``checkpoint``, its shipped file on the paper level: the file of
    the same name under ``<folder>/<level>/`` is its checkpoint on another level, and
    ``seeds/<name>_seed<k>`` beside that one the checkpoint of training seed ``k``
    (``AgentSpec.checkpoint_for``, ``training_seeds``).
    """
    if not isinstance(spec, AgentSpec):
        raise UserError(f"register_agent takes an AgentSpec, got {type(spec).__name__}")
    if not isinstance(spec.name, str) or not _NAME.fullmatch(spec.name):
        raise UserError(f"agent name {spec.name!r} must be one word of letters, digits and ._:-")
    checks: tuple[tuple[str, tuple[Any, ...], type], ...] = (
        ("told", spec.told, Told),
        ("reads", spec.reads, TaskFact),
        ("written_in", spec.written_in, Structure),
    )
    for what, values, kind in checks:
        if not isinstance(values, tuple) or not all(isinstance(v, kind) for v in values):
            raise UserError(f"agent {spec.name!r}: {what} must be a tuple of {kind.__name__}")
    unknown = [lv for lv in spec.only_levels or () if lv not in LEVELS]
    if unknown:
        raise UserError(f"agent {spec.name!r}: unknown levels {unknown}; levels are {list(LEVELS)}")
    bad = [o for o in spec.options if o not in OPTION_NAMES]
    if bad:
        raise UserError(f"agent {spec.name!r}: unknown options {bad}; choose from {OPTION_NAMES}")
    if not callable(spec.build) or (spec.loads is not None and not callable(spec.loads)):
        raise UserError(f"agent {spec.name!r}: build and loads must be callables")
    held = _REGISTRY.get(spec.name)
    if held is not None and held != spec:
        raise UserError(f"agent {spec.name!r} is registered twice, with different entries")
    _REGISTRY[spec.name] = spec
    return spec


def registered_agents() -> dict[str, AgentSpec]:
    """Every registered agent by name, in registration order (the suite's first)."""
    return dict(_REGISTRY)
