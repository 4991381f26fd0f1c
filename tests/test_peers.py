"""Peer agents from the ecosystem: sb3-contrib MaskablePPO and RecurrentPPO through the
suite's training command, and rl-baselines3-zoo training with baselines/zoo/ppo.yml."""

from __future__ import annotations

import shlex
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from analysis.compare import CompareArgs, compare
from baselines.ppo.evaluation import evaluate_on_bank
from baselines.ppo.policy import PPOCheckpointError, load_ppo, load_zoo
from baselines.ppo.train import train
from envs.config import SearchConfig
from envs.levels import get_level
from envs.policy import run_episode
from envs.view_bank import ViewBankSearchEnv
from tests.conftest import REPO_ROOT, held_by_another_thread, tiny_train_config


@pytest.fixture(scope="module")
def mask_run(small_bank, tmp_path_factory):
    return train(tiny_train_config(small_bank[1], tmp_path_factory.mktemp("runs"), "ppo-mask"))


@pytest.fixture(scope="module")
def lstm_run(small_bank, tmp_path_factory):
    return train(tiny_train_config(small_bank[1], tmp_path_factory.mktemp("runs"), "ppo-lstm"))


@pytest.mark.parametrize("algorithm", ["ppo-mask", "ppo-lstm"])
def test_variant_trains_saves_and_loads_without_unpickling(
    algorithm, request, small_bank, monkeypatch
):
    result = request.getfixturevalue("mask_run" if algorithm == "ppo-mask" else "lstm_run")
    assert result.run_dir.name.startswith(f"PandaActiveSearch-v1__{algorithm}__3__")
    assert result.summary["agent"] == algorithm and "sb3-contrib" in result.summary["algorithm"]
    import pickle

    import cloudpickle

    def refuse(*args, **kwargs):
        raise AssertionError("unpickled")

    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(cloudpickle, "loads", refuse)
    policy = load_ppo(result.model_path)
    assert policy.name == algorithm and type(policy.model).__name__ == type(result.model).__name__
    bank, _ = small_bank
    summary = evaluate_on_bank(policy, bank, [10002, 10003])
    assert len(summary.steps) == 2


def test_masked_ppo_never_revisits_a_pose(mask_run, small_bank):
    result = mask_run
    bank, _ = small_bank
    env = ViewBankSearchEnv(bank)
    policy = load_ppo(result.model_path)
    for seed in (10002, 10003):
        poses = run_episode(env, policy, seed, target=0).poses
        assert len(poses) == len(set(poses)), poses  # a barely trained policy, still no repeat


def test_recurrent_ppo_forgets_between_episodes(lstm_run, small_bank):
    result = lstm_run
    bank, _ = small_bank
    env = ViewBankSearchEnv(bank)
    policy = load_ppo(result.model_path)
    first = run_episode(env, policy, 10002, target=1).poses
    run_episode(env, policy, 10003, target=2)
    assert run_episode(env, policy, 10002, target=1).poses == first  # reset() clears the state
    obs = dict(policy.memory.observation())
    assert set(obs) == {"image", "pose", "target"} and obs["image"].shape == (3, 8, 8)


def test_sampled_actions_follow_the_episode_seed_alone(lstm_run, small_bank) -> None:
    """A sampling PPO policy (ppo-lstm as registered) draws from its own stream, seeded by
    the episode seed: the same seed gives the same poses whatever ran before, and torch's
    global stream is left as it was."""
    import torch

    bank, _ = small_bank
    env = ViewBankSearchEnv(bank)
    policy = load_ppo(lstm_run.model_path)
    policy.sample = True
    before = torch.get_rng_state()
    runs = {
        seed: run_episode(env, policy, 10002, target=1, policy_seed=seed).poses for seed in range(4)
    }
    assert torch.equal(torch.get_rng_state(), before)
    torch.manual_seed(123)  # another global state: no effect on the episode
    assert run_episode(env, policy, 10002, target=1, policy_seed=2).poses == runs[2]
    assert len({tuple(poses) for poses in runs.values()}) > 1  # the seed is used
    policy.sample = False
    greedy = [run_episode(env, policy, 10002, target=1, policy_seed=s).poses for s in (0, 1)]
    assert greedy[0] == greedy[1]


