"""``bayes``: the limit of a level. Perfect perception and the Bayes-optimal search policy.

The agent is privileged: it reads the scene, and sees in each view exactly what the
camera's footprint shows (``envs.scene.footprints``): which object stands on each cell
in view, from a low pose and from a high one alike. Over the level's prior (objects on
distinct uniform cells) it then plans optimally.

**What a view shows** was measured on real renders (``benchmarks/limit_check.py``,
docs/levels.md "What a view shows"). A high view on ``zoom`` (16 x 16 px) blurs shape but
not size: in the centre high view each blob's target-colour mass tells the cube from its
same-colour look-alike (the red sphere is smaller, the blue tile larger, the green
cylinder smaller but close: 1 of 70 dev and validation pairs misjudged after allowing for
the blob's place in the view). So a high view shows which object is the cube, as a low
view does, and one look from the centre high pose locates the target: the limit is 2
steps. Where the green pair is misjudged the limit is optimistic (a lower bound still).
``high_shows_shape=False`` is the earlier model, colour only from above (2.50 on
``zoom``), which an ideal observer of the pixels beats; it is kept to measure that gap.
A low view's neighbours are cut by the image border but show their shape (visible area
and outline): a rule reading the pixels comes within 0.02-0.03 steps of this limit. The
blue tile two cells away shows a corner in some low views, which is not credited: even
its cell known from the start would be worth 0.053 steps for a blue target (0.018 over
the colours), below the noise of 300 scenes.

**Belief.** What matters for the target's cell is summarised by three numbers:
``U`` the cells not yet seen at all, ``K`` the cells seen colour only (from above, with
``high_shows_shape=False``; always empty otherwise) holding an object of the target's
colour, not yet resolved, and ``j`` the same-colour look-alikes already resolved. With
``m`` objects of the target's colour in the scene (the target and its look-alikes),
``n = |K|`` and ``r = m - n - j`` of them still in ``U``, exchangeability gives
``P(target = k) = 1 / (n + r)`` for every ``k`` in ``K`` and
``P(target = u) = (r / |U|) / (n + r)`` for every ``u`` in ``U``.

**Policy.** ``V(U, K, j)``, the expected steps still to take, satisfies
``V = min_p [1 + P(found off the goal | p) + sum_o P(o | p) V(next(o))]`` over poses ``p``
and the outcomes ``o`` of looking from ``p`` (a step that finds the target away from
its goal pose costs one more step). ``horizon=None`` solves it exactly: where no view is
colour-only (every level as shipped) by the branch and bound of ``baselines.bayes_cover``
(the 7 x 7 level's prior in under a second), otherwise by memoised recursion. A number
limits the lookahead instead, with the greedy policy's value (a one-step lookahead) at
the leaves; its gap to exact is ``benchmarks/bayes_gap.py``'s.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from functools import cache, lru_cache
from itertools import combinations
from math import comb
from types import MappingProxyType
from typing import NamedTuple

import numpy as np

from baselines.bayes_cover import CoverValues
from envs.config import SearchConfig
from envs.scene import SceneSpec, footprints, goal_indices, object_colours


def _bits(mask: int) -> Iterator[int]:
    while mask:
        low = mask & -mask
        yield low.bit_length() - 1
        mask ^= low


def _hypergeom(population: int, drawn: int, successes: int, k: int) -> float:
    """P(k successes among ``drawn`` cells of ``population`` holding ``successes``)."""
    if k < 0 or k > drawn or k > successes or successes - k > population - drawn:
        return 0.0
    return comb(successes, k) * comb(population - successes, drawn - k) / comb(population, drawn)


class BayesPlanner:
    """Expected steps-to-goal of the Bayes-optimal search, and its choices (see module doc)."""

    def __init__(
        self,
        config: SearchConfig,
        same_colour: int,
        horizon: int | None = None,
        high_shows_shape: bool = True,
    ):
        self.config = config
        self.m = 1 + same_colour
        """Objects of the target's colour: the target and its same-colour look-alikes."""
        self.horizon = horizon
        self.high_shows_shape = high_shows_shape
        """Whether a high view shows which object is the cube (measured: it does on zoom)
        or colour only (the earlier model)."""
        self.num_cells = config.num_cells
        self.masks = [
            int(sum(1 << int(c) for c in np.flatnonzero(row))) for row in footprints(config)
        ]
        self.cover = (
            CoverValues(self.masks, self.num_cells)
            if horizon is None and high_shows_shape
            else None
        )
        """The exact solver where no view is colour-only (``baselines.bayes_cover``): the
        belief is then the unseen cells alone, and branch and bound solves even ``large``."""
        self.value = lru_cache(maxsize=None)(self._value)
        self._greedy = lru_cache(maxsize=None)(self._greedy_value)

    # ------------------------------------------------------------------ the recursion
    def _value(self, unseen: int, known: int, resolved: int, depth: int = 0) -> float:
        if self.cover is not None:
            return self.cover.value(unseen)  # ``known`` is empty: no view is colour-only
        if self.horizon is not None and depth >= self.horizon:
            return self._greedy(unseen, known, resolved)
        return min(q for _, q in self.q_values(unseen, known, resolved, depth))

    def _greedy_value(self, unseen: int, known: int, resolved: int) -> float:
        """The value of acting greedily: one-step lookahead with a crude continuation."""
        pose = min(
            self.q_values(unseen, known, resolved, 0, leaf=True), key=lambda pq: (pq[1], pq[0])
        )[0]
        return self._q(pose, unseen, known, resolved, follow=self._greedy)

    def q_values(
        self, unseen: int, known: int, resolved: int, depth: int, leaf: bool = False
    ) -> list[tuple[int, float]]:
        """(pose, Q) for every pose that can tell something (the others are dominated)."""
        if self.cover is not None and not leaf:
            cover = self.cover
            return [(p, cover.q_value(unseen, p)) for p, m in enumerate(self.masks) if m & unseen]
        out = []
        # exact values do not depend on the depth: one memo entry per state, not per depth
        below = 0 if self.horizon is None else depth + 1
        for pose, mask in enumerate(self.masks):
            informative = mask & unseen if self.colour_only(pose) else mask & (unseen | known)
            if not informative:
                continue
            follow = self._leaf if leaf else (lambda u, k, j: self.value(u, k, j, below))
            out.append((pose, self._q(pose, unseen, known, resolved, follow)))
        return out

    def colour_only(self, pose: int) -> bool:
        """Whether the view from ``pose`` shows colour but not which object is the cube."""
        return pose >= self.num_cells and not self.high_shows_shape

    def _leaf(self, unseen: int, known: int, resolved: int) -> float:
        """A rough cost-to-go used only to rank poses for the greedy policy: one step per
        nine candidate cells (a low view's footprint), plus the step to the goal."""
        return 1.0 + (unseen | known).bit_count() / 9

    def _q(
        self,
        pose: int,
        unseen: int,
        known: int,
        resolved: int,
        follow: Callable[[int, int, int], float],
    ) -> float:
        u, n = unseen.bit_count(), known.bit_count()
        r = self.m - n - resolved
        z = n + r
        p_known, p_unseen = 1.0 / z, (r / u / z if u else 0.0)
        mask = self.masks[pose]
        if self.colour_only(pose):  # which unseen cells hold the colour, not which is the cube
            return 1.0 + self._after_high_view(mask & unseen, unseen, known, resolved, r, follow)
        # a view that shows each object: a high pose is never the goal, so ``c != pose``
        # holds for every cell it shows and finding the target there costs the step to it
        seen_k, seen_u = mask & known, mask & unseen
        off_goal = sum(p_known for c in _bits(seen_k) if c != pose) + sum(
            p_unseen for c in _bits(seen_u) if c != pose
        )
        nk, nu = seen_k.bit_count(), seen_u.bit_count()
        rest_u, rest_k = unseen & ~mask, known & ~mask
        expected = 0.0
        for weight, population, left in (
            ((n - nk) * p_known, u, r),  # target among the known cells out of view
            ((u - nu) * p_unseen, u - 1, r - 1),  # target among the unseen cells out of view
        ):
            if weight <= 0:
                continue
            for t in range(0, min(nu, max(left, 0)) + 1):
                p_t = _hypergeom(population, nu, left, t)
                if p_t > 0:
                    expected += weight * p_t * follow(rest_u, rest_k, resolved + nk + t)
        return 1.0 + off_goal + expected

    def _after_high_view(
        self,
        view: int,
        unseen: int,
        known: int,
        resolved: int,
        r: int,
        follow: Callable[[int, int, int], float],
    ) -> float:
        """Expected cost-to-go after a high view; ``r``: same-coloured objects still unseen."""
        u, f = unseen.bit_count(), view.bit_count()
        cells = list(_bits(view))
        total = 0.0
        for s in range(0, min(f, r) + 1):
            each = comb(u - f, r - s) / comb(u, r)  # one particular set of s cells
            if each == 0:
                continue
            for chosen in combinations(cells, s):
                hit = sum(1 << c for c in chosen)
                total += each * follow(unseen & ~view, known | hit, resolved)
        return total

    # ------------------------------------------------------------------ the policy
    def best_pose(self, unseen: int, known: int, resolved: int) -> int:
        """The pose the Bayes-optimal policy looks from next (ties: lowest index)."""
        scored = self.q_values(unseen, known, resolved, 0)
        return min(scored, key=lambda pq: (round(pq[1], 12), pq[0]))[0]

    def expected_steps(self) -> float:
        """Mean steps-to-goal over the level's prior (nothing seen yet)."""
        return self.value((1 << self.num_cells) - 1, 0, 0)


