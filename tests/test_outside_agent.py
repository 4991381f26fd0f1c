"""Agents from outside the suite (issue #26): ``module:factory``, an installed package's
entry point, and the Python API, through compare and the Ray sweep, on real renders.

The example agent is docs/examples/centre_out.py, copied to a folder outside the suite's
packages; its steps on a scene are known in advance (the goal's place in its pose order).
"""

from __future__ import annotations

import json
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.agents import ENTRY_POINT_GROUP, get_agent
from analysis.api import evaluate
from analysis.compare import CompareArgs, compare
from analysis.sweep import SweepArgs, sweep
from envs.config import SearchConfig
from envs.scene import grid_xy, sample_scene

REPO_ROOT = Path(__file__).resolve().parents[1]
SCENES = "10000-10003"


def expected_steps(config: SearchConfig, scene_seed: int, target: int) -> int:
    """Centre-out's steps: the goal's place in its order, plus one."""
    xy = grid_xy(config)
    order = list(np.argsort(np.linalg.norm(xy - xy.mean(axis=0), axis=1), kind="stable"))
    goal = int(sample_scene(scene_seed, config).goal_index[target])
    return order.index(goal) + 1


@pytest.fixture()
def outside(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A folder outside the suite holding the example agent, first on this process's path
    only (not PYTHONPATH: a Ray worker must get it from the sweep)."""
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    shutil.copy(REPO_ROOT / "docs/examples/centre_out.py", folder / "centre_out.py")
    monkeypatch.syspath_prepend(str(folder))
    return folder


def check_steps(episodes: pd.DataFrame, name: str, config: SearchConfig) -> None:
    mine = episodes[episodes["agent"] == name]
    assert len(mine) == 4
    for row in mine.itertuples():
        assert row.steps == expected_steps(config, int(row.scene_seed), int(row.target))


def test_compare_runs_a_factory_named_module_colon_attribute(outside, small_bank, tmp_path, config):
    _, bank = small_bank
    name = "centre_out:make_agent"
    out = tmp_path / "cmp"
    summary, table = compare(
        CompareArgs(
            out=out,
            scene_seeds=SCENES,
            agents=[name, "grid"],
            backend="bank",
            bank=bank,
            figures=False,
        ),
        [],
    )
    check_steps(pd.read_csv(out / "episodes.csv"), name, config)
    assert list(summary["agent"]) == ["grid", name]  # the suite's agents first
    assert f"| {name} | 4 |" in table
    source = json.loads((out / "provenance.json").read_text())["outside_agents"][name]
    assert re.fullmatch(r"sha256:[0-9a-f]{16} \(1 files\)", source), source
    # an edited agent is another agent: resuming into its results is refused
    (outside / "centre_out.py").write_text((outside / "centre_out.py").read_text() + "\n# edited\n")
    from analysis import agent_plugins

    agent_plugins.outside_agent.cache_clear()
    with pytest.raises(ValueError, match="outside_agents"):
        compare(
            CompareArgs(
                out=out, scene_seeds=SCENES, agents=[name], backend="bank", bank=bank, figures=False
            ),
            [],
        )


def test_ray_workers_import_the_outside_agent(outside, small_bank, tmp_path, config):
    _, path = small_bank
    banks = tmp_path / "banks"
    (banks / "paper").mkdir(parents=True)
    (banks / "paper" / f"{SCENES}.npz").symlink_to(path)
    name = "centre_out:make_agent"
    args = SweepArgs(
        agents=[name],
        scene_seeds=SCENES,
        out=tmp_path / "sweep",
        banks=banks,
        shard_size=2,
        num_cpus=1,
        progress_bar=False,
    )
    table = sweep(args, [])
    episodes = pd.read_csv(args.out / "episodes.csv")
    check_steps(episodes, name, config)
    assert f"| paper | {name} | 1 |" in table
    provenance = json.loads((args.out / "provenance.json").read_text())
    assert provenance[f"paper/{name}/None"]["source"].startswith("sha256:")


def test_entry_point_agents_and_the_python_api(outside, small_bank, tmp_path, monkeypatch, config):
    site = tmp_path / "site"
    dist = site / "centre_out_agents-0.3.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: centre-out-agents\nVersion: 0.3\n")
    (dist / "entry_points.txt").write_text(
        f"[{ENTRY_POINT_GROUP}]\ncentre-out = centre_out:make_agent\n"
    )
    monkeypatch.syspath_prepend(str(site))
    from analysis import agent_plugins

    agent_plugins.outside_agent.cache_clear()
    spec = get_agent("centre-out")
    assert re.fullmatch(r"centre-out-agents==0\.3 sha256:[0-9a-f]{16} \(\d+ files\)", spec.source)
    assert spec.summary.startswith("Low poses from the table's centre outwards")
    _, bank = small_bank
    result = evaluate("centre-out", scene_seeds=SCENES, bank=bank, progress=False)
    check_steps(result.episodes, "centre-out", config)
    row = result.summary.iloc[0]
    assert row.mean_steps == pytest.approx(result.episodes["steps"].mean())
    assert row.expected_regret > 0  # a fixed order is not the optimal plan
    # a factory object itself, and what is refused
    import centre_out

    direct = evaluate(centre_out.make_agent, scene_seeds=SCENES, bank=bank, progress=False)
    assert direct.episodes["steps"].tolist() == result.episodes["steps"].tolist()
    with pytest.raises(TypeError, match="not an envs.policy.Policy"):
        evaluate(lambda config, options: object(), scene_seeds=SCENES, bank=bank, progress=False)
    with pytest.raises(ValueError, match="cannot import module 'no_such_module'"):
        get_agent("no_such_module:make_agent")
    with pytest.raises(ValueError, match="has no 'nothing'"):
        get_agent("centre_out:nothing")
    with pytest.raises(
        ValueError, match="unknown agent 'centre-in'.*the installed \\['centre-out'\\]"
    ):
        get_agent("centre-in")
    del sys.modules["centre_out"]


HELPER = "def order(config):\n    return [0, 1, 2]\n"
AGENT_WITH_HELPER = """
from envs.policy import Policy


class FixedOrder:
    name = "fixed"

    def reset(self, target, preferred, seed):
        import helper_order  # imported inside a function: provenance still hashes it

        self.todo = list(helper_order.order(None)) + list(range(3, 25))

    def act(self, obs):
        return self.todo.pop(0)


def make_agent(config, options):
    return FixedOrder()
"""


def test_provenance_covers_an_imported_helper_and_refuses_a_resume_after_its_edit(
    outside, small_bank, tmp_path
) -> None:
    """Issue #45: editing a helper module the agent imports, then resuming with more
    scenes, mixed old and new episodes; the helper is now part of the agent's source."""
    from analysis import agent_plugins

    (outside / "helper_order.py").write_text(HELPER)
    (outside / "helped.py").write_text(AGENT_WITH_HELPER)
    agent_plugins.outside_agent.cache_clear()
    before = get_agent("helped:make_agent").source
    assert before.endswith("(2 files)"), before
    _, bank = small_bank
    out = tmp_path / "cmp"

    def run(scenes: str) -> None:
        compare(
            CompareArgs(
                out=out, scene_seeds=scenes, agents=["helped:make_agent"], backend="bank",
                bank=bank, figures=False,
            ),
            [],
        )  # fmt: skip

    run("10000-10001")
    (outside / "helper_order.py").write_text(HELPER.replace("[0, 1, 2]", "[2, 1, 0]"))
    agent_plugins.outside_agent.cache_clear()
    assert get_agent("helped:make_agent").source != before
    with pytest.raises(ValueError, match="outside_agents"):
        run(SCENES)


def _fake_dist(site: Path, name: str, version: str, entries: str, files: dict[str, str]) -> None:
    dist = site / f"{name.replace('-', '_')}-{version}.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n{entries}\n")
    for file, text in files.items():
        (site / file).write_text(text)
    record = [f"{f},," for f in files] + [f"{dist.name}/METADATA,,", f"{dist.name}/RECORD,,"]
    (dist / "RECORD").write_text("\n".join(record) + "\n")


