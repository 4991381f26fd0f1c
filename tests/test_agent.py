"""Active-inference agent: EFE maths, the paper's behaviours with the shipped model, determinism."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

from aif.agent import ActiveInferenceAgent, AgentConfig
from aif.belief import Belief, prior, sample
from aif.checkpoint import DEFAULT_MODEL, GQN_MODEL, load_model
from aif.efe import (
    centre_window,
    epistemic_value,
    expected_free_energy,
    log_likelihood_centred,
    log_likelihood_uniform,
)
from envs.config import SearchConfig
from envs.policy import run_episode


@pytest.fixture(scope="module")
def model():
    model, _ = load_model(GQN_MODEL, expect=SearchConfig())
    return model


@pytest.fixture(scope="module")
def spatial_model():
    model, _ = load_model(DEFAULT_MODEL, expect=SearchConfig())
    return model


def test_free_energy_signs() -> None:
    epistemic = torch.tensor([0.0, 2.0, 1.0])
    instrumental = torch.tensor([-5.0, -5.0, -1.0])
    g = expected_free_energy(epistemic, instrumental)
    torch.testing.assert_close(g, torch.tensor([5.0, 3.0, 0.0]))
    assert int(torch.argmin(g)) == 2  # more information and a likelier preferred outcome win


def test_epistemic_value_is_information_gain() -> None:
    belief = prior(4)
    informative = epistemic_value(belief, torch.zeros(4), torch.full((4,), 0.01), min_var=1e-6)
    vague = epistemic_value(belief, torch.zeros(4), torch.full((4,), 1e6), min_var=1e-6)
    assert float(informative) > 1.0 and float(vague) == pytest.approx(0.0, abs=1e-4)
    # once the belief is below the clamp, nothing more can be learnt (paper: clamp 0.25)
    settled = Belief(torch.zeros(4), torch.full((4,), 0.1))
    assert float(
        epistemic_value(settled, torch.zeros(4), torch.full((4,), 0.01), min_var=0.25)
    ) == pytest.approx(0.0)


def test_uniform_likelihood_is_scaled_sse() -> None:
    a = torch.zeros(3, 8, 8)
    b = torch.full((3, 8, 8), 0.5)
    assert float(log_likelihood_uniform(a, b)) == pytest.approx(-0.5 * 0.25 * 3 * 64)
    w = centre_window(64, 6.0)
    assert float(w.max()) == pytest.approx(w[31, 31].item(), rel=1e-6) and float(w[0, 0]) < 1e-10


def _observe(agent: ActiveInferenceAgent, env: gym.Env, seed: int, pose: int) -> dict:
    """Reset ``env`` and ``agent`` on scene ``seed``, look at ``pose``; returns that observation."""
    obs, _ = env.reset(seed=seed)
    agent.reset(int(obs["target"]), obs["preferred"], seed=0)
    obs, *_ = env.step(pose)
    agent.observe(obs["image"], pose)
    return obs


def test_observed_pose_loses_epistemic_value(model, live_env: gym.Env) -> None:
    """Paper 4.1: after looking somewhere, looking there again is worth less than looking far away."""
    config = AgentConfig(mode="explore", num_samples=32, remember_views=False)
    agent = ActiveInferenceAgent(model, SearchConfig(), config, "aif-explore")
    for seed in (10_000, 10_001, 10_002):
        _observe(agent, live_env, seed, pose=0)
        terms = agent.score_poses()
        assert terms.epistemic[0] < terms.epistemic[24]
        assert terms.action != 0


def test_remembered_view_replaces_the_prediction_of_a_visited_pose(model, live_env) -> None:
    agent = ActiveInferenceAgent(model, SearchConfig(), AgentConfig(num_samples=8), "aif-gqn")
    obs = _observe(agent, live_env, 10_002, pose=12)
    terms = agent.score_poses()
    real = torch.from_numpy(obs["image"]).movedim(-1, 0).float() / 255.0
    expected = log_likelihood_centred(real, agent.preferred, agent.window)
    assert terms.epistemic[12] == 0.0 and (np.delete(terms.epistemic, 12) > 0).all()
    assert terms.instrumental[12] == pytest.approx(float(expected), rel=1e-5)
    forgetful = agent.with_config("aif-no-memory", remember_views=False)
    assert forgetful.name == "aif-no-memory" and agent.name == "aif-gqn"
    assert not forgetful.config.remember_views and agent.config.remember_views


def test_view_memory_decodes_only_the_unseen_poses(model, live_env) -> None:
    """With ``remember_views`` a seen pose's terms come from its recorded view, so a decision
    decodes only the other poses, and their terms are the bits a decode of every pose gives."""
    agent = ActiveInferenceAgent(model, SearchConfig(), AgentConfig(num_samples=4), "aif-gqn")
    _observe(agent, live_env, 10_002, pose=12)
    obs, *_ = live_env.step(3)
    agent.observe(obs["image"], 3)
    state = agent.generator.get_state()
    batches: list[int] = []
    hook = model.decoder.register_forward_hook(lambda m, i, o: batches.append(len(i[0])))
    try:
        terms = agent.score_poses()
    finally:
        hook.remove()
    assert batches == [23 * 4]
    agent.generator.set_state(state)
    with torch.inference_mode():
        latents = sample(agent.belief, 4, agent.generator)
        views, per_view = agent._imagine(agent.belief, latents, torch.arange(25))
        instrumental = agent._instrumental(views.flatten(0, 1)).view(25, 4).mean(1)
    unseen = [p for p in range(25) if p not in (3, 12)]
    np.testing.assert_array_equal(terms.epistemic[unseen], per_view.mean(1)[unseen].numpy())
    np.testing.assert_array_equal(terms.instrumental[unseen], instrumental[unseen].numpy())
    assert terms.epistemic[[3, 12]].tolist() == [0.0, 0.0]


def test_revisit_is_not_fused_twice_with_view_memory(model, live_env) -> None:
    agent = ActiveInferenceAgent(model, SearchConfig(), AgentConfig(num_samples=8), "aif-gqn")
    obs = _observe(agent, live_env, 10_002, pose=12)
    once = agent.belief
    agent.observe(obs["image"], 12)
    assert torch.equal(agent.belief.var, once.var) and agent.visited == [12, 12]
    forgetful = agent.with_config("aif-no-memory", remember_views=False)  # fuses every view
    forgetful.reset(int(obs["target"]), obs["preferred"], seed=0)
    forgetful.observe(obs["image"], 12)
    forgetful.observe(obs["image"], 12)
    assert bool((forgetful.belief.var < once.var).all())


def test_belief_after_one_view_stays_uncertain_about_unseen_poses(model, live_env: gym.Env) -> None:
    # the shipped stage-2 model failed this (seen 15.6 vs far 3.5); stage 3's re-warm-up
    # left a broader belief (dev scene 10004: far 112.7 vs seen 53.5)
    agent = ActiveInferenceAgent(model, SearchConfig(), AgentConfig(num_samples=32), "aif-gqn")
    _observe(agent, live_env, 10_004, pose=0)
    z = sample(agent.belief, 32, torch.Generator().manual_seed(0))
    with torch.inference_mode():
        seen = model.decoder(z, agent.viewpoints[0].expand(32, 7))
        far = model.decoder(z, agent.viewpoints[24].expand(32, 7))
    assert float(far.var(0).sum()) > 2 * float(seen.var(0).sum())


@pytest.mark.parametrize("which", ["gqn", "spatial"])
def test_instrumental_term_prefers_goal_once_target_seen(
    which: str, model, spatial_model, live_env: gym.Env
) -> None:
    chosen = {"gqn": model, "spatial": spatial_model}[which]
    config = AgentConfig(mode="centre", num_samples=16)
    agent = ActiveInferenceAgent(
        chosen, SearchConfig(), config, {"gqn": "aif-gqn", "spatial": "aif"}[which]
    )
    hits = 0
    seeds = (10_000, 10_001, 10_002, 10_003, 10_005, 10_006)
    for seed in seeds:
        obs, info = live_env.reset(seed=seed)
        goal = info["goal_index"]
        agent.reset(int(obs["target"]), obs["preferred"], seed=0)
        obs, *_ = live_env.step(goal)
        agent.observe(obs["image"], goal)
        hits += int(np.argmax(agent.score_poses().instrumental) == goal)
    assert hits >= len(seeds) - 1


def test_same_seed_same_choices(model, live_env: gym.Env) -> None:
    agent = ActiveInferenceAgent(model, SearchConfig(), AgentConfig(), "aif-gqn")
    first = run_episode(live_env, agent, 10_007, policy_seed=3)
    second = run_episode(live_env, agent, 10_007, policy_seed=3)
    assert first.poses == second.poses


def test_bad_target_or_observation_is_refused(model) -> None:
    agent = ActiveInferenceAgent(model, SearchConfig(), AgentConfig(), "aif-gqn")
    preferred = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(ValueError, match="unknown target"):
        agent.reset(5, preferred)
    with pytest.raises(ValueError, match="preferred observation"):
        agent.reset(0, np.zeros((32, 32, 3), np.uint8))
    agent.reset(0, preferred)
    with pytest.raises(ValueError, match="pose_index"):
        agent.act({"image": preferred, "pose_index": np.int64(40)})


def test_spatial_epistemic_value_tracks_coverage(spatial_model, live_env: gym.Env) -> None:
    """With the map model a view is worth the unseen cells it shows: 9 inside, 6 on an edge,
    4 in a corner; after the centre view, a diagonal neighbour (5 new cells) beats a
    direct one (3 new cells). The GQN-like model's map is a gradient towards one corner."""
    agent = ActiveInferenceAgent(spatial_model, SearchConfig(), AgentConfig(num_samples=32), "aif")
    obs, _ = live_env.reset(seed=10_004)
    agent.reset(int(obs["target"]), obs["preferred"], seed=0)
    value = agent.score_poses().epistemic.reshape(5, 5)
    corners = value[[0, 0, 4, 4], [0, 4, 0, 4]].mean()
    edges = np.concatenate([value[0, 1:4], value[4, 1:4], value[1:4, 0], value[1:4, 4]]).mean()
    assert value[1:4, 1:4].min() > edges > corners
    _observe(agent, live_env, 10_004, pose=12)
    value = agent.score_poses().epistemic
    assert value[[6, 8, 16, 18]].mean() > value[[7, 11, 13, 17]].mean()


