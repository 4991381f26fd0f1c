"""The exact solver of ``baselines.bayes_cover`` against brute force and the general recursion.

Its bound and dominance rule only skip poses that cannot be strictly better; a wrong bound
or a wrong dominance test makes it return a larger ``W`` than exhaustive search on some set
of footprints, and a wrong immediate cost breaks the agreement with ``BayesPlanner``'s
general recursion (which knows nothing of the solver).
"""

from __future__ import annotations

import random
from functools import cache

import pytest

from baselines.bayes import BayesPlanner, same_colour_lookalikes
from baselines.bayes_cover import CoverValues
from envs.levels import LEVELS


def brute_force(masks: list[int], num_cells: int, unseen: int) -> int:
    """``W(unseen)`` by exhaustive recursion over every pose that shows something."""
    own = [(1 << p) if p < num_cells else 0 for p in range(len(masks))]

    @cache
    def w(u: int) -> int:
        if not u:
            return 0
        return min(
            u.bit_count() + (m & u).bit_count() - (1 if own[p] & u else 0) + w(u & ~m)
            for p, m in enumerate(masks)
            if m & u
        )

    return w(unseen)


@pytest.mark.parametrize("trial", range(40))
def test_branch_and_bound_is_exhaustive_search(trial: int) -> None:
    rng = random.Random(trial)
    cells = rng.randint(4, 10)
    low = [
        ((1 << c) | sum(1 << d for d in range(cells) if rng.random() < 0.3)) for c in range(cells)
    ]
    high = [
        sum(1 << d for d in range(cells) if rng.random() < 0.6) | 1
        for _ in range(rng.randint(0, 3))
    ]
    masks = low + high
    solver = CoverValues(masks, cells)
    for _ in range(5):
        unseen = rng.randrange(1, 1 << cells)
        assert solver.weighted(unseen) == brute_force(masks, cells, unseen), (masks, unseen)
        assert solver.lower_bound(unseen) <= solver.weighted(unseen)


@pytest.mark.parametrize("name", ["paper", "lookalike", "zoom"])
def test_it_agrees_with_the_general_recursion(name: str) -> None:
    """Every pose's Q on random beliefs, against the recursion over ``(U, K, j)``."""
    config = LEVELS[name].config
    exact = BayesPlanner(config, same_colour_lookalikes(config, 0))
    general = BayesPlanner(config, same_colour_lookalikes(config, 0))
    general.cover = None  # the memoised recursion of baselines.bayes
    rng = random.Random(7)
    for _ in range(30):
        unseen = sum(1 << c for c in range(config.num_cells) if rng.random() < 0.6) or 1
        resolved = rng.randint(0, exact.m - 1)
        ours = dict(exact.q_values(unseen, 0, resolved, 0))
        theirs = dict(general.q_values(unseen, 0, resolved, 0))
        assert ours.keys() == theirs.keys()
        assert ours == pytest.approx(theirs, abs=1e-12)


def test_the_large_level_is_solved_exactly() -> None:
    """The 7 x 7 level's prior: 210 / 49 steps, which ``bayes``'s depth-2 plan also reaches."""
    config = LEVELS["large"].config
    planner = BayesPlanner(config, same_colour_lookalikes(config, 0))
    assert planner.cover is not None
    assert planner.cover.weighted((1 << config.num_cells) - 1) == 210
    depth_two = BayesPlanner(config, same_colour_lookalikes(config, 0), horizon=2)
    assert depth_two.expected_steps() == pytest.approx(210 / 49, abs=1e-12)
