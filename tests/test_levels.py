"""The task levels (issue 15): ids, checkers, geometry from real renders, success, limits."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from baselines.bayes import BayesPlanner, object_cells, planners_by_target
from baselines.template import TemplateHeuristic
from envs.config import SearchConfig
from envs.levels import LEVELS, LOOKALIKES, get_level, level_of
from envs.scene import footprints, object_colours, sample_scene
from envs.view_bank import ViewBankSearchEnv, render_bank

NEW_LEVELS = [name for name in LEVELS if name != "paper"]


@pytest.fixture(scope="module", params=NEW_LEVELS)
def level_bank(request, tmp_path_factory):
    level = get_level(request.param)
    path = tmp_path_factory.mktemp(level.name) / "dev2.npz"
    return level, render_bank([10_000, 10_001], level.config, path, progress=False)


def test_every_level_has_its_id_and_passes_both_checkers(level_bank) -> None:
    level, bank = level_bank
    env = gym.make(level.env_id)
    assert env.unwrapped.search_config == level.config
    assert env.action_space.n == level.config.num_poses
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True)
    env.close()
    bank_env = ViewBankSearchEnv(bank)
    gym_check_env(bank_env, skip_render_check=True)
    sb3_check_env(bank_env, warn=True)
    assert level_of(level.config) == level.name


def test_levels_registry_refuses_unknown_names() -> None:
    with pytest.raises(ValueError, match="unknown level"):
        get_level("hard")


def test_footprints_have_the_stated_sizes() -> None:
    paper, large, zoom = (LEVELS[n].config for n in ("paper", "large", "zoom"))
    for config in (paper, large):
        counts = (
            footprints(config)[: config.num_cells]
            .sum(axis=1)
            .reshape(config.grid_rows, config.grid_cols)
        )
        assert counts[1:-1, 1:-1].min() == counts.max() == 9  # 3 x 3 inside the grid
    high = footprints(zoom)[zoom.num_cells :].sum(axis=1)
    assert len(high) == 9 and high.min() >= 16 and high[4] == 25  # the centre sees the table


def _colour_visible(image: np.ndarray, rgb: np.ndarray) -> bool:
    """Whether pixels of roughly this colour's chromaticity direction show in ``image``."""
    chroma = (image.astype(float) + 1) / (image.astype(float) + 1).sum(-1, keepdims=True)
    ref = rgb / rgb.sum() - 1 / 3
    away = chroma - 1 / 3
    sat = np.linalg.norm(away, axis=-1)
    cosine = away @ ref / (sat * np.linalg.norm(ref) + 1e-12)
    return int(((sat > 0.06) & (cosine > 0.97)).sum()) >= 2


@pytest.mark.parametrize("high_grid", [0, 3])
def test_which_cells_a_view_shows_matches_real_renders(high_grid: int, tmp_path) -> None:
    # six objects of six distinct hues, so each view says which objects it shows
    hues = (("cube", "orange"), ("cube", "teal"), ("cube", "purple"))
    config = SearchConfig(distractors=hues, high_grid=high_grid)
    bank = render_bank([10_000, 10_001], config, tmp_path / "b.npz", progress=False)
    from envs.config import COLOUR_RGBA

    rgb = [np.array(COLOUR_RGBA[c][:3]) for c in object_colours(config)]
    covers = footprints(config)
    for s, seed in enumerate(bank.seeds):
        cells = object_cells(sample_scene(int(seed), config), config)
        for pose in range(config.num_poses):
            shown = [_colour_visible(bank.images[s, pose], c) for c in rgb]
            assert shown == [bool(covers[pose, cell]) for cell in cells], (seed, pose)


def test_lookalikes_are_never_success_and_high_poses_never_the_goal() -> None:
    env = gym.make(LEVELS["zoom"].env_id)
    config = env.unwrapped.search_config
    for seed in (10_000, 10_001, 10_002):
        _, info = env.reset(seed=seed)
        spec = sample_scene(seed, config)
        cells = object_cells(spec, config)
        target = info["target"]
        assert info["goal_index"] == cells[target] < config.num_cells
        colour = ("red", "green", "blue")[target]
        lookalike = [
            int(cells[3 + i]) for i, (_, c) in enumerate(config.distractors) if c == colour
        ]
        for pose in [*lookalike, *range(config.num_cells, config.num_poses)]:
            _, _, terminated, _, info = env.step(pose)
            assert not terminated and not info["success"]
        assert env.step(int(cells[target]))[2]
    env.close()


