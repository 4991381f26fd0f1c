"""The generated tables (README.md, docs/results.md), and the registry's "told" facts checked against the agents.

An agent registered as not told the preferred image (or the target index) must act the
same when that input is blanked (or another colour's index): on real rendered views, the
same poses in the same order. A hand-written agent registered as told the target index
must act otherwise with another one on some scene. (A learned policy may ignore an input
it is given: ``ppo-lstm``'s takes the same poses whatever the colour. And on the paper
level ``heuristic-template`` judges shape only under the camera, at the goal, so a blank
preferred image leaves its episodes there unchanged.)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from analysis.agents import (
    AGENTS,
    AgentSpec,
    BuildOptions,
    Kind,
    Told,
    agents_for,
    build_policy,
)
from analysis.stats import equivalent
from analysis.tables import PAGES, README, TABLES, render
from envs.config import COLOURS
from envs.policy import Policy, episode_seed
from envs.view_bank import ViewBankSearchEnv

PAPER_AGENTS = agents_for("paper")


def _agents(keep: Any) -> list[Any]:
    """The paper level's agents ``keep(spec)`` selects; the active-inference ones (a model's
    decoding at every pose, tens of seconds) are slow tests."""
    return [
        pytest.param(name, marks=pytest.mark.slow) if AGENTS[name].aif is not None else name
        for name in PAPER_AGENTS
        if keep(AGENTS[name])
    ]


def test_readme_tables_are_generated_from_the_code() -> None:
    text = README.read_text()
    assert render(text) == text, "README.md is out of date: run make tables"
    for page, names in PAGES.items():  # docs/results.md holds seed 0's claims
        text = page.read_text()
        assert render(text, {n: TABLES[n] for n in names}) == text, f"{page}: run make tables"
    assert sorted(n for names in PAGES.values() for n in names) == sorted(TABLES)


def test_render_writes_between_the_markers_only() -> None:
    tables = {"t": lambda: "| a |\n|---|"}
    text = "intro\n<!-- t:begin: made by x -->\nold\nrows\n<!-- t:end -->\nrest\n"
    assert (
        render(text, tables)
        == "intro\n<!-- t:begin: made by x -->\n| a |\n|---|\n<!-- t:end -->\nrest\n"
    )
    for broken in ("no markers\n", "<!-- t:end -->\n<!-- t:begin -->\n", text + text):
        with pytest.raises(ValueError, match="'t' table needs one"):
            render(broken, tables)


def test_the_heldout_table_marks_a_failing_cell_and_gives_the_measured_reason() -> None:
    """Every (agent, level) the registry records as failing (``AgentSpec.failures``) gets a
    dagger in its cell and its reason after the table; no other cell gets one."""
    from analysis.tables import heldout_table

    table = heldout_table()
    failing = [(s.name, level) for s in AGENTS.values() for level, _ in s.failures]
    assert failing, "the registry records no failure to show"
    lines = table.splitlines()
    levels = [c.strip() for c in lines[0].strip("|").split("|")][1:]
    cells = {
        (row[0].strip().strip("`"), level): cell
        for line in lines[2:]
        if line.startswith("| `")
        for row in [line.strip("|").split("|")]
        for level, cell in zip(levels, row[1:], strict=True)
    }
    marked = {key for key, cell in cells.items() if "†" in cell}
    assert marked == set(failing)
    for name, level in failing:
        assert (
            f"`{name}` fails `{level}`" in lines[-1] and AGENTS[name].failure_on(level) in lines[-1]
        )


def _seeds_cells(table: str) -> dict[tuple[str, str], str]:
    """The README's seeds table as {(agent, level): cell}."""
    lines = table.splitlines()
    levels = [c.strip() for c in lines[0].strip("|").split("|")][1:]
    return {
        (row[0].strip().strip("`"), level): cell.strip()
        for line in lines[2:]
        for row in [line.strip("|").split("|")]
        for level, cell in zip(levels, row[1:], strict=True)
    }