def test_sampled_actions_hold_the_global_stream_lock(lstm_run, small_bank) -> None:
    """A sampling PPO policy draws while it holds ``envs.threads.GLOBAL_RANDOM_STREAM``, so a
    ManiSkill reset in another worker thread (which reseeds the global stream) cannot come
    between its seeding and its draw; greedy, it draws nothing and takes no lock."""
    from envs.threads import GLOBAL_RANDOM_STREAM

    bank, _ = small_bank
    env = ViewBankSearchEnv(bank)
    policy = load_ppo(lstm_run.model_path)
    held: list[bool] = []
    predict = policy.model.predict

    def recording_predict(*args, **kwargs):
        held.append(held_by_another_thread(GLOBAL_RANDOM_STREAM))
        return predict(*args, **kwargs)

    policy.model.predict = recording_predict
    for sample in (True, False):
        policy.sample = sample
        held.clear()
        run_episode(env, policy, 10002, target=1, policy_seed=0)
        assert held and set(held) == {sample}


def _readme_command(module: str) -> list[str]:
    """The guide's shell command that runs ``python -m module`` (docs/task.md, the outside
    clients' quick start the README links), split into arguments."""
    text = (REPO_ROOT / "docs" / "task.md").read_text().replace("\\\n", " ")
    for line in text.splitlines():
        if line.startswith(f"python -m {module} "):
            return shlex.split(line)
    raise AssertionError(f"docs/task.md has no python -m {module} command")


