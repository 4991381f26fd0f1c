"""The task as stock gymnasium, Stable-Baselines3 and ManiSkill clients use it (issue 13).

Every test runs the real task with real rendering (or a freshly rendered view bank).
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
from envs.config import SearchConfig
from envs.splits import SPLITS, UNSEEDED_RESET_SPLIT
from envs.view_bank import ViewBankSearchEnv


def _scene_after_reset(env: gym.Env, **kwargs) -> int:
    _, info = env.reset(**kwargs)
    return int(info["scene_seed"])


def test_unseeded_reset_draws_new_training_scenes_deterministically(live_env: gym.Env) -> None:
    runs = []
    for _ in range(2):
        first = _scene_after_reset(live_env, seed=20_001)
        runs.append([first] + [_scene_after_reset(live_env) for _ in range(6)])
    assert runs[0] == runs[1], "the same seed must give the same later scenes"
    drawn = runs[0][1:]
    assert runs[0][0] == 20_001
    assert len(set(drawn)) >= 5, f"unseeded resets replayed scenes: {drawn}"
    assert all(s in SPLITS[UNSEEDED_RESET_SPLIT] for s in drawn)
    other = _scene_after_reset(live_env, seed=7)
    assert [other] + [_scene_after_reset(live_env) for _ in range(6)] != runs[0]
    # the drawn scene is really shown: cubes are where that scene seed puts them
    live_env.reset(seed=3)
    _, info = live_env.reset()
    from envs.scene import sample_scene

    spec = sample_scene(info["scene_seed"], SearchConfig())
    np.testing.assert_allclose(info["cube_xyz"], spec.cube_xyz, atol=1e-6)


def test_options_scene_seed_picks_the_scene_whatever_the_seed(live_env: gym.Env) -> None:
    assert _scene_after_reset(live_env, seed=5, options={"scene_seed": 10_003}) == 10_003


def test_sb3_ppo_through_make_vec_env_sees_many_scenes() -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    class SceneLog(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.scenes: list[int] = []

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
                if done:
                    self.scenes.append(int(info["scene_seed"]))
            return True

    venv = make_vec_env("PandaActiveSearch-v1", n_envs=1, seed=0)
    log = SceneLog()
    model = PPO("MultiInputPolicy", venv, n_steps=256, batch_size=64, n_epochs=1, seed=0)
    model.learn(256, callback=log)
    venv.close()
    assert len(log.scenes) >= 4
    assert len(set(log.scenes)) >= 0.8 * len(log.scenes), log.scenes


@pytest.fixture(scope="module")
def bank_env(small_bank) -> ViewBankSearchEnv:
    return ViewBankSearchEnv(small_bank[0])


def test_bank_env_passes_gymnasium_and_sb3_checkers_on_its_own(bank_env) -> None:
    gym_check_env(bank_env, skip_render_check=True)
    sb3_check_env(bank_env, warn=True)
    for seed in (0, 123):
        _, info = bank_env.reset(seed=seed)
        assert info["scene_seed"] in bank_env.bank.seeds
    a = [_scene_after_reset(bank_env, seed=0)] + [_scene_after_reset(bank_env) for _ in range(5)]
    b = [_scene_after_reset(bank_env, seed=0)] + [_scene_after_reset(bank_env) for _ in range(5)]
    assert a == b and len(set(a)) > 1
    # a seed that names a bank scene shows it; options name one whatever the seed
    assert _scene_after_reset(bank_env, seed=10_002) == 10_002
    assert _scene_after_reset(bank_env, seed=9, options={"scene_seed": 10_001}) == 10_001
    with pytest.raises(KeyError, match="not in this view bank"):
        bank_env.reset(options={"scene_seed": 123})


def test_sb3_dqn_with_seed_zero_trains_on_the_bank_env(small_bank) -> None:
    from stable_baselines3 import DQN
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(envs.BANK_ENV_ID, n_envs=1, seed=0, env_kwargs=dict(bank=small_bank[1]))
    model = DQN(
        "MultiInputPolicy",
        venv,
        seed=0,
        buffer_size=200,
        learning_starts=50,
        train_freq=10,
        batch_size=16,
    )
    model.learn(120)
    assert model.num_timesteps == 120


def test_batched_form_keeps_maniskills_time_limit() -> None:
    from mani_skill.utils.registration import TimeLimitWrapper

    config = SearchConfig(max_steps=3)
    env = gym.make("PandaActiveSearch-v1", batched=True, search_config=config)
    layers, layer = [], env
    while isinstance(layer, gym.Wrapper):
        layers.append(type(layer))
        layer = layer.env
    assert any(issubclass(t, TimeLimitWrapper) for t in layers)
    assert gym.wrappers.PassiveEnvChecker not in layers
    env.reset(seed=10_000)
    goal = int(env.unwrapped.goal_index[0])
    wrong = next(a for a in range(25) if a != goal)
    for _ in range(3):
        _, _, terminated, truncated, _ = env.step(torch.tensor([wrong]))
    assert isinstance(truncated, torch.Tensor) and truncated.shape == (1,)
    assert truncated.tolist() == [True] and terminated.tolist() == [False]
    env.close()


def test_state_dict_restores_the_task_state(live_env: gym.Env) -> None:
    base = live_env.unwrapped
    live_env.reset(seed=10_004)
    at_three = live_env.step(3)[0]
    state = base.get_state_dict()
    assert "task" in state
    live_env.reset(seed=10_007)  # another scene, target and goal
    live_env.step(7)
    live_env.step(8)
    base.set_state_dict(state)
    obs = base.get_obs()
    assert int(obs["pose_index"][0]) == 3
    np.testing.assert_allclose(obs["pose"][0].cpu().numpy(), base.grid_poses[3])
    np.testing.assert_array_equal(obs["image"][0].cpu().numpy(), at_three["image"])
    assert base.visited[0].nonzero().flatten().tolist() == [3]
    info = base.get_info()
    assert int(info["goal_index"][0]) == int(state["task"]["goal_index"][0])
    assert int(info["steps"][0]) == 1
    assert int(base.episode_seeds[0]) == 10_004


def test_numpy_form_renders_numpy_frames(live_env: gym.Env) -> None:
    from gymnasium.utils.passive_env_checker import env_render_passive_checker

    live_env.reset(seed=10_000)
    frame = live_env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[-1] == 3 and frame.any()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env_render_passive_checker(live_env)
    assert live_env.metadata["render_fps"] > 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(obs_mode="pointcloud"), "obs_mode"),
        (dict(obs_mode="state"), "obs_mode"),
        (dict(obs_mode="state_dict"), "obs_mode"),
        (dict(robot_uids="panda"), "robot_uids"),
    ],
)
def test_unsupported_obs_modes_and_robots_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message) as caught:
        gym.make("PandaActiveSearch-v1", **kwargs)
    assert "rgb" in str(caught.value) or "panda_wristcam" in str(caught.value)


def test_action_masks_are_the_unvisited_poses(live_env: gym.Env, bank_env) -> None:
    for env in (live_env, bank_env):
        env.reset(seed=10_000)
        assert env.action_masks().dtype == bool and env.action_masks().all()
        goal = int(env.reset(seed=10_000)[1]["goal_index"])
        visited = [a for a in (0, 5, 24) if a != goal]
        for a in visited:
            env.step(a)
        mask = env.action_masks()
        assert mask.shape == (25,)
        assert sorted(np.flatnonzero(~mask).tolist()) == sorted(visited)
    raw = live_env.unwrapped.action_masks()
    assert isinstance(raw, torch.Tensor) and raw.shape == (1, 25)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("spacing_m", 0.0),
        ("cube_half_size_m", 0.0),
        ("cube_half_size_m", -0.01),
        ("height_m", 0.0),
        ("table_rgb", (1.5, 0.5, 0.5)),
        ("table_rgb", (0.5, 0.5)),
        ("cell_jitter_m", -0.01),
        ("cell_jitter_m", 0.06),
        ("grid_rows", 5.5),
        ("grid_cols", True),
        ("max_steps", 0),
        ("workspace_center_xy", (float("nan"), 0.0)),
        ("fov_rad", float("inf")),
    ],
)
def test_degenerate_task_configurations_are_refused(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        SearchConfig(**{field: value})


def test_default_and_registered_forms_still_build() -> None:
    assert envs.MANISKILL_SPEC.max_episode_steps == SearchConfig().max_steps
    SearchConfig(grid_rows=7, grid_cols=7, spacing_m=0.07)  # a valid non-default grid


def _layers(env: gym.Env) -> list[type]:
    layers, layer = [], env
    while isinstance(layer, gym.Wrapper):
        layers.append(type(layer))
        layer = layer.env
    return layers


def _wrong_pose(env: gym.Env) -> int:
    """A pose that is not the goal of the current episode (the episode never ends there)."""
    return (int(env.unwrapped.goal_index[0]) + 1) % 25


@pytest.mark.parametrize("level", list(envs.LEVELS))
def test_max_episode_steps_goes_to_maniskills_time_limit_on_every_level(level: str) -> None:
    from mani_skill.utils.registration import TimeLimitWrapper

    env = gym.make(envs.LEVELS[level].env_id, batched=True, max_episode_steps=2)
    layers = _layers(env)
    assert any(issubclass(t, TimeLimitWrapper) for t in layers)
    assert gym.wrappers.TimeLimit not in layers  # gymnasium's own would return a Python bool
    assert env.spec is not None and env.spec.max_episode_steps == 2
    env.reset(seed=10_000)
    wrong = torch.tensor([_wrong_pose(env)])
    flags = [env.step(wrong)[3] for _ in range(2)]
    for truncated in flags:
        assert isinstance(truncated, torch.Tensor) and truncated.shape == (1,)
    assert [t.tolist() for t in flags] == [[False], [True]]
    env.close()


def test_max_episode_steps_above_the_configured_limit_is_kept() -> None:
    limit = SearchConfig().max_steps + 3
    assert gym.make("PandaActiveSearch-v1").spec.max_episode_steps == SearchConfig().max_steps
    env = gym.make("PandaActiveSearch-v1", max_episode_steps=limit)
    assert env.spec.max_episode_steps == limit
    env.reset(seed=10_001)
    wrong = _wrong_pose(env)
    truncated = [env.step(wrong)[3] for _ in range(limit)]
    assert truncated == [False] * (limit - 1) + [True]  # not cut at max_steps (50)
    env.close()


def test_a_step_after_the_episode_ended_is_refused(live_env: gym.Env, bank_env) -> None:
    for env in (live_env, bank_env):
        _, info = env.reset(seed=10_000)
        goal = int(info["goal_index"])
        assert env.step(goal)[2]  # terminated
        with pytest.raises(gym.error.ResetNeeded, match=r"ended at step 1.*reset\(\)"):
            env.step((goal + 1) % 25)
        env.reset(seed=10_000)
        assert env.step((goal + 1) % 25)[4]["steps"] == 1  # a reset starts counting again
    bank_env.reset(seed=10_001)
    wrong = (int(bank_env.goal_index) + 1) % 25
    assert [bank_env.step(wrong)[3] for _ in range(50)][-1]  # truncated
    with pytest.raises(gym.error.ResetNeeded, match="ended at step 50"):
        bank_env.step(wrong)


@pytest.mark.parametrize("value", [3.5, 2**70, 2**32, -1, True, "7", np.float64(3.0)])
def test_reset_refuses_what_is_not_a_scene_seed(live_env: gym.Env, bank_env, value) -> None:
    allowed = r"integer in 0\.\.4294967295"
    with pytest.raises(ValueError, match=allowed):
        live_env.reset(options={"scene_seed": value})
    with pytest.raises(ValueError, match=allowed):
        bank_env.reset(options={"scene_seed": value})
    if not isinstance(value, float | str):
        with pytest.raises(ValueError, match=allowed):
            live_env.reset(seed=value)


@pytest.mark.parametrize("kwargs", [dict(num_envs=0), dict(num_envs=-1, batched=True)])
def test_num_envs_below_one_is_refused(kwargs: dict) -> None:
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        gym.make("PandaActiveSearch-v1", **kwargs)


def _readme() -> str:
    """The user's guide to outside clients (docs/task.md, linked from the README)."""
    from tests.conftest import REPO_ROOT

    return (REPO_ROOT / "docs" / "task.md").read_text()


