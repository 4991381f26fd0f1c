"""The copies of the registry's facts kept outside Python, checked against their source.

The Makefile's level and agent lists, rl-zoo's hyperparameter files and the training
recipes each repeat something the registries own (``envs.levels.LEVELS``,
``analysis.agents.AGENTS``, ``baselines.ppo.config.TrainConfig``). A disagreement fails here.
"""

from __future__ import annotations

import re

import pytest
import yaml

from analysis.agents import AGENTS, agents_for
from analysis.recipes import load_recipes
from baselines.ppo.config import TrainConfig
from envs.errors import UserError
from envs.levels import LEVELS, bank_path
from tests.conftest import REPO_ROOT

MAKEFILE = (REPO_ROOT / "Makefile").read_text()


def _make_list(name: str) -> list[str]:
    """A ``NAME := a b \\`` list of the Makefile, continuation lines joined."""
    match = re.search(rf"^{name} := ((?:.*\\\n)*.*)$", MAKEFILE, re.M)
    assert match, f"the Makefile has no {name}"
    return match.group(1).replace("\\\n", " ").split()


def test_the_makefile_levels_are_the_registry_s() -> None:
    assert _make_list("LEVELS") == [name for name in LEVELS if name != "paper"]


def test_make_heldout_runs_every_agent_that_has_a_held_out_record() -> None:
    """Every agent that runs by default on some level (``agents_for``) is in
    ``HELDOUT_AGENTS``, in the registry's order, and nothing else."""
    everywhere = {name for level in LEVELS for name in agents_for(level)}
    assert _make_list("HELDOUT_AGENTS") == [name for name in AGENTS if name in everywhere]


def test_make_heldout_runs_the_stochastic_agents_over_more_policy_seeds() -> None:
    """The registry's ``stochastic`` agents are reported over several policy seeds."""
    stochastic = [name for name, spec in AGENTS.items() if spec.stochastic]
    assert _make_list("STOCHASTIC_AGENTS") == stochastic
    assert "--records docs/results/records" in MAKEFILE  # the shipped records are kept


def test_every_learned_agent_has_a_recipe_on_every_level_it_runs_on() -> None:
    recipes = load_recipes()
    for name, spec in AGENTS.items():
        if spec.checkpoint is None or spec.on_request:
            continue
        trained = {level for level in LEVELS if spec.runs_on(level)}
        if name in recipes:
            assert {level.name for level in recipes[name]} == trained, name
    assert set(recipes) <= set(AGENTS)


def test_the_makefile_trains_only_what_has_a_recipe() -> None:
    """Each ``analysis.sweep train`` line of the Makefile names agents with a recipe on
    every level it names (``$(LEVELS)`` and the default ``paper`` included)."""
    recipes = {agent: {lv.name for lv in by} for agent, by in load_recipes().items()}
    lines = re.findall(r"analysis\.sweep train((?:.*\\\n)*.*)", MAKEFILE)
    assert len(lines) >= 4
    for line in lines:
        line = line.replace("\\\n", " ").replace("$(LEVELS)", " ".join(_make_list("LEVELS")))
        agents = re.search(r"--agents ((?:[a-z][\w-]* ?)+)", line)
        levels = re.search(r"--levels ((?:[a-z][\w-]* ?)+)", line)
        named = levels.group(1).split() if levels else ["paper"]
        for agent in agents.group(1).split() if agents else []:
            assert set(named) <= recipes.get(agent, set()), (agent, named)


def test_recipes_name_splits_and_resolve_them_to_each_level_s_banks() -> None:
    recipes = load_recipes()
    for by_level in recipes.values():
        for level, recipe in by_level.items():
            assert not [a for a in recipe.command if a.endswith(".npz")], "a path, not a split"
            argv = recipe.argv(level)
            for flag, split in recipe.banks.items():
                assert argv[argv.index(flag) + 1] == str(bank_path(level.name, split))
    ppo = recipes["ppo"][LEVELS["zoom"]]
    assert ppo.banks == {"--train-bank": "train-large", "--dev-bank": "dev"}


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ('command = ["x"]\nruns_dir_flag = "--runs"\n', "exactly one of export_flag"),
        (
            'command = ["x"]\nruns_dir_flag = "--runs"\nexport_flag = "--e"\nbanks = { "--b" = "tset" }\n',
            "unknown splits",
        ),
        ('command = ["x"]\nruns_dir_flag = "runs"\nexport_flag = "--e"\n', "runs_dir_flag"),
        ('command = []\nruns_dir_flag = "--runs"\nexport_flag = "--e"\n', "command"),
        (
            'command = ["x"]\nruns_dir_flag = "--runs"\nexport_flag = "--e"\nminutes = 9\n',
            "minutes",
        ),
    ],
)
def test_a_bad_recipe_is_one_line_naming_its_place(tmp_path, entry: str, message: str) -> None:
    path = tmp_path / "recipes.toml"
    path.write_text("[aif.paper]\n" + entry)
    with pytest.raises(UserError, match=message) as caught:
        load_recipes(path)
    assert "[aif.paper]" in str(caught.value) and "\n" not in str(caught.value)
    path.write_text('[aif.moon]\ncommand = ["x"]\nruns_dir_flag = "--r"\nexport_flag = "--e"\n')
    with pytest.raises(UserError, match="names no level"):
        load_recipes(path)


ZOO_KEYS = {
    "n_envs": "n_envs",
    "n_steps": "n_steps",
    "batch_size": "batch_size",
    "n_epochs": "n_epochs",
    "learning_rate": "learning_rate",
    "gamma": "gamma",
    "gae_lambda": "gae_lambda",
    "clip_range": "clip_range",
    "ent_coef": "ent_coef",
    "vf_coef": "vf_coef",
    "max_grad_norm": "max_grad_norm",
    "n_timesteps": "total_timesteps",
}
"""rl-zoo's hyperparameter name -> ``TrainConfig``'s field."""


@pytest.mark.parametrize("file", ["ppo.yml", "ppo_lstm.yml"])
def test_the_zoo_hyperparameters_are_the_suite_s_own(file: str) -> None:
    """``baselines/zoo/*.yml`` trains what ``python -m baselines.ppo train`` trains."""
    zoo = yaml.safe_load((REPO_ROOT / "baselines/zoo" / file).read_text())
    defaults = TrainConfig()
    for env_id in ("PandaActiveSearchBank-v1", "PandaActiveSearch-v1"):
        entry = zoo[env_id]
        assert set(ZOO_KEYS) <= set(entry), (file, env_id, sorted(set(ZOO_KEYS) - set(entry)))
        for key, field in ZOO_KEYS.items():
            assert float(entry[key]) == float(getattr(defaults, field)), (file, key)
        scale = next(w for w in entry["env_wrapper"] if isinstance(w, dict))
        assert scale["baselines.ppo.train.ScaleReward"]["scale"] == defaults.reward_scale
    assert zoo["PandaActiveSearchBank-v1"]["env_kwargs"]["bank"] == str(defaults.train_bank)
    # and the bank the paper level's PPO recipe trains on
    recipe = load_recipes()["ppo"][LEVELS["paper"]]
    assert str(defaults.train_bank) == str(bank_path("paper", recipe.banks["--train-bank"]))
