"""``aif-pymdp``: the hand-specified pymdp model, its beliefs, its search rule, on real views."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from baselines.pymdp_search import PymdpSearch, build_model, build_pymdp_policy
from envs.config import SearchConfig
from envs.levels import get_level
from envs.policy import episode_seed, run_episode
from envs.scene import footprints
from envs.splits import target_for
from envs.view_bank import ViewBankSearchEnv

EPS = 0.02
GREY = np.full((64, 64, 3), 191, dtype=np.uint8)
"""A view of the bare table (0.75 grey): nothing of any target colour in view."""


@pytest.fixture(scope="module")
def agent(config: SearchConfig) -> PymdpSearch:
    return build_pymdp_policy(config)


@pytest.mark.parametrize("fov_rad", [1.2, 1.6])  # 3 x 3 and (at the centre) 5 x 5 views
def test_detection_likelihood_is_the_camera_footprint(fov_rad: float) -> None:
    config = dataclasses.replace(SearchConfig(), fov_rad=fov_rad)
    fp = footprints(config)
    model = build_model(config, error_rate=EPS)
    a_det, a_goal = model.A
    n, p = config.num_cells, config.num_poses
    assert a_det.shape == (1 + fp.sum(axis=1).max(), n, p + 1)
    np.testing.assert_allclose(a_det.sum(axis=0), 1.0, atol=1e-6)
    for pose in range(p):
        for cell in range(n):
            # "the target was detected at cell k" iff k is in the view, else "not in view"
            expected = model.outcome_index([cell], pose) if fp[pose, cell] else 0
            assert int(np.argmax(a_det[:, cell, pose])) == expected
            assert a_det[expected, cell, pose] == pytest.approx(1 - EPS)
    # the outcome "not in view" is likely exactly off the footprint
    np.testing.assert_array_equal(a_det[0, :, :p].T > 0.5, ~fp)
    np.testing.assert_array_equal(a_det[0, :, p], 1.0)  # the start pose shows nothing
    # goal: the target is under the centre of low pose i iff it is on cell i
    np.testing.assert_array_equal(a_goal[1, :, :p], np.eye(n, p))
    np.testing.assert_array_equal(model.B[0][:, :, 0], np.eye(n))
    assert all(model.B[1][u, s, u] == 1.0 for u in range(p) for s in range(p + 1))


def test_lookalike_model_explains_two_blobs_as_target_or_lookalike() -> None:
    config = get_level("lookalike").config
    model = build_model(config, same_colour=1, error_rate=EPS)
    fp = footprints(config)
    assert model.placements.shape == (25 * 24, 2)
    for s in (0, 137, 599):
        t, look = model.placements[s]
        for pose in (0, 6, 12):
            seen = [c for c in (t, look) if fp[pose, c]]
            assert model.A[0][model.outcome_index(seen, pose), s, pose] == pytest.approx(1 - EPS)


def test_not_in_view_empties_the_footprint(agent: PymdpSearch, config: SearchConfig) -> None:
    agent.reset(0, GREY)
    np.testing.assert_allclose(agent.update(0, config.num_poses), 1 / 25, rtol=1e-5)
    pose = 12
    assert agent.detect(GREY, pose) == []
    belief = agent.observe(GREY, pose)
    inside = footprints(config)[pose]
    num_o = agent.model.A[0].shape[0]
    # Bayes with the stated error rate: a cell in view keeps eps / (|o| - 1) of its weight,
    # the centre cell none (the episode went on, so the target is not under the camera)
    out = (1 - EPS) / ((1 - EPS) * (~inside).sum() + EPS / (num_o - 1) * (inside.sum() - 1))
    np.testing.assert_allclose(belief[~inside], out, rtol=1e-4)  # uniform off the view
    assert belief[inside].max() < 1e-2 * out and belief[inside].min() >= 0.0
    assert belief[pose] < 1e-6
    assert belief.sum() == pytest.approx(1.0, abs=1e-5)


def test_a_real_detection_locates_the_target(agent: PymdpSearch, small_bank) -> None:
    bank, _ = small_bank
    config = bank.config
    scene, target = 0, int(bank.targets[0])
    goal = int(bank.goal_index[scene, target])
    fp = footprints(config)
    pose = next(p for p in range(config.num_cells) if p != goal and fp[p, goal])
    agent.reset(target, bank.preferred[target])
    agent.update(0, config.num_poses)
    assert agent.detect(bank.images[scene, pose], pose) == [goal]
    belief = agent.observe(bank.images[scene, pose], pose)
    assert int(np.argmax(belief)) == goal and belief[goal] > 0.95
    assert agent.choose() == goal  # the target is known: go above it


def test_never_revisits_a_pose_until_all_are_visited(agent: PymdpSearch) -> None:
    # nothing is ever seen: beliefs fall to eps everywhere, and only the rule keeps the
    # search off the poses already looked from
    n = agent.num_poses
    obs = {"image": np.zeros_like(GREY), "pose_index": np.int64(n)}
    agent.reset(1, GREY)
    poses = []
    for _ in range(n + 3):
        poses.append(agent.act(obs))
        obs = {"image": GREY, "pose_index": np.int64(poses[-1])}
    assert sorted(poses[:n]) == list(range(n))
    assert all(p in range(n) for p in poses[n:])


def test_solves_every_small_bank_scene(agent: PymdpSearch, small_bank) -> None:
    bank, _ = small_bank
    env = ViewBankSearchEnv(bank)
    runs = []
    for seed in bank.seeds.tolist():
        r = run_episode(env, agent, seed, target=target_for(seed), policy_seed=episode_seed(seed))
        assert r.success and r.steps <= bank.config.max_steps
        assert len(set(r.poses)) == len(r.poses)
        assert r.poses[-1] == r.goal_index
        runs.append(r)
    # a searcher that sees 3 x 3 cells a view and goes to the target once seen: few steps
    assert np.mean([r.steps for r in runs]) <= 5
    again = run_episode(env, agent, int(bank.seeds[0]), target=target_for(int(bank.seeds[0])))
    assert again.poses == runs[0].poses  # deterministic
    assert agent.compile_s > 0 and max(agent.decision_s) < 5.0


def test_sophisticated_inference_plans_and_solves(small_bank) -> None:
    bank, _ = small_bank
    agent = PymdpSearch(bank.config, planner="si", si_horizon=2)
    env = ViewBankSearchEnv(bank)
    seed = int(bank.seeds[1])
    r = run_episode(env, agent, seed, target=target_for(seed), policy_seed=episode_seed(seed))
    assert r.success and len(set(r.poses)) == len(r.poses) and r.steps <= 6
    with pytest.raises(ValueError, match="si_horizon"):
        PymdpSearch(bank.config, planner="si", si_horizon=1, warm_up=False)


def test_zoom_looks_from_above_first_and_reads_the_cube_by_size(tmp_path) -> None:
    """On zoom the one-step EFE picks the centre high pose (its footprint is the whole table);
    its real 0.37 m view shows both same-coloured objects (``o0``) and, by their size, which
    is the cube (``o2``), so the belief sits on the target's cell and the next step ends the
    search. Colour alone (``o2`` "none") leaves the two cells as candidates."""
    from baselines.bayes import object_cells
    from envs.scene import object_colours, sample_scene
    from envs.view_bank import render_bank

    config = get_level("zoom").config
    seeds = [10_004, 10_005]
    bank = render_bank(seeds, config, tmp_path / "zoom.npz", progress=False)
    agent = build_pymdp_policy(config)
    centre_high = config.num_cells + 4
    assert footprints(config)[centre_high].all()
    env = ViewBankSearchEnv(bank)
    colours = object_colours(config)
    for s, seed in enumerate(seeds):
        target = target_for(seed)
        cells = object_cells(sample_scene(seed, config), config)
        same = sorted(int(c) for k, c in enumerate(cells) if colours[k] == colours[target])
        assert len(same) == 2  # the cube and its one look-alike of the same colour
        r = run_episode(env, agent, seed, target=target, policy_seed=episode_seed(seed))
        assert r.poses == [centre_high, int(cells[target])] and r.success, r.poses
        agent.reset(target, bank.preferred[target])
        image = bank.images[s, centre_high]
        assert sorted(agent.detect(image, centre_high)) == same
        cube = agent.cube_from_above(image, centre_high)
        assert cube == 1 + agent.model.slot_of[centre_high, cells[target]]
        agent.observe(np.zeros_like(GREY), config.num_poses)  # the home view shows nothing
        belief = agent.observe(image, centre_high)
        assert belief[cells[target]] > 0.9
        agent.reset(target, bank.preferred[target])
        agent.observe(np.zeros_like(GREY), config.num_poses)
        detection = agent.model.outcome_index(agent.detect(image, centre_high), centre_high)
        belief = agent.update(detection, centre_high, cube=0)
        assert belief[same].sum() > 0.95 and belief[same].min() > 0.3