def test_visited_not_goal_keeps_aif_off_a_lookalike(tmp_path) -> None:
    """On the large level, scene 20002, aif without it returned to a teal cube for good."""
    from analysis.agents import AGENTS
    from envs.levels import LEVELS
    from envs.policy import episode_seed
    from envs.splits import target_for
    from envs.view_bank import ViewBankSearchEnv, render_bank

    config = LEVELS["large"].config
    bank = render_bank([20_002], config, tmp_path / "large.npz", progress=False)
    spec = AGENTS["aif"]
    model, _ = load_model(spec.checkpoint_for("large"), expect=config)
    poses = {}
    for flag in (False, True):
        # the episode measured before reuse_unchanged (which draws this scene's views otherwise)
        scoring = dataclasses.replace(spec.aif, visited_not_goal=flag, reuse_unchanged=False)
        agent = ActiveInferenceAgent(model, config, scoring, "aif")
        env = ViewBankSearchEnv(bank)
        obs, _ = env.reset(seed=20_002, options={"target": target_for(20_002)})
        agent.reset(int(obs["target"]), obs["preferred"], seed=episode_seed(20_002))
        poses[flag] = []
        for _ in range(8):
            action = agent.act(obs)
            poses[flag].append(action)
            obs, _, terminated, _, _ = env.step(action)
            if terminated:
                break
    assert len(set(poses[False])) < len(poses[False]), poses  # it revisits
    assert len(set(poses[True])) == len(poses[True]), poses  # never twice


