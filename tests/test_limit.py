"""The limit holds on every level (issue 23): no rule reading the real images beats ``bayes``.

``bayes`` is credited with a perception; the rules of ``baselines.ideal_observer`` read only
rendered views. On real renders a high view shows which same-colour object is the cube
(so ``bayes`` credits it), and neither the size rule nor ``bayes``'s own plan on perception
read from the pixels takes fewer steps than ``bayes``. The 300-scene version of the check is
``benchmarks/limit_check.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from baselines.bayes import BayesSearch, object_cells, observe, planners_by_target, privileged_scene
from baselines.ideal_observer import (
    SightedBayes,
    SizeRule,
    ViewReader,
    calibrate,
    lookalike_shapes,
    size_order,
)
from envs.levels import LEVELS, get_level
from envs.policy import Policy, run_episode
from envs.scene import sample_scene
from envs.view_bank import ViewBankSearchEnv, render_bank

SEEDS = [10_000, 10_001]
"""Dev scenes: each holds every target colour and its same-colour look-alike. Zoom renders
both, the other levels the first (a render per level is most of this module's time)."""


@pytest.fixture(scope="module", params=list(LEVELS))
def level_bank(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    level = get_level(request.param)
    path = tmp_path_factory.mktemp(level.name) / "views.npz"
    seeds = SEEDS if level.config.high_grid else SEEDS[:1]
    return level.name, render_bank(seeds, level.config, path, progress=False)


def _episodes(env: ViewBankSearchEnv, policy: Policy) -> np.ndarray:
    """(scenes, 3) steps of ``policy`` on every scene of ``env``'s bank, each target colour."""
    seeds = env.bank.seeds
    return np.array(
        [[run_episode(env, policy, int(s), target=t).steps for t in range(3)] for s in seeds]
    )


def test_a_high_view_shows_which_same_colour_object_is_the_cube(level_bank) -> None:
    """The centre high view's pixels tell the cube from its look-alike by size, and ``bayes``
    credits exactly that: after that view it knows the target's cell (colour only, it would
    still hold two candidates)."""
    name, bank = level_bank
    config = bank.config
    if not config.high_grid:
        pytest.skip("no high poses")
    centre = config.num_cells + config.high_grid**2 // 2
    reader = ViewReader(config)
    for s, seed in enumerate(bank.seeds):
        scene = sample_scene(int(seed), config)
        cells = object_cells(scene, config)
        for target in range(3):
            reader.reset(target, bank.preferred[target])
            sizes = reader.cell_sizes(bank.images[s, centre], centre)
            assert len(sizes) == 2, (seed, target, sizes)  # the cube and its look-alike
            assert size_order(sizes, lookalike_shapes(config, target))[0] == cells[target]
            bayes = BayesSearch(config, lambda scene=scene: scene)  # type: ignore[misc]
            bayes.reset(target, bank.preferred[target])
            belief = observe(bayes.planners[target], bayes.belief, centre, bayes.facts)
            assert belief.located and bayes.facts.goal == cells[target], (seed, target)


def test_no_ideal_observer_rule_beats_bayes(level_bank) -> None:
    """On real renders, ``bayes``'s plan on perception read from the pixels (calibrated on
    these renders: the observer knows how the renderer draws each shape) and, with high
    poses, the size rule take at least as many steps as ``bayes``, every target colour."""
    name, bank = level_bank
    config = bank.config
    horizon = get_level(name).bayes_horizon
    env = ViewBankSearchEnv(bank)
    bayes = BayesSearch(config, privileged_scene(env), horizon)
    limit = _episodes(env, bayes)
    scenes = [sample_scene(int(s), config) for s in bank.seeds]
    fitted = calibrate(config, scenes, bank.images, bank.preferred)
    sighted = _episodes(env, SightedBayes(config, fitted, planners=bayes.planners))
    assert sighted.mean() >= limit.mean(), (name, sighted.tolist(), limit.tolist())
    if config.high_grid:
        assert (limit == 2).all()  # one look from above, then the target's cell
        assert _episodes(env, SizeRule(config)).mean() >= limit.mean()


def test_the_limits_are_the_regenerated_values() -> None:
    """Expected steps over the prior (docs/levels.md): zoom's is one look from above and one
    step to the cube, 2; the low-only levels keep theirs."""
    for name, value in (("paper", 2.96), ("lookalike", 2.96), ("zoom", 2.0)):
        planners = planners_by_target(LEVELS[name].config, LEVELS[name].bayes_horizon)
        for target in range(3):
            assert planners[target].expected_steps() == pytest.approx(value, abs=1e-9)