def test_installed_agents_edited_in_place_twice_registered_or_shadowing_are_caught(
    tmp_path, monkeypatch
) -> None:
    """An installed agent edited without a new version is another source; a name two
    packages register, or one that shadows the suite's ``random``, is refused naming both."""
    from analysis import agent_plugins

    site = tmp_path / "site"
    site.mkdir()
    agent = (REPO_ROOT / "docs/examples/centre_out.py").read_text()
    _fake_dist(site, "one-agent", "1.0", "shared = one_mod:make_agent\nrandom = one_mod:make_agent",
               {"one_mod.py": agent})  # fmt: skip
    _fake_dist(site, "other-agent", "2.0", "shared = other_mod:make_agent\nmine = other_mod:make_agent",
               {"other_mod.py": agent})  # fmt: skip
    monkeypatch.syspath_prepend(str(site))
    agent_plugins.outside_agent.cache_clear()
    with pytest.raises(ValueError, match="'shared' is registered twice: by one-agent==1.0"):
        get_agent("shared")
    with pytest.raises(ValueError, match="'random' is the suite's, and one-agent==1.0"):
        get_agent("random")
    before = get_agent("mine").source
    assert before.startswith("other-agent==2.0 sha256:")
    (site / "other_mod.py").write_text(agent + "\n# edited in place, same version\n")
    agent_plugins.outside_agent.cache_clear()
    assert get_agent("mine").source != before
    for module in ("one_mod", "other_mod"):
        sys.modules.pop(module, None)