def test_reuse_unchanged_decodes_only_the_poses_a_view_can_change(
    spatial_model, live_env: gym.Env
) -> None:
    """A corner view (cells 0, 1, 5, 6) can change only the 3 x 3 block of poses around it:
    with reuse_unchanged the opening decodes every pose, the next decision decodes those 8
    unvisited poses and keeps every other pose's scores."""
    config = AgentConfig(num_samples=4, reuse_unchanged=True, visited_not_goal=True)
    agent = ActiveInferenceAgent(spatial_model, SearchConfig(), config, "aif")
    assert agent.shares_cells[0].nonzero().flatten().tolist() == [0, 1, 2, 5, 6, 7, 10, 11, 12]
    obs, _ = live_env.reset(seed=10_004)
    batches: list[int] = []
    hook = spatial_model.decoder.register_forward_hook(lambda m, i, o: batches.append(len(i[0])))
    try:
        agent.reset(int(obs["target"]), obs["preferred"], seed=3)
        opening = agent.score_poses()
        obs, *_ = live_env.step(0)
        agent.observe(obs["image"], 0)
        after = agent.score_poses()
    finally:
        hook.remove()
    assert batches == [25 * 4, 8 * 4]
    far = [p for p in range(25) if not agent.shares_cells[0, p]]
    np.testing.assert_array_equal(after.epistemic[far], opening.epistemic[far])
    near = [1, 2, 5, 6, 7, 10, 11, 12]
    assert np.abs(after.epistemic[near] - opening.epistemic[near]).min() > 0
    assert after.free_energy[0] == np.inf


