"""The live ManiSkill task: API conformance, determinism, geometry and bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from baselines.search import GridSearch, colour_mask
from envs.config import COLOURS, SearchConfig
from envs.policy import run_episode
from envs.scene import grid_xy, sample_scene
from tests.conftest import REPO_ROOT, view_at


def test_packages_resolve_inside_this_repo() -> None:
    import aif
    import analysis
    import baselines
    import envs

    for module in (envs, aif, baselines, analysis):
        assert REPO_ROOT in __import__("pathlib").Path(module.__file__).resolve().parents


def test_gymnasium_env_checker_passes(live_env: gym.Env) -> None:
    check_env(live_env, skip_render_check=True)
    assert isinstance(live_env.action_space, gym.spaces.Discrete)
    assert live_env.action_space.n == 25


def test_reset_observation_means_no_view_yet(live_env: gym.Env) -> None:
    obs, info = live_env.reset(seed=10_001)
    assert obs["image"].dtype == np.uint8 and obs["image"].shape == (64, 64, 3)
    assert not obs["image"].any()
    assert obs["pose_index"] == 25
    assert not obs["pose"].any()
    assert obs["preferred"].any()
    assert info["steps"] == 0 and not info["success"]


def test_same_seed_same_scene_and_images(live_env: gym.Env) -> None:
    runs = []
    for _ in range(2):
        _, info = live_env.reset(seed=10_005)
        images = [live_env.step(a)[0]["image"] for a in (0, 12, 24)]
        runs.append((info["cube_xyz"], images))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    for a, b in zip(runs[0][1], runs[1][1], strict=True):
        np.testing.assert_array_equal(a, b)
    _, other = live_env.reset(seed=10_006)
    assert not np.allclose(other["cube_xyz"], runs[0][0])


def test_image_changes_with_pose(live_env: gym.Env) -> None:
    live_env.reset(seed=10_002)
    images = [view_at(live_env, a).astype(int) for a in range(25)]
    assert len({img.tobytes() for img in images}) > 10


def test_goal_view_shows_target_nearest_its_centre(live_env: gym.Env) -> None:
    for seed in (10_000, 10_003, 10_007):
        for target in range(len(COLOURS)):
            obs, info = live_env.reset(seed=seed, options={"target": target})
            goal = info["goal_index"]
            offsets = {}
            for a in range(25):
                image = view_at(live_env, a)
                mask = colour_mask(image, target)
                if mask.sum() >= 3:
                    rows, cols = np.nonzero(mask)
                    offsets[a] = np.hypot(rows.mean() - 31.5, cols.mean() - 31.5)
            assert min(offsets, key=offsets.get) == goal
            assert offsets[goal] < 8.0, "the goal view should show the cube near its centre"


def test_preferred_observation_is_centred_target(live_env: gym.Env) -> None:
    for target in range(len(COLOURS)):
        obs, _ = live_env.reset(seed=10_000, options={"target": target})
        mask = colour_mask(obs["preferred"], target)
        rows, cols = np.nonzero(mask)
        assert mask.sum() > 10
        assert abs(rows.mean() - 31.5) < 2 and abs(cols.mean() - 31.5) < 2
        for other in set(range(3)) - {target}:
            assert colour_mask(obs["preferred"], other).sum() == 0


def test_footprint_sees_about_a_3x3_block(small_bank, config: SearchConfig) -> None:
    """Each cube is (partly) visible from some poses, never from most of them."""
    bank, _ = small_bank
    for s in range(len(bank.seeds)):
        for c in range(3):
            visible = sum(colour_mask(bank.images[s, a], c).any() for a in range(25))
            assert 1 <= visible <= 12, (bank.seeds[s], COLOURS[c], visible)
            assert colour_mask(bank.images[s, bank.goal_index[s, c]], c).any()


def test_grid_search_takes_the_analytic_number_of_steps(live_env: gym.Env, config) -> None:
    policy = GridSearch(config)
    for seed in (10_000, 10_004, 10_008):
        result = run_episode(live_env, policy, seed)
        assert result.success
        assert result.steps == policy.expected_steps(result.goal_index)


def test_success_terminates_and_reward_is_minus_one(live_env: gym.Env) -> None:
    _, info = live_env.reset(seed=10_009)
    goal = info["goal_index"]
    wrong = (goal + 1) % 25
    _, reward, terminated, truncated, info = live_env.step(wrong)
    assert reward == -1.0 and not terminated and not truncated and info["steps"] == 1
    _, reward, terminated, truncated, info = live_env.step(goal)
    assert terminated and info["success"] and info["steps"] == 2


def test_truncates_after_max_steps() -> None:
    env = gym.make("PandaActiveSearch-v1", search_config=SearchConfig(max_steps=3))
    _, info = env.reset(seed=10_010)
    wrong = (info["goal_index"] + 1) % 25
    flags = [env.step(wrong)[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    env.close()


@pytest.mark.parametrize(
    "action, error",
    [(25, ValueError), (-1, ValueError), (2.0, TypeError), (np.array([1, 2]), ValueError)],
)
def test_bad_actions_raise_clear_errors(live_env: gym.Env, action, error) -> None:
    live_env.reset(seed=10_000)
    with pytest.raises(error, match="pose index|off the grid"):
        live_env.step(action)


def test_unknown_colour_is_refused(live_env: gym.Env) -> None:
    with pytest.raises(ValueError, match="unknown colour"):
        live_env.reset(seed=10_000, options={"target": "purple"})
    with pytest.raises(ValueError, match="unknown colour"):
        live_env.reset(seed=10_000, options={"target": 3})


def test_batched_torch_form_is_available() -> None:
    env = gym.make("PandaActiveSearch-v1", batched=True, disable_env_checker=True)
    obs, _ = env.reset(seed=10_000)
    assert isinstance(obs["image"], torch.Tensor) and obs["image"].shape == (1, 64, 64, 3)
    obs, reward, terminated, truncated, info = env.step(torch.tensor([3]))
    assert obs["pose_index"].tolist() == [3] and reward.shape == (1,)
    env.close()


def test_scene_sampling_places_cubes_on_distinct_cells(config: SearchConfig) -> None:
    xy = grid_xy(config)
    for seed in range(50):
        spec = sample_scene(seed, config)
        assert len(set(spec.goal_index.tolist())) == 3
        offset = np.abs(spec.cube_xyz[:, :2] - xy[spec.goal_index]).max()
        assert offset <= config.cell_jitter_m + 1e-12


def test_uniform_placement_is_available() -> None:
    config = SearchConfig(placement="uniform")
    spec = sample_scene(3, config)
    gaps = [
        np.linalg.norm(spec.cube_xyz[i, :2] - spec.cube_xyz[j, :2])
        for i, j in ((0, 1), (0, 2), (1, 2))
    ]
    assert min(gaps) > 2 * config.cube_half_size_m


def test_heuristic_pinhole_locates_the_target_cube(live_env: gym.Env, config) -> None:
    from baselines.search import ColourHeuristic

    heuristic = ColourHeuristic(config)
    errors_m = {"goal": [], "neighbour": []}
    for seed in range(10_000, 10_008):
        obs, info = live_env.reset(seed=seed)
        target = int(obs["target"])
        heuristic.reset(target, obs["preferred"])
        cube_xy = info["cube_xyz"][target, :2]
        goal = info["goal_index"]
        row, col = divmod(goal, config.grid_cols)
        neighbours = [
            r * config.grid_cols + c
            for r, c in ((row - 1, col), (row + 1, col), (row, col - 1), (row, col + 1))
            if 0 <= r < config.grid_rows and 0 <= c < config.grid_cols
        ]
        for kind, poses in (("goal", [goal]), ("neighbour", neighbours)):
            for pose in poses:
                image = view_at(live_env, pose)
                found = heuristic.locate(image, pose)
                assert found is not None, (seed, pose)
                errors_m[kind].append(float(np.linalg.norm(found - cube_xy)))
    # under the camera the centroid is the cube's centre; off-centre the cube's side
    # shows too and pulls it outwards, but never by half a cell
    assert max(errors_m["goal"]) < 0.005, errors_m["goal"]
    assert max(errors_m["neighbour"]) < 0.03, errors_m["neighbour"]
