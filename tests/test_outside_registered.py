"""An outside agent registered with ``register_agent``, as the suite's own are (issue #44):
a checkpoint per level and training seed, ``only_levels``, ``stochastic`` and what is
written into it, seen in a comparison, a sweep and the agent table, on real renders."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from analysis.agent_spec import AgentSpec
from analysis.agents import AGENTS, get_agent, register_agent
from analysis.compare import CompareArgs, compare
from analysis.sweep import SweepArgs, sweep
from analysis.tables import agents_table
from envs.errors import UserError
from envs.runs import file_sha256
from envs.scene import sample_scene
from envs.splits import target_for

SCENES = "10000-10003"
NAME = "memorised:SPEC"

MODULE = '''
"""Visits the low poses in an order read from its checkpoint (one file per level and seed)."""
import json
from pathlib import Path

from analysis.agents import AgentSpec, Kind, Structure, TaskFact, register_agent

HERE = Path(__file__).resolve().parent


class Memorised:
    name = "memorised"

    def __init__(self, order):
        self.order = order

    def reset(self, target, preferred, seed):
        self.todo = list(self.order)

    def act(self, obs):
        return self.todo.pop(0) if self.todo else self.order[0]


def build(spec, env, config, options):
    path = spec.checkpoint_for(options.level, options.training_seed)
    return Memorised(json.loads(path.read_text())["order"])


def loads(spec, options):
    return [spec.checkpoint_for(options.level, options.training_seed)]


SPEC = register_agent(
    AgentSpec(
        "memorised",
        "low poses in a memorised order",
        (),
        build,
        HERE / "ckpt" / "order.json",
        only_levels=("paper", "lookalike"),
        loads=loads,
        reads=(TaskFact.POSE_COUNT,),
        written_in=(Structure(Kind.LEARNED, "a pose order per level"),),
        dev_tuned="",
    )
)
'''


def _write_order(path: Path, order: list[int]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"order": order}))


@pytest.fixture()
def memorised(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    (folder / "memorised.py").write_text(textwrap.dedent(MODULE))
    _write_order(folder / "ckpt" / "order.json", list(range(25)))  # paper, seed 0
    _write_order(folder / "ckpt" / "seeds" / "order_seed1.json", list(range(24, -1, -1)))
    _write_order(folder / "ckpt" / "lookalike" / "order.json", list(range(25)))
    monkeypatch.syspath_prepend(str(folder))
    from analysis import agent_plugins

    agent_plugins.outside_agent.cache_clear()
    return folder


def _expected(seed: int, order: list[int], config) -> int:
    goal = int(sample_scene(seed, config).goal_index[target_for(seed)])
    return order.index(goal) + 1


def test_a_registered_outside_agent_declares_what_a_built_in_does(memorised) -> None:
    spec = get_agent(NAME)
    assert spec.checkpoint_for("lookalike") == memorised / "ckpt" / "lookalike" / "order.json"
    assert spec.checkpoint_for("paper", 1) == memorised / "ckpt" / "seeds" / "order_seed1.json"
    assert spec.training_seeds("paper") == [0, 1]
    assert spec.levels == ["paper", "lookalike"]  # only_levels, and its checkpoints there
    assert spec.source.startswith("sha256:")
    row = next(line for line in agents_table([*AGENTS.values(), spec]).splitlines() if NAME in line)
    assert "**model learned**: a pose order per level" in row
    assert "config: pose count" in row and "ckpt/order.json" in row


def test_it_runs_in_a_comparison_with_its_checkpoint(memorised, small_bank, tmp_path, config):
    _, bank = small_bank
    out = tmp_path / "cmp"
    compare(
        CompareArgs(
            out=out, scene_seeds=SCENES, agents=[NAME], backend="bank", bank=bank, figures=False
        ),
        [],
    )
    episodes = pd.read_csv(out / "episodes.csv")
    assert [int(r.steps) for r in episodes.itertuples()] == [
        _expected(int(r.scene_seed), list(range(25)), config) for r in episodes.itertuples()
    ]
    provenance = json.dumps(json.loads((out / "provenance.json").read_text()))
    assert file_sha256(memorised / "ckpt" / "order.json") in provenance


def test_it_runs_in_a_sweep_over_training_seeds(memorised, small_bank, tmp_path, config):
    _, path = small_bank
    banks = tmp_path / "banks"
    (banks / "paper").mkdir(parents=True)
    (banks / "paper" / f"{SCENES}.npz").symlink_to(path)
    args = SweepArgs(
        agents=[NAME],
        scene_seeds=SCENES,
        training_seeds="0-1",
        out=tmp_path / "sweep",
        banks=banks,
        shard_size=4,
        num_cpus=1,
        progress_bar=False,
    )
    sweep(args, [])
    episodes = pd.read_csv(args.out / "episodes.csv")
    for training_seed, order in ((0, list(range(25))), (1, list(range(24, -1, -1)))):
        mine = episodes[episodes["training_seed"] == training_seed]
        assert len(mine) == 4
        for r in mine.itertuples():
            assert r.steps == _expected(int(r.scene_seed), order, config)


def test_register_agent_refuses_a_bad_entry_in_one_line() -> None:
    good = AGENTS["grid"]
    import dataclasses

    with pytest.raises(UserError, match="registered twice"):
        register_agent(dataclasses.replace(good, summary="another grid"))
    with pytest.raises(UserError, match="unknown levels"):
        register_agent(dataclasses.replace(good, name="grid-x", only_levels=("moon",)))
    with pytest.raises(UserError, match="unknown options"):
        register_agent(dataclasses.replace(good, name="grid-y", options=("learning_rate",)))
    with pytest.raises(UserError, match="one word"):
        register_agent(dataclasses.replace(good, name="two words"))
    with pytest.raises(UserError, match="tuple of TaskFact"):
        register_agent(dataclasses.replace(good, name="grid-z", reads=("grid",)))  # type: ignore[arg-type]
    assert register_agent(good) is good  # the same entry again is no error
    assert isinstance(good, AgentSpec)