def test_opening_comes_from_the_episode_seed(spatial_model, live_env: gym.Env) -> None:
    """``aif``'s opening (reuse_unchanged) is the uncached decision from the episode's own
    draws: the same (scene seed, policy seed) gives the same opening, in a new agent or after
    other episodes, and other policy seeds give other first poses (the opening was once one
    draw kept for every episode: pose 11 in all of them)."""
    from analysis.agents import AGENTS
    from envs.policy import episode_seed

    scoring = AGENTS["aif"].aif
    assert scoring is not None and scoring.reuse_unchanged
    uncached = dataclasses.replace(scoring, reuse_unchanged=False)
    obs, _ = live_env.reset(seed=10_004)

    def opening(config: AgentConfig, policy_seed: int) -> np.ndarray:
        """G of the first decision of an episode on scene 10004 (agents kept across calls)."""
        if config not in agents:
            agents[config] = ActiveInferenceAgent(spatial_model, SearchConfig(), config, "aif")
        agent = agents[config]
        agent.reset(int(obs["target"]), obs["preferred"], seed=episode_seed(10_004, policy_seed))
        agent.act(obs)  # the home observation: no view yet
        assert agent.last is not None
        return agent.last.free_energy

    agents: dict[AgentConfig, ActiveInferenceAgent] = {}
    openings = [opening(scoring, seed) for seed in range(5)]
    for seed, g in enumerate(openings):
        np.testing.assert_array_equal(g, opening(uncached, seed))
    np.testing.assert_array_equal(opening(scoring, 0), openings[0])  # after other episodes
    agents.clear()
    np.testing.assert_array_equal(opening(scoring, 3), openings[3])  # in a new agent
    first = [int(np.argmin(g)) for g in openings]
    assert len(set(first)) > 1, first


def test_a_decision_keeps_the_process_thread_count(spatial_model, live_env: gym.Env) -> None:
    """aif used to set 2 torch threads at every decision, oversubscribing a 1-CPU Ray
    worker (issue #25); now the process's count (envs.threads) stands."""
    agent = ActiveInferenceAgent(spatial_model, SearchConfig(), AgentConfig(num_samples=4), "aif")
    obs, _ = live_env.reset(seed=10_004)
    agent.reset(int(obs["target"]), obs["preferred"], seed=0)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        agent.score_poses()
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