class Belief(NamedTuple):
    """The perfect-perception belief of the module doc after some views (cell bitmasks)."""

    unseen: int
    """``U``: cells not yet seen at all."""
    known: int
    """``K``: cells seen colour only, holding an object of the target's colour."""
    resolved: int
    """``j``: same-colour look-alikes already told apart from the target."""
    located: bool
    """The target has been in view: its goal pose is known."""


class SceneFacts(NamedTuple):
    """What perfect perception reads off one scene for one target."""

    goal: int
    """The target's goal pose (= its cell)."""
    same_colour: frozenset[int]
    """Cells of the target's same-colour look-alikes."""


def scene_facts(scene: SceneSpec, config: SearchConfig, target: int) -> SceneFacts:
    """The goal and the look-alike cells of ``target`` in ``scene``."""
    cells = object_cells(scene, config)
    colours = object_colours(config)
    lookalikes = frozenset(
        int(cells[k]) for k, c in enumerate(colours) if c == colours[target] and k != target
    )
    return SceneFacts(int(scene.goal_index[target]), lookalikes)


def prior_belief(config: SearchConfig) -> Belief:
    """Nothing seen yet."""
    return Belief((1 << config.num_cells) - 1, 0, 0, False)


def observe(planner: BayesPlanner, belief: Belief, pose: int, facts: SceneFacts) -> Belief:
    """The belief after the view from ``pose`` of the scene ``facts`` describe."""
    if belief.located:
        return belief
    mask = planner.masks[pose]
    unseen, known, resolved = belief.unseen, belief.known, belief.resolved
    if planner.colour_only(pose):  # the same-colour objects in view, not which is which
        hits = {c for c in _bits(mask & unseen) if c in facts.same_colour or c == facts.goal}
        return Belief(unseen & ~mask, known | sum(1 << c for c in hits), resolved, False)
    if mask >> facts.goal & 1:
        return belief._replace(located=True)
    seen = mask & (unseen | known)
    resolved += sum(1 for c in _bits(seen) if c in facts.same_colour)
    return Belief(unseen & ~mask, known & ~mask, resolved, False)


