"""What each agent reads of the task, recorded while it is built and acts (``analysis.task_reads``),
against what its registry entry declares (``AgentSpec.reads``: the agent table's "told" column).

Every agent runs on one real-rendered scene of the paper level and one of ``zoom`` (the only
level with high poses; the others differ from paper in numbers, not in what is read): the
active-inference agents for three decisions (seconds each), the others to the goal. The
union of both levels' reads must be its declaration, no more and no less.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from analysis.agents import AGENTS, BuildOptions, TaskFact, build_policy
from analysis.task_reads import paused, recording_code, recording_reads, tuned_on_dev
from envs.config import SearchConfig
from envs.levels import get_level
from envs.policy import episode_seed
from envs.scene import footprints
from envs.view_bank import ViewBankSearchEnv, render_bank

SCENE = 10_000
LEVELS = ("paper", "zoom")


@pytest.fixture(scope="module")
def level_envs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, ViewBankSearchEnv]:
    envs = {}
    for name in LEVELS:
        path = tmp_path_factory.mktemp(f"reads_{name}") / "views.npz"
        bank = render_bank([SCENE], get_level(name).config, path, progress=False)
        envs[name] = ViewBankSearchEnv(bank)
    return envs


_RECORDED: dict[tuple[str, str], tuple[set[TaskFact], set[str]]] = {}


def _reads(name: str, level: str, env: ViewBankSearchEnv) -> tuple[set[TaskFact], set[str]]:
    """The facts ``name`` reads and the suite modules whose code runs, built and acting on
    ``level`` (recorded once per agent and level for this module's tests)."""
    if (name, level) in _RECORDED:
        return _RECORDED[name, level]
    spec = AGENTS[name]
    obs, _ = env.reset(seed=SCENE)
    decisions = 3 if spec.aif is not None else env.search_config.max_steps
    with recording_reads() as facts, recording_code() as modules:
        policy = build_policy(name, env, env.search_config, BuildOptions(level=level))
        policy.reset(int(obs["target"]), obs["preferred"], seed=episode_seed(SCENE, 0))
        for _ in range(decisions):
            pose = policy.act(obs)
            with paused():  # the environment's own reads are not the agent's
                obs, _, terminated, truncated, _ = env.step(pose)
            if terminated or truncated:
                break
    _RECORDED[name, level] = (set(facts), set(modules))
    return _RECORDED[name, level]


@pytest.mark.parametrize("name", [n for n, s in AGENTS.items() if not s.on_request])
def test_an_agent_reads_what_its_entry_declares(name: str, level_envs) -> None:
    read: set[TaskFact] = set()
    for level, env in level_envs.items():
        if AGENTS[name].runs_on(level):
            read |= _reads(name, level, env)[0]
    declared = set(AGENTS[name].reads)
    undeclared = sorted(f.value for f in read - declared)
    unread = sorted(f.value for f in declared - read)
    assert not undeclared and not unread, f"{name} reads {undeclared} undeclared; {unread} unread"


@pytest.mark.parametrize("name", [n for n, s in AGENTS.items() if not s.on_request])
def test_an_agent_names_every_constant_chosen_on_views_that_its_code_runs(
    name: str, level_envs
) -> None:
    """Its ``dev_tuned`` names each ``TUNED_ON_DEV`` constant of every module whose code
    ran while it was built and acted (the dev-tuned column, recorded like the told one)."""
    ran: set[str] = set()
    for level, env in level_envs.items():
        if AGENTS[name].runs_on(level):
            ran |= _reads(name, level, env)[1]
    unnamed = [c for c in tuned_on_dev(ran) if c.rsplit(".", 1)[1] not in AGENTS[name].dev_tuned]
    assert not unnamed, f"{name}'s dev_tuned does not name {unnamed}"


class _ReadsFootprints:
    """A policy that looks where its config's footprints say, and knows nothing else."""

    name = "toy"

    def __init__(self, config: SearchConfig) -> None:
        self.config = config

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self.order = list(np.argsort(-footprints(self.config).sum(axis=1)))

    def act(self, obs: dict[str, np.ndarray]) -> int:
        return int(self.order.pop(0))


def test_the_recorder_sees_a_derived_fact_a_field_and_nothing_else(tmp_path: Path) -> None:
    config = SearchConfig()
    with recording_reads() as facts:
        policy = _ReadsFootprints(config)
        policy.reset(0, np.zeros(1))
    assert facts == {TaskFact.FOOTPRINTS}  # the grid footprints() reads inside is not counted
    with recording_reads() as facts:
        _ = config.high_grid, config.num_poses, config == SearchConfig(), config.fingerprint()
        with paused():
            _ = config.fov_rad
    assert facts == {TaskFact.HIGH_POSES, TaskFact.POSE_COUNT}
    _ = config.grid_rows  # outside the block: hooks are gone
    assert facts == {TaskFact.HIGH_POSES, TaskFact.POSE_COUNT}


def test_a_cached_planner_is_read_again_and_the_hooks_are_always_removed() -> None:
    """Reads behind a process-wide cache count in every recording (the test order does not
    matter), and neither a failure inside nor a second recording leaves a hook behind."""
    import envs.scene
    from baselines.bayes import planners_by_target

    original = envs.scene.footprints
    for _ in range(2):
        with recording_reads() as facts:
            planners_by_target(SearchConfig())
        assert TaskFact.FOOTPRINTS in facts
    with pytest.raises(ZeroDivisionError), recording_reads():
        _ = 1 / 0
    with recording_reads(), pytest.raises(RuntimeError, match="once at a time"):
        with recording_reads():
            pass
    assert envs.scene.footprints is original
    assert SearchConfig.__getattribute__ is object.__getattribute__