def test_async_make_vec_runs_with_the_start_method_the_readme_names() -> None:
    # the default start method, fork, hangs (as on stock ManiSkill tasks): never run here
    assert 'vector_kwargs={"context": "forkserver"}' in _readme()
    venv = gym.make_vec(
        "PandaActiveSearch-v1",
        num_envs=2,
        vectorization_mode="async",
        vector_kwargs={"context": "forkserver"},
    )
    try:
        _, info = venv.reset(seed=[10_000, 10_001])
        assert info["scene_seed"].tolist() == [10_000, 10_001]
        obs, reward, *_ = venv.step(np.array([3, 4]))
        assert obs["pose_index"].tolist() == [3, 4] and reward.tolist() == [-1.0, -1.0]
    finally:
        venv.close()


def test_vecnormalize_works_with_the_keys_the_readme_names(small_bank) -> None:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    assert 'norm_obs_keys=["pose"]' in _readme()
    venv = make_vec_env(envs.BANK_ENV_ID, n_envs=2, seed=0, env_kwargs=dict(bank=small_bank[1]))
    with pytest.raises(ValueError, match="Box"):  # its default keys: the Discrete entries too
        VecNormalize(venv)
    normed = VecNormalize(venv, norm_obs_keys=["pose"])
    normed.reset()
    obs, *_ = normed.step(np.array([3, 4]))
    assert obs["pose"].shape == (2, 7) and obs["pose_index"].tolist() == [3, 4]
    normed.close()