def decision_gap(planner: BayesPlanner, belief: Belief, pose: int, goal: int) -> float:
    """``Q*(b, a) - V*(b)`` of looking from ``pose`` under ``belief``: the expected steps the
    choice adds to the optimal plan's (0 for an optimal choice, never negative when the
    planner is exact; with a ``horizon`` both are its depth-limited estimates).

    Once the target is located the optimal choice is its goal (V = 1) and any other pose
    costs exactly one step more; a pose that shows nothing new costs one step and leaves
    the belief as it was (Q = 1 + V)."""
    if belief.located:
        return 0.0 if pose == goal else 1.0
    scored = dict(planner.q_values(belief.unseen, belief.known, belief.resolved, 0))
    best = min(scored.values())  # = planner.value(...), without scoring every pose twice
    q = scored.get(pose, 1.0 + best)
    return q - best


def decision_gaps(
    planner: BayesPlanner, facts: SceneFacts, poses: Sequence[int], config: SearchConfig
) -> list[float]:
    """The gap of each decision of an episode that looked from ``poses`` in order: the
    belief before each is the perfect-perception belief after the views before it. Their
    sum is the episode's expected regret: its expected steps above the optimum, given its
    choices, without the luck of where the target turned out to be."""
    beliefs = replay_beliefs(planner, facts, poses, config)[:-1]
    return [
        decision_gap(planner, b, int(pose), facts.goal)
        for b, pose in zip(beliefs, poses, strict=True)
    ]