def test_the_seeds_table_shows_seeds_and_untrained_agents_and_nothing_else() -> None:
    """Every learned agent with several training seeds on a level has that cell (its
    t-interval across seeds), every agent without training its one run's (its interval
    across scenes), from the across-seed summary; single-seed learned cells stay out. The
    p against aif's five seeds appears only where the other has five seeds or no training,
    with "level" where its TOST holds."""
    import pandas as pd

    from analysis.tables import SEEDS, seeds_table

    summary = pd.read_csv(SEEDS / "seeds_summary.csv")
    cells = _seeds_cells(seeds_table())
    learned = summary["agent"].map(lambda a: AGENTS[a].learned).astype(bool)
    several = summary[learned & (summary["n_seeds"] > 1)]
    untrained = summary[~learned]
    assert len(several) and len(untrained)
    for r in several.itertuples():
        assert cells[(r.agent, r.level)].startswith(
            f"{r.mean_of_means:.2f} [{r.seed_ci_low:.2f}, {r.seed_ci_high:.2f}] ({r.n_seeds})"
        )
    for r in untrained.itertuples():
        assert cells[(r.agent, r.level)].startswith(
            f"{r.mean_of_means:.2f} [{r.scene_ci_low:.2f}, {r.scene_ci_high:.2f}]"
        )
        assert "(" not in cells[(r.agent, r.level)]  # no seed count: nothing was trained
    shown = {key for key, cell in cells.items() if cell}
    wanted = [several, untrained]
    assert shown == {(r.agent, r.level) for table in wanted for r in table.itertuples()}
    paired = pd.read_csv(SEEDS / "seeds_paired.csv").set_index(["level", "agent"])
    aif_seeds = summary[summary["agent"] == "aif"].set_index("level")["n_seeds"]
    n_seeds = summary.set_index(["level", "agent"])["n_seeds"]
    for agent, level in shown:
        cell = cells[(agent, level)]
        if agent == "aif":
            assert " p " not in cell
        elif aif_seeds[level] >= 5 and (not AGENTS[agent].learned or n_seeds[(level, agent)] >= 5):
            p = paired.loc[(level, agent), "two_way_holm_p"]
            same = equivalent(
                paired.loc[(level, agent), "two_way_tost_holm_p"],
                paired.loc[(level, agent), "two_way_tost_power"],
            )
            assert cell.endswith(f" p {p:.2g}" + (", equivalent" if same else ""))
        else:
            assert " p " not in cell
    # an unadjusted TOST would have called paper's heuristic-template "level" (p 0.004 at
    # ±0.5 before issue #46); with the level's margin, Holm and the power rule, it is not
    assert not cells[("heuristic-template", "paper")].endswith(", equivalent")
    assert not any(", level" in c for c in cells.values())


def test_the_agent_table_shows_every_agent_and_its_told_column() -> None:
    table = TABLES["agents"]().splitlines()
    assert len(table) == 2 + len(AGENTS)
    for line, spec in zip(table[2:], AGENTS.values(), strict=True):
        assert line.startswith(f"| `{spec.name}` |")
        told = ", ".join(item.value for item in spec.told) or "nothing"
        assert f"| {told}" in line
    assert {n for n, s in AGENTS.items() if s.privileged} == {"bayes", "oracle"}


@pytest.fixture(scope="module")
def bank_env(small_bank) -> ViewBankSearchEnv:
    return ViewBankSearchEnv(small_bank[0])


