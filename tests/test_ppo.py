"""The PPO baseline: memory observation, end-to-end training, save/load, shipped checkpoint."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from baselines.ppo.config import TrainConfig
from baselines.ppo.memory import MemoryCanvas, SearchMemory, downsample
from baselines.ppo.policy import DEFAULT_CHECKPOINT, PPOCheckpointError, PPOPolicy, load_ppo
from baselines.ppo.train import RandomSceneTarget, train
from envs.config import SearchConfig
from envs.policy import run_episode
from envs.splits import split_of
from envs.view_bank import ViewBankSearchEnv
from tests.conftest import tiny_train_config

torch.set_num_threads(1)


def _assert_same_obs(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].dtype == b[key].dtype, key
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_downsample_is_a_rounded_block_mean() -> None:
    image = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    small = downsample(image, 8)
    expected = image.reshape(8, 8, 8, 8, 3).astype(float).mean(axis=(1, 3))
    assert small.shape == (8, 8, 3) and small.dtype == np.uint8
    assert np.abs(small - expected).max() <= 0.5 + 1e-9
    with pytest.raises(ValueError, match="multiple"):
        downsample(image, 7)


def test_memory_observation_is_the_same_on_live_task_and_view_bank(small_bank, live_env) -> None:
    bank, _ = small_bank
    live = SearchMemory(live_env)
    replay = SearchMemory(ViewBankSearchEnv(bank))
    assert live.observation_space == replay.observation_space
    seed = int(bank.seeds[2])
    live_obs, live_info = live.reset(seed=seed)
    bank_obs, _ = replay.reset(seed=seed)
    _assert_same_obs(live_obs, bank_obs)
    assert live_obs["canvas"].sum() == 0 and live_obs["visited"].sum() == 0
    assert live.observation_space.contains(live_obs)
    # revisits and the goal included: memory must follow the history, not just the last view
    history = [3, 11, 3, 24, 0, int(live_info["goal_index"])]
    for action in history:
        live_obs, _, live_done, _, _ = live.step(action)
        bank_obs, _, bank_done, _, _ = replay.step(action)
        _assert_same_obs(live_obs, bank_obs)
        assert live_done == bank_done
    assert set(np.flatnonzero(live_obs["visited"])) == set(history)
    assert live_done  # reached the goal pose in both


def test_memory_pastes_each_view_at_its_grid_cell(small_bank) -> None:
    bank, _ = small_bank
    memory = MemoryCanvas(bank.config, cell_px=8)
    env = ViewBankSearchEnv(bank)
    obs, _ = env.reset(seed=int(bank.seeds[0]))
    memory.reset(int(obs["target"]))
    obs, *_ = env.step(7)  # row 1, column 2 of the 5 x 5 grid
    memory.update(obs)
    canvas = memory.observation()["canvas"]
    np.testing.assert_array_equal(
        canvas[:, 8:16, 16:24], downsample(bank.images[0, 7], 8).transpose(2, 0, 1)
    )
    assert canvas[:, :8].sum() == 0 and canvas[:, 16:].sum() == 0


@pytest.fixture(scope="module")
def tiny_run(small_bank, tmp_path_factory):
    """A few hundred PPO steps, end to end (train on two dev-bank scenes, evaluate on two others)."""
    _, path = small_bank
    config = tiny_train_config(path, tmp_path_factory.mktemp("runs"))
    return train(config)


def test_short_training_run_writes_a_complete_run_folder(tiny_run) -> None:
    run = tiny_run.run_dir
    assert run.name.startswith("PandaActiveSearch-v1__ppo__3__")
    for name in ("config.json", "command.txt", "eval.csv", "train_log.csv", "learning_curve.png"):
        assert (run / name).is_file(), name
    assert (run / "model.zip").is_file() and (run / "model.json").is_file()
    assert any((run / "tb").rglob("events.out.tfevents*"))
    eval_lines = (run / "eval.csv").read_text().splitlines()
    assert eval_lines[0].startswith("timesteps,") and len(eval_lines) >= 3  # start, middle, end
    summary = tiny_run.summary
    assert summary["timesteps"] >= 256 and summary["env_steps_per_s"] > 0
    assert summary["dev_eval"]["scenes"] == [10_002, 10_003]
    # called from Python: the command is the explicit one, never the test runner's arguments
    command = (run / "command.txt").read_text()
    assert command.splitlines()[0].split()[1:6] == [
        "-m",
        "baselines.ppo",
        "train",
        "--algorithm",
        "ppo",
    ]
    assert " --seed 3 " in command
    assert "test_ppo.py" not in command and "-m pytest" not in command
    assert shlex.split(command.splitlines()[0])[-1] == "--no-progress-bar"  # every option
    assert summary["command"] == command.splitlines()[0]
    config = json.loads((run / "config.json").read_text())
    assert config["task"] == "PandaActiveSearch-v1" and config["train"]["total_timesteps"] == 256


def test_saved_model_loads_and_acts_the_same(tiny_run, small_bank) -> None:
    bank, _ = small_bank
    original = PPOPolicy(tiny_run.model, bank.config, cell_px=8)
    loaded = load_ppo(tiny_run.model_path)
    assert loaded.name == "ppo"
    for key, value in original.model.policy.state_dict().items():
        torch.testing.assert_close(loaded.model.policy.state_dict()[key], value)
    env = ViewBankSearchEnv(bank)
    for seed in bank.seeds:
        a = run_episode(env, original, int(seed))
        b = run_episode(env, loaded, int(seed))
        assert a.poses == b.poses


def test_training_refuses_train_or_validation_scenes_for_evaluation(small_bank, tmp_path) -> None:
    _, path = small_bank
    for scenes, split in (("5,10002", "train"), ("10002,20001", "validation")):
        config = TrainConfig(
            eval_scenes=scenes, train_bank=path, dev_bank=path, output_dir=tmp_path
        )
        with pytest.raises(ValueError, match=split):
            train(config)
    assert not list(tmp_path.iterdir())  # refused before writing anything


def test_checkpoint_for_another_configuration_is_refused(tiny_run) -> None:
    import dataclasses

    other = dataclasses.replace(SearchConfig(), fov_rad=1.4)
    with pytest.raises(PPOCheckpointError, match="fov_rad"):
        load_ppo(tiny_run.model_path, expect=other)


def test_missing_or_damaged_checkpoint_is_refused(tiny_run, tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="no PPO checkpoint"):
        load_ppo(tmp_path / "nothing.zip")
    damaged = tmp_path / "damaged.zip"
    data = bytearray(tiny_run.model_path.read_bytes())
    data[len(data) // 3 : len(data) // 3 + 256] = b"\x00" * 256
    damaged.write_bytes(bytes(data))
    damaged.with_suffix(".json").write_text(tiny_run.model_path.with_suffix(".json").read_text())
    with pytest.raises(PPOCheckpointError, match="damaged"):
        load_ppo(damaged)


def test_shipped_checkpoint_loads_and_acts_with_valid_poses(small_bank, live_env) -> None:
    bank, _ = small_bank
    # fails when the task configuration changed since the checkpoint was trained
    policy = load_ppo(DEFAULT_CHECKPOINT, expect=bank.config)
    env = ViewBankSearchEnv(bank)
    for seed in bank.seeds:
        result = run_episode(env, policy, int(seed))
        assert all(isinstance(p, int) and 0 <= p < bank.config.num_poses for p in result.poses)
        assert 1 <= result.steps <= bank.config.max_steps
    # and on the live task, through the same Policy interface
    result = run_episode(live_env, policy, int(bank.seeds[0]))
    assert all(0 <= p < bank.config.num_poses for p in result.poses)


def test_policy_is_a_policy_and_refuses_a_mismatched_episode(small_bank) -> None:
    from envs.policy import Policy

    policy = load_ppo(DEFAULT_CHECKPOINT)
    assert isinstance(policy, Policy)
    bank, _ = small_bank
    env = ViewBankSearchEnv(bank)
    obs, _ = env.reset(seed=int(bank.seeds[0]), options={"target": 0})
    policy.reset(1, obs["preferred"], seed=0)
    with pytest.raises(ValueError, match="reset"):
        policy.act(obs)


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped")
def test_training_env_is_a_valid_gym_env(small_bank) -> None:
    from gymnasium.utils.env_checker import check_env

    # the checker resets with arbitrary seeds: RandomSceneTarget makes them generator seeds
    env = SearchMemory(RandomSceneTarget(ViewBankSearchEnv(small_bank[0]), [0, 1, 2, 3]))
    check_env(env, skip_render_check=True)
    assert isinstance(env.observation_space, gym.spaces.Dict)


# --------------------------------------------------------------------------- command line

REPO_ROOT = Path(__file__).resolve().parents[1]
CLI_TRAIN_SEEDS = [0, 1, 2]
CLI_DEV_SEEDS = [10_000, 10_001]


def _cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """``python -m baselines.ppo ARGS`` in a fresh process, from the repository root."""
    return subprocess.run(
        [sys.executable, "-m", "baselines.ppo", *args],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def cli_bank(tmp_path_factory, config) -> Path:
    """One tiny bank holding three train scenes and two dev scenes (real rendering)."""
    from envs.view_bank import render_bank

    assert {split_of(s) for s in CLI_TRAIN_SEEDS} == {"train"}
    assert {split_of(s) for s in CLI_DEV_SEEDS} == {"dev"}
    path = tmp_path_factory.mktemp("cli_bank") / "tiny.npz"
    render_bank(CLI_TRAIN_SEEDS + CLI_DEV_SEEDS, config, path, chunk_size=5, progress=False)
    return path


@pytest.fixture(scope="module")
def cli_run(cli_bank, tmp_path_factory) -> tuple[Path, list[str]]:
    """``python -m baselines.ppo train`` on a tiny budget; returns its run folder and argv."""
    out = tmp_path_factory.mktemp("cli_runs")
    args = (
        "train --seed 2 --total-timesteps 256 --n-envs 2 --n-steps 64 --batch-size 64 "
        "--eval-freq 256 --eval-scenes 10000-10001 --train-scenes 0-2 --no-progress-bar"
    ).split()
    args += ["--train-bank", str(cli_bank), "--dev-bank", str(cli_bank), "--output-dir", str(out)]
    done = _cli(*args)
    assert done.returncode == 0, done.stderr
    (run_dir,) = out.iterdir()
    assert f"run folder {run_dir}" in done.stdout
    return run_dir, args


@pytest.mark.slow
def test_cli_train_writes_config_command_and_model(cli_run) -> None:
    run_dir, args = cli_run
    assert run_dir.name.startswith("PandaActiveSearch-v1__ppo__2__")
    for name in ("eval.csv", "train_log.csv", "learning_curve.png", "model.zip"):
        assert (run_dir / name).is_file(), name
    lines = (run_dir / "command.txt").read_text().splitlines()
    real = shlex.join([Path(sys.executable).name, "-m", "baselines.ppo", *args])
    assert lines[0] == real and lines[0].startswith("python")
    assert lines[1] == "# the same run with every option explicit:"
    assert "--n-epochs 4" in lines[2] and "--no-progress-bar" in lines[2]
    config = json.loads((run_dir / "config.json").read_text())
    assert config["task"] == "PandaActiveSearch-v1"
    assert config["train"]["total_timesteps"] == 256 and config["train"]["train_scenes"] == "0-2"
    assert config["train"]["train_bank"] == args[args.index("--train-bank") + 1]
    summary = json.loads((run_dir / "model.json").read_text())
    assert summary["command"] == real and summary["timesteps"] >= 256
    assert summary["dev_eval"]["scenes"] == CLI_DEV_SEEDS
    assert set(summary["dev_eval"]) == {"scenes", "ppo", "random", "grid", "heuristic"}


@pytest.mark.slow
def test_cli_eval_scores_the_trained_model(cli_run, cli_bank) -> None:
    run_dir, _ = cli_run
    done = _cli(
        "eval",
        "--checkpoint",
        str(run_dir / "model.zip"),
        "--bank",
        str(cli_bank),
        "--scenes",
        "10000-10001",
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert [line.split(":")[0] for line in lines] == ["ppo", "random"]
    assert all(line.endswith("over 2 scenes") for line in lines)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--n-envs", "0"], "--n-envs 0"),
        (["train", "--eval-scenes", "5"], "'train' split"),
        (["eval", "--scenes", "20000"], "'validation' split"),
    ],
)
def test_cli_user_error_is_one_line_and_exit_2(args, message, tmp_path) -> None:
    extra = ["--output-dir", str(tmp_path)] if args[0] == "train" else []
    done = _cli(*args, *extra, timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], done.stderr
    assert done.stdout == "" and not list(tmp_path.iterdir())  # nothing written


def test_an_unparsable_flag_gets_tyros_report_and_writes_nothing(tmp_path) -> None:
    done = _cli("train", "--total-timesteps", "many", "--output-dir", str(tmp_path), timeout=60)
    assert done.returncode == 2 and "--total-timesteps" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr and done.stdout == "" and not list(tmp_path.iterdir())


def test_cli_debug_shows_the_traceback() -> None:
    done = _cli("train", "--eval-scenes", "5", "--debug", timeout=60)
    assert done.returncode != 0
    assert "Traceback" in done.stderr and "'train' split" in done.stderr


def test_shipped_checkpoints_load_without_unpickling(monkeypatch) -> None:
    """SB3 pickles classes and schedules into its zip; load_ppo rebuilds them instead."""
    import pickle

    import cloudpickle

    def refuse(*args, **kwargs):
        raise AssertionError("load_ppo unpickled an object from the zip")

    monkeypatch.setattr(cloudpickle, "loads", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    from baselines.ppo.policy import DEFAULT_CHECKPOINT, load_ppo

    policy = load_ppo(DEFAULT_CHECKPOINT)
    assert type(policy.model.policy).__name__ == "GridActorCriticPolicy"


def test_checkpoint_with_an_unknown_pickled_object_is_refused(tmp_path) -> None:
    import json
    import shutil
    import zipfile

    from baselines.ppo.policy import DEFAULT_CHECKPOINT, PPOCheckpointError, load_ppo

    path = tmp_path / "odd.zip"
    with zipfile.ZipFile(DEFAULT_CHECKPOINT) as src, zipfile.ZipFile(path, "w") as dst:
        for item in src.infolist():
            payload = src.read(item.filename)
            if item.filename == "data":
                data = json.loads(payload)
                data["surprise"] = {":type:": "x", ":serialized:": "gAR9lC4="}
                payload = json.dumps(data).encode()
            dst.writestr(item, payload)
    shutil.copy(DEFAULT_CHECKPOINT.with_suffix(".json"), path.with_suffix(".json"))
    with pytest.raises(PPOCheckpointError, match="surprise"):
        load_ppo(path)
