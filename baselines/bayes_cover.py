"""Exact values of the perfect-perception search where every view shows which object is the cube.

When no view is colour-only (``BayesPlanner.high_shows_shape``, and always on the low-only
levels) the belief of ``baselines.bayes`` has ``K`` empty, and the target is uniform over
the unseen cells ``U``: ``P(target = u) = 1 / |U|`` (the resolved look-alikes do not enter).
A view from pose ``p`` then either finds the target, with probability
``|F_p ∩ U| / |U|`` (``F_p`` the pose's footprint), or leaves ``U \\ F_p``. Writing
``W(U) = |U| V(U)`` turns the Bellman equation of ``baselines.bayes`` into integers:

    W(∅) = 0,    W(U) = min_p [ |U| + |F_p ∩ U| - o_p(U) + W(U \\ F_p) ]

with ``o_p(U) = 1`` when ``p`` is a low pose over a cell of ``U`` (finding the target at its
own goal pose saves the step to it) and 0 otherwise: each cell costs the views until it is
seen, plus one unless it was seen from its own goal pose. The same plan's
``Q(U, p) = (|U| + |F_p ∩ U| - o_p(U) + W(U \\ F_p)) / |U|``.

The minimum is found by depth-first branch and bound with a memo of exact values per ``U``:

- **Bound.** A view shows at most ``c(U) = max_p |F_p ∩ U|`` new cells, and ``c`` never
  grows as ``U`` shrinks; at most one cell a view shows is its own. So the ``k``-th view's
  ``d_k <= c`` new cells cost at least ``(k + 1) d_k - 1``, and showing ``c`` cells a view
  (the last one the rest) is the least total: ``lower_bound``. A pose whose immediate cost
  plus the bound of what it leaves cannot beat the best found is not expanded.
- **Dominance.** Removing a cell from ``U`` lowers ``W`` by at least one (it cost at least
  one step), and ``W`` is monotone in ``U``; so for ``F_p ∩ U ⊆ F_q ∩ U``,
  ``Q(U, p) >= Q(U, q) + o_q(U) - o_p(U)``, and ``q`` dominates ``p`` unless only ``p`` is
  over its own unseen cell.

Both keep the value exact (they only skip poses that cannot be strictly better). On the
7 x 7 level the prior's value (210 / 49 = 4.2857 steps) takes under a second; the paper
level's is 74 / 25 = 2.96, as the general recursion gives (``tests/test_bayes_cover.py``
checks both against each other, and the solver against brute force).
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["CoverValues"]


class CoverValues:
    """``W(U)`` and ``Q(U, p)`` of the module doc for one set of footprints (bitmasks)."""

    def __init__(self, masks: Sequence[int], num_cells: int) -> None:
        self.masks = tuple(int(m) for m in masks)
        """Footprint of each pose: the cells its view shows."""
        self.own = tuple((1 << p) if p < num_cells else 0 for p in range(len(self.masks)))
        """Each pose's own cell (its goal), 0 for a high pose (never a goal)."""
        self._memo: dict[int, int] = {0: 0}

    def lower_bound(self, unseen: int) -> int:
        """A lower bound of ``W(unseen)`` (module doc, **Bound**)."""
        left = unseen.bit_count()
        if left == 0:
            return 0
        cap = max((m & unseen).bit_count() for m in self.masks)
        total, k = 0, 1
        while left > 0:
            shown = min(cap, left)
            total += (k + 1) * shown - 1
            left -= shown
            k += 1
        return total

    def immediate(self, unseen: int, pose: int) -> int:
        """``|U| + |F_p ∩ U| - o_p(U)``: the view's own share of ``W``."""
        seen = self.masks[pose] & unseen
        return unseen.bit_count() + seen.bit_count() - (1 if self.own[pose] & unseen else 0)

    def weighted(self, unseen: int) -> int:
        """``W(unseen)``: ``|U|`` times the expected steps still to take."""
        value = self._memo.get(unseen)
        if value is None:
            value = self._solve(unseen)
            self._memo[unseen] = value
        return value

    def q_weighted(self, unseen: int, pose: int) -> int:
        """``|U| Q(U, p)`` of looking from ``pose`` (one that shows nothing new included)."""
        return self.immediate(unseen, pose) + self.weighted(unseen & ~self.masks[pose])

    def value(self, unseen: int) -> float:
        """``V(U)``: expected steps still to take under the optimal plan."""
        return self.weighted(unseen) / unseen.bit_count() if unseen else 0.0

    def q_value(self, unseen: int, pose: int) -> float:
        """``Q(U, p)``: expected steps when looking from ``pose``, then planning optimally."""
        return self.q_weighted(unseen, pose) / unseen.bit_count()

    def candidates(self, unseen: int) -> list[int]:
        """Poses that show something new and no other pose dominates (module doc)."""
        shown = [(p, m & unseen) for p, m in enumerate(self.masks) if m & unseen]
        keep = []
        for p, s in shown:
            only_p_own = bool(self.own[p] & unseen)
            dominated = any(
                q != p
                and s & ~t == 0
                and (s != t or q < p)
                and not (only_p_own and not self.own[q] & unseen)
                for q, t in shown
            )
            if not dominated:
                keep.append(p)
        return keep

    def _solve(self, unseen: int) -> int:
        ranked = sorted(
            (
                self.immediate(unseen, p) + self.lower_bound(unseen & ~self.masks[p]),
                self.immediate(unseen, p),
                p,
            )
            for p in self.candidates(unseen)
        )
        best: int | None = None
        for bound, now, pose in ranked:
            if best is not None and bound >= best:
                break  # sorted by bound: no later pose can beat ``best`` either
            value = now + self.weighted(unseen & ~self.masks[pose])
            if best is None or value < best:
                best = value
        assert best is not None, "a non-empty set of unseen cells has a pose that shows one"
        return best