def _poses(
    policy: Policy,
    env: ViewBankSearchEnv,
    scene: int,
    *,
    other_target: bool,
    blank: bool,
    max_poses: int,
    policy_seed: int = 0,
) -> list[int]:
    """The first ``max_poses`` poses ``policy`` visits on ``scene``, told another colour's
    index or a blank preferred image if asked (at reset and in every observation alike)."""
    obs, _ = env.reset(seed=scene)
    target = int(obs["target"])
    if other_target:
        target = (target + 1) % len(COLOURS)
    preferred = np.zeros_like(obs["preferred"]) if blank else obs["preferred"]

    def told(o: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {**o, "target": np.asarray(target, o["target"].dtype), "preferred": preferred}

    policy.reset(target, preferred, seed=episode_seed(scene, policy_seed))
    poses: list[int] = []
    done = False
    while not done and len(poses) < max_poses:
        poses.append(int(policy.act(told(obs))))
        obs, _, terminated, truncated, _ = env.step(poses[-1])
        done = terminated or truncated
    return poses


@pytest.fixture(scope="module")
def policies(bank_env) -> Callable[[str], Policy]:
    """Each agent built once for the module (``aif-pymdp`` compiles for seconds)."""
    built: dict[str, Policy] = {}

    def get(name: str) -> Policy:
        if name not in built:
            built[name] = build_policy(name, bank_env, bank_env.search_config, BuildOptions())
        return built[name]

    return get


def _episodes(
    name: str, policies: Callable[[str], Policy], env: ViewBankSearchEnv, **change: bool
) -> tuple[list, list]:
    """Each bank scene's poses as told, and with ``change`` made to what it is told: whole
    episodes, but the active-inference agents' first 5 poses on 2 scenes (``aif-paper``
    takes 2 s a decision and loops to the step limit on scene 10000)."""
    policy = policies(name)
    scenes = [int(s) for s in env.bank.seeds]
    max_poses = env.search_config.max_steps
    if AGENTS[name].aif is not None:
        scenes, max_poses = scenes[:2], 5
    asked = {"other_target": False, "blank": False, "max_poses": max_poses}
    plain = [_poses(policy, env, s, **asked) for s in scenes]
    changed = [_poses(policy, env, s, **{**asked, **change}) for s in scenes]
    return plain, changed


@pytest.mark.parametrize("name", _agents(lambda spec: Told.PREFERRED not in spec.told))
def test_an_agent_not_told_the_preferred_image_ignores_it(name, bank_env, policies) -> None:
    plain, blank = _episodes(name, policies, bank_env, blank=True)
    assert blank == plain


@pytest.mark.parametrize("name", _agents(lambda spec: Told.TARGET not in spec.told))
def test_an_agent_not_told_the_target_index_ignores_it(name, bank_env, policies) -> None:
    plain, other = _episodes(name, policies, bank_env, other_target=True)
    assert other == plain


def _hand_written_told_target(spec: AgentSpec) -> bool:
    learned = any(s.kind is Kind.LEARNED for s in spec.written_in)
    return Told.TARGET in spec.told and not learned


@pytest.mark.parametrize("name", _agents(_hand_written_told_target))
def test_a_hand_written_agent_told_the_target_index_reads_it(name, bank_env, policies) -> None:
    plain, other = _episodes(name, policies, bank_env, other_target=True)
    assert other != plain


@pytest.mark.parametrize("name", _agents(lambda spec: True))
def test_the_registry_says_which_agents_draw_on_the_policy_seed(name, bank_env, policies) -> None:
    """An agent registered ``stochastic`` (reported over several policy seeds) takes other
    poses under another policy seed on some scene; any other takes the same poses."""
    policy = policies(name)
    scenes = [int(s) for s in bank_env.bank.seeds]
    max_poses = bank_env.search_config.max_steps
    if AGENTS[name].aif is not None:  # decoding at every pose: its first poses suffice
        scenes, max_poses = scenes[:2], 3
    asked = {"other_target": False, "blank": False, "max_poses": max_poses}
    runs = [
        [_poses(policy, bank_env, s, **asked, policy_seed=seed) for s in scenes]
        for seed in (range(4) if AGENTS[name].stochastic else range(2))
    ]
    if AGENTS[name].stochastic:
        assert any(run != runs[0] for run in runs[1:]), f"{name}: the same poses under 4 seeds"
    else:
        assert runs[1] == runs[0], f"{name} is registered deterministic but draws on the seed"


def test_stuck_seeds_are_named_and_the_readme_shows_the_median() -> None:
    """Issue #46: a t-interval over two clusters of seeds hides a stuck seed. The rule
    (expected regret over 1.5 x the median seed's, or never opening high where the median
    seed does) on a hand-made table, then the README cell of every agent with a stuck seed
    carries the median and the stuck share, and no other cell does."""
    import pandas as pd

    from analysis.per_seed import stuck_reason, with_shape
    from analysis.tables import SEEDS, seeds_table

    assert stuck_reason(1.63, 0.46, 0.0, 0.9).startswith("expected regret 1.63 > 1.5 x")
    assert stuck_reason(0.50, 0.46, 0.0, 0.9) == "never opens high (median seed: 90%)"
    assert stuck_reason(0.50, 0.46, 0.0, 0.0) == "" and stuck_reason(0.6, 0.46, 1, 1) == ""
    per_seed = pd.DataFrame(
        dict(
            level="zoom",
            agent="aif",
            training_seed=[0, 1, 2],
            mean_steps=[2.4, 2.5, 3.6],
            stuck=["", "", "expected regret ..."],
        )
    )
    summary = pd.DataFrame(dict(level=["zoom", "zoom"], agent=["aif", "grid"]))
    shaped = with_shape(summary, per_seed).set_index("agent")
    assert shaped.loc["aif", "median_of_means"] == 2.5 and shaped.loc["aif", "stuck_seeds"] == "2"
    assert pd.isna(shaped.loc["grid", "stuck_seeds"])  # not trained: no seeds to be stuck
    shipped = pd.read_csv(SEEDS / "seeds_summary.csv", dtype={"stuck_seeds": str})
    cells = _seeds_cells(seeds_table())
    for r in shipped.itertuples():
        cell = cells.get((r.agent, r.level), "")
        stuck = str(r.stuck_seeds).split() if isinstance(r.stuck_seeds, str) else []
        if stuck and cell:
            assert f"median {r.median_of_means:.2f}, {len(stuck)}/{r.n_seeds} stuck" in cell
        else:
            assert "stuck" not in cell
    assert any("stuck" in c for c in cells.values())  # zoom's and large's aif seed 2


def test_the_readme_stays_short_and_leads_with_its_generated_finding() -> None:
    """At most 150 lines (issue #44), the one-sentence finding generated from the results."""
    text = README.read_text()
    assert len(text.splitlines()) <= 150
    assert "**Finding.**" in TABLES["headline"]() and TABLES["headline"]() in text