class _Returns:
    name = "returns"

    def __init__(self, action: object) -> None:
        self.action = action

    def reset(self, target, preferred, seed) -> None:
        pass

    def act(self, obs) -> object:
        return self.action


@pytest.mark.parametrize("action", [3.0, True, "3", None, 2**70, -1, np.float32(3)])
def test_an_agent_that_breaks_the_contract_is_one_line(small_bank, action) -> None:
    """Issue #45: actions of 3.0, True, "3", None or 2**70 gave tracebacks (the last said
    "dtype object"); a factory returning None too. Now an ``AgentContractError``, a
    ``UserError``: one line and exit 2 under ``run_cli``, naming the agent and the value."""
    from envs.errors import AgentContractError, UserError

    _, bank = small_bank

    def factory(config, options):
        return _Returns(action)

    with pytest.raises(AgentContractError, match="agent 'returns': act\\(\\) returned") as error:
        evaluate(factory, scene_seeds=SCENES, bank=bank, progress=False)
    assert isinstance(error.value, UserError) and "\n" not in str(error.value)
    with pytest.raises(AgentContractError, match="its factory returned NoneType"):
        evaluate(lambda config, options: None, scene_seeds=SCENES, bank=bank, progress=False)


def test_an_entry_point_to_a_missing_module_is_one_line(tmp_path, monkeypatch) -> None:
    from analysis import agent_plugins

    site = tmp_path / "site"
    site.mkdir()
    _fake_dist(site, "gone-agent", "0.1", "gone = no_such_module_here:make_agent", {})
    monkeypatch.syspath_prepend(str(site))
    agent_plugins.outside_agent.cache_clear()
    with pytest.raises(ValueError, match="'gone': its entry point .* cannot be loaded"):
        get_agent("gone")


def test_provenance_covers_package_helpers_and_is_the_same_in_any_checkout(tmp_path) -> None:
    """``from mypkg import helper`` is hashed with the package's ``__init__``, and the hash
    names modules, not paths: the same agent in two folders has one source."""
    import importlib

    from analysis.outside_provenance import closure, module_digest

    digests = []
    for where in ("one", "two"):
        root = tmp_path / where
        (root / "mypkg").mkdir(parents=True)
        (root / "mypkg" / "__init__.py").write_text("")
        (root / "mypkg" / "helper.py").write_text("ORDER = [0, 1, 2]\n")
        (root / "pkg_agent.py").write_text("from mypkg import helper\nimport numpy\n")
        sys.path.insert(0, str(root))
        try:
            importlib.invalidate_caches()
            found = closure("pkg_agent")
            assert set(found) == {"pkg_agent", "mypkg", "mypkg.helper"}, found  # not numpy
            digests.append(module_digest("pkg_agent"))
        finally:
            sys.path.remove(str(root))
            for name in ("pkg_agent", "mypkg", "mypkg.helper"):
                sys.modules.pop(name, None)
    assert digests[0] == digests[1] and digests[0].endswith("(3 files)")