def replay_beliefs(
    planner: BayesPlanner, facts: SceneFacts, poses: Sequence[int], config: SearchConfig
) -> list[Belief]:
    """The perfect-perception beliefs of an episode that looked from ``poses`` in order:
    the prior, then the belief after each view (``len(poses) + 1`` of them). Belief ``i``
    is what decision ``i`` knew; every per-decision score replays an episode through it."""
    beliefs = [prior_belief(config)]
    for pose in poses:
        beliefs.append(observe(planner, beliefs[-1], int(pose), facts))
    return beliefs


class BayesSearch:
    """The ``bayes`` agent: privileged perfect perception, Bayes-optimal plan (``Policy``)."""

    name = "bayes"

    def __init__(
        self,
        config: SearchConfig,
        scene_of_episode: Callable[[], SceneSpec],
        horizon: int | None = None,
        high_shows_shape: bool = True,
    ) -> None:
        self.config = config
        self._scene_of_episode = scene_of_episode
        self.planners = planners_by_target(config, horizon, high_shows_shape)
        self.target = 0

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self.target = int(target)
        self.facts = scene_facts(self._scene_of_episode(), self.config, self.target)
        self.belief = prior_belief(self.config)

    def act(self, obs: dict[str, np.ndarray]) -> int:
        pose = int(obs["pose_index"])
        planner = self.planners[self.target]
        if pose < self.config.num_poses:
            self.belief = observe(planner, self.belief, pose, self.facts)
        if self.belief.located:
            return self.facts.goal
        return planner.best_pose(self.belief.unseen, self.belief.known, self.belief.resolved)


@cache
def planners_by_target(
    config: SearchConfig, horizon: int | None = None, high_shows_shape: bool = True
) -> Mapping[int, BayesPlanner]:
    """The planner of each target colour, shared by every agent of this process with these
    arguments; colours with as many same-colour look-alikes share one (the same search
    problem). Its values depend on nothing else, so each is computed once (zoom's exact
    values take seconds; the golden replays, a comparison and the tests build many agents)."""
    by_count = {
        k: BayesPlanner(config, k, horizon, high_shows_shape)
        for k in {same_colour_lookalikes(config, target) for target in range(3)}
    }
    return MappingProxyType(
        {target: by_count[same_colour_lookalikes(config, target)] for target in range(3)}
    )


def same_colour_lookalikes(config: SearchConfig, target: int) -> int:
    """How many look-alikes share target ``target``'s colour (other shapes)."""
    colours = object_colours(config)
    return sum(1 for k, c in enumerate(colours) if c == colours[target] and k != target)


def object_cells(scene: SceneSpec, config: SearchConfig) -> np.ndarray:
    """The cell each object stands on: the three targets, then the distractors."""
    xyz = np.concatenate([scene.cube_xyz, scene.distractor_xyz])
    return goal_indices(xyz[:, :2], config)


def privileged_scene(env: object) -> Callable[[], SceneSpec]:
    """Read the current episode's scene from a live or view-bank environment."""
    from envs.scene import sample_scene

    base = env.unwrapped  # type: ignore[attr-defined]

    def scene() -> SceneSpec:
        specs = getattr(base, "scene_specs", None)
        if specs is not None and specs[0] is not None:
            return specs[0]
        return sample_scene(int(base.bank.seeds[base._scene]), base.search_config)

    return scene