def test_bayes_limits_are_the_exact_values() -> None:
    paper = BayesPlanner(LEVELS["paper"].config, 0)
    assert paper.expected_steps() == pytest.approx(2.96, abs=1e-9)
    # zoom: the centre high view shows every object, the cube told from its look-alike by
    # size (tests/test_limit.py checks that on real renders): 1 look + 1 step to the cube
    zoom = LEVELS["zoom"].config
    assert planners_by_target(zoom)[0].expected_steps() == pytest.approx(2.0)
    # the stated approximation is exact on the paper level (its gap is 0 here)
    for horizon in (0, 1, 2):
        assert BayesPlanner(LEVELS["paper"].config, 0, horizon).expected_steps() == pytest.approx(
            2.96
        )


def test_template_heuristic_tells_the_cube_from_its_lookalikes(level_bank) -> None:
    level, bank = level_bank
    config = bank.config
    if not any(c in ("red", "green", "blue") for _, c in config.distractors):
        pytest.skip("no same-colour look-alikes")
    heuristic = TemplateHeuristic(config)
    for s, seed in enumerate(bank.seeds):
        cells = object_cells(sample_scene(int(seed), config), config)
        colours = object_colours(config)
        for target in range(3):
            heuristic.reset(target, bank.preferred[target])
            for k, cell in enumerate(cells):
                if colours[k] != colours[target]:
                    continue
                blobs = heuristic._blobs(bank.images[s, cell], int(cell))
                judged = [cube for c, whole, cube in blobs if c == cell and whole]
                assert judged == [k == target], (level.name, seed, target, k)


def test_lookalike_level_holds_the_six_lookalikes() -> None:
    assert LEVELS["lookalike"].config.distractors == LOOKALIKES
    assert LEVELS["paper"].config == SearchConfig()


def test_ppo_canvas_projects_a_high_view_onto_the_cells_it_shows(tmp_path) -> None:
    """On zoom, PPO's canvas shows after the centre high view, cell by cell, what that cell's
    own low view shows at coarse resolution: each projected cell is nearest to its own
    low view (not a neighbour's) for most cells; a later low view replaces its cell."""
    from baselines.ppo.memory import MemoryCanvas, downsample
    from baselines.ppo.network import CellLogits

    config = get_level("zoom").config
    bank = render_bank([10_004, 10_005], config, tmp_path / "zoom.npz", progress=False)
    centre_high = config.num_cells + 4
    for scene in range(2):
        views = bank.images[scene]
        memory = MemoryCanvas(config, cell_px=8)
        memory.reset(0)
        memory.update({"pose_index": centre_high, "image": views[centre_high]})
        obs = memory.observation()
        np.testing.assert_array_equal(obs["above"] > 0, footprints(config)[centre_high])
        canvas = obs["canvas"].astype(int)
        lows = [downsample(views[p], 8).transpose(2, 0, 1).astype(int) for p in range(25)]
        own = 0
        for cell in range(25):
            r, c = divmod(cell, 5)
            block = canvas[:, 8 * r : 8 * r + 8, 8 * c : 8 * c + 8]
            inside = memory._inside[4, cell]
            distance = [np.abs(block - low)[:, inside].mean() for low in lows]
            own += int(np.argmin(distance) == cell)
        assert own >= 18, own  # measured 22 and 22; flipped upside down: 1 and 2
        memory.update({"pose_index": 7, "image": views[7]})
        np.testing.assert_array_equal(
            memory.observation()["canvas"][:, 8:16, 16:24], lows[7].astype(np.uint8)
        )
    assert CellLogits(4, 5, 5, num_high=9).high_cells == [6, 7, 8, 11, 12, 13, 16, 17, 18]


def test_a_level_s_files_follow_its_fields(monkeypatch) -> None:
    """Where a level's banks, results, checkpoints and goldens live is data of its ``Level``
    (no branch on its name): giving the paper level the others' layout is one edit."""
    import dataclasses

    from analysis.agents import AGENTS
    from analysis.golden import golden_path
    from envs.levels import LEVELS, bank_path, results_dir

    assert bank_path("paper", "train-large").as_posix() == "data/banks/train_large.npz"
    assert bank_path("zoom", "train-large").as_posix() == "data/banks/zoom/train-large.npz"
    laid_out = dataclasses.replace(LEVELS["paper"], folder=None, bank_files=(), golden_file=None)
    monkeypatch.setitem(LEVELS, "paper", laid_out)
    assert bank_path("paper", "train-large").as_posix() == "data/banks/paper/train-large.npz"
    assert results_dir("paper").as_posix() == "results/paper/validation"
    aif = AGENTS["aif"].checkpoint_for("paper")
    assert aif is not None and aif.parent.name == "paper"
    assert golden_path("paper").name == "paper_validation_steps.json"