@pytest.mark.parametrize(("algo", "variant"), [("ppo", "ppo"), ("ppo_lstm", "ppo-lstm")])
def test_rl_zoo_trains_on_the_bank_env_and_compare_evaluates_it(
    small_bank, tmp_path, algo: str, variant: str
):
    _, bank = small_bank
    logs = tmp_path / "logs"
    command = [
        sys.executable,
        "-m",
        "rl_zoo3.train",
        "--algo",
        algo,
        "--env",
        "PandaActiveSearchBank-v1",
        "--gym-packages",
        "envs",
        "--conf-file",
        f"baselines/zoo/{algo}.yml",
        "--seed",
        "0",
        "-n",
        "512",
        "--eval-freq",
        "-1",
        "--log-folder",
        str(logs),
        "--env-kwargs",
        f"bank:{str(bank)!r}",  # rl-zoo evaluates each value as a Python literal
    ]
    done = subprocess.run(command, cwd=REPO_ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    model = logs / algo / "PandaActiveSearchBank-v1_1" / "PandaActiveSearchBank-v1.zip"
    assert model.is_file()
    if algo == "ppo":  # the README's enjoy command as printed, on this model and bank
        enjoy = _readme_command("rl_zoo3.enjoy")
        enjoy[enjoy.index("--folder") + 1] = str(logs)
        enjoy[enjoy.index("--env-kwargs") + 1] = f"bank:{str(bank)!r}"
        shown = subprocess.run(
            [sys.executable, *enjoy[1:]], cwd=REPO_ROOT, capture_output=True, text=True, timeout=300
        )
        assert shown.returncode == 0 and "Traceback" not in shown.stderr, shown.stderr[-2000:]
        assert "Mean episode length" in shown.stdout
    policy = load_zoo(model, small_bank[0].config)
    assert policy.name == "zoo" and policy.variant.name == variant
    with pytest.raises(PPOCheckpointError, match="does not fit this task"):
        load_zoo(model, get_level("large").config)  # a 5 x 5 model on the 7 x 7 level
    summary, table = compare(
        CompareArgs(
            out=tmp_path / "cmp",
            scene_seeds="10002-10003",
            agents=["zoo", "grid"],
            backend="bank",
            bank=bank,
            zoo_model=model,
            figures=False,
        ),
        [],
    )
    assert summary["agent"].tolist() == ["zoo", "grid"] and "| zoo | 2 |" in table
    steps = summary.set_index("agent").loc["zoo", "mean_steps"]
    assert 1 <= steps <= 50 and np.isfinite(steps)


def test_zoo_agent_needs_its_model(small_bank, tmp_path):
    bank, path = small_bank
    with pytest.raises(FileNotFoundError, match="rl-zoo model"):
        load_zoo(tmp_path / "none.zip", bank.config)
    with pytest.raises(ValueError, match="--zoo-model"):
        compare(
            CompareArgs(
                out=tmp_path / "c",
                scene_seeds="10002",
                agents=["zoo"],
                backend="bank",
                bank=path,
                figures=False,
            ),
            [],
        )


def test_task_view_lstm_policy_defaults_are_the_shipped_network() -> None:
    """rl-zoo builds ``TaskViewLstmPolicy`` from its defaults alone: the same network, weight
    for weight in shape, as the training command's shipped ppo-lstm checkpoint."""
    from baselines.ppo.variants import TaskView, TaskViewLstmPolicy

    shipped = load_ppo(REPO_ROOT / "baselines/checkpoints/ppo_lstm_default.zip").model.policy
    config = SearchConfig()
    space = TaskView(config).space
    built = TaskViewLstmPolicy(space, gym.spaces.Discrete(config.num_poses), lambda _: 3e-4)
    shapes = {k: tuple(v.shape) for k, v in built.state_dict().items()}
    assert shapes == {k: tuple(v.shape) for k, v in shipped.state_dict().items()}
    assert built.lstm_actor.hidden_size == 128


def test_offset_classes_follow_the_grid() -> None:
    """From a low pose its 3 x 3 neighbours get offset logits 0-8 (row-major, 4: itself),
    from a high pose the 5 x 5 cells around the cell under it 9-33, all else "elsewhere"."""
    from baselines.ppo.variants import offset_classes, square_layout

    assert [square_layout(n) for n in (25, 49, 34)] == [(5, 0), (7, 0), (5, 3)]
    paper = offset_classes(5, 0)
    assert paper.shape == (26, 25) and set(paper[25]) == {9}  # no view yet: elsewhere
    centre = paper[12].reshape(5, 5)
    assert (centre[1:4, 1:4] == np.arange(9).reshape(3, 3)).all()
    assert (centre[0] == 9).all() and (centre[:, 4] == 9).all()
    assert (paper[0].reshape(5, 5)[:2, :2] == [[4, 5], [7, 8]]).all()  # corner: clipped
    zoom = offset_classes(5, 3)
    assert zoom.shape == (35, 34) and (zoom[:, 25:] == 34).all()  # high targets: elsewhere
    assert (zoom[25 + 4, :25].reshape(5, 5) == np.arange(9, 34).reshape(5, 5)).all()


def test_the_relative_head_points_each_view_at_its_own_offset() -> None:
    """With the absolute logits zeroed and only the "one row up" offset scored, each row of
    a batch goes one cell up from its own view's pose (row 2 of the view has none: the
    head spreads it evenly)."""
    import torch

    from baselines.ppo.variants import TaskView, TaskViewLstmPolicy

    config = SearchConfig()
    policy = TaskViewLstmPolicy(
        TaskView(config).space, gym.spaces.Discrete(config.num_poses), lambda _: 3e-4
    )
    with torch.no_grad():
        for layer in (policy.action_net, policy.offset_net):
            layer.weight.zero_()
            layer.bias.zero_()
        policy.offset_net.bias[1] = 20.0  # offset (-1, 0): one row up
    poses = [12, 8, 2]
    obs = {
        "image": torch.zeros(3, 3, 8, 8),
        "pose": torch.nn.functional.one_hot(torch.tensor(poses), 26).float(),
        "target": torch.eye(3)[:1].repeat(3, 1),
    }
    lstm = policy.lstm_actor
    zeros = torch.zeros(lstm.num_layers, 3, lstm.hidden_size)
    distribution, _ = policy.get_distribution(obs, (zeros, zeros), torch.ones(3))
    probs = distribution.distribution.probs
    assert probs[0].argmax() == 7 and probs[1].argmax() == 3 and probs[0, 7] > 0.99
    assert torch.allclose(probs[2], torch.full((25,), 1 / 25))  # the top row: no cell above


@pytest.mark.parametrize("cell_px", [3, 7])
def test_a_view_size_that_cannot_tile_the_image_is_refused(cell_px: int) -> None:
    from baselines.ppo.memory import MemoryCanvas
    from baselines.ppo.variants import TaskView

    for builder in (MemoryCanvas, TaskView):
        with pytest.raises(ValueError, match=f"cell_px must be >= 4 and divide .* got {cell_px}"):
            builder(SearchConfig(), cell_px)
