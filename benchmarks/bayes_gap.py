"""The ``bayes`` limit of every level, and the gap of its depth-limited approximation.

    .venv/bin/python benchmarks/bayes_gap.py

Prints each level's expected steps-to-goal under the Bayes-optimal policy with perfect
perception (over the level's prior, target red; the other colours are symmetric), exact
on every level (the 7 x 7 one by ``baselines.bayes_cover``'s branch and bound), and the
depth-limited expectimax at horizons 0-2 on the paper level and 0-3 on the 7 x 7 level,
at horizons 0-1 on lookalike and zoom (each against the exact value);
on zoom also the earlier model, a high view showing colour only ("exact colour").
"""

from __future__ import annotations

import time

from baselines.bayes import BayesPlanner, same_colour_lookalikes
from envs.levels import LEVELS


def value(
    level: str, horizon: int | None, high_shows_shape: bool = True
) -> tuple[float, float, int]:
    config = LEVELS[level].config
    t0 = time.perf_counter()
    planner = BayesPlanner(config, same_colour_lookalikes(config, 0), horizon, high_shows_shape)
    steps = planner.expected_steps()
    return steps, time.perf_counter() - t0, planner.value.cache_info().currsize


def main() -> None:
    print(f"{'level':>10} {'horizon':>14} {'expected steps':>15} {'time_s':>8} {'states':>8}")
    rows = [(name, None, True) for name in ("paper", "lookalike", "zoom", "large")]
    rows += [("zoom", None, False)]  # the earlier model: a high view shows colour only
    rows += [("paper", h, True) for h in (0, 1, 2)] + [("large", h, True) for h in (0, 1, 2, 3)]
    # the one-step horizon of aif's EFE, against exact where exact is known
    rows += [(level, h, True) for level in ("lookalike", "zoom") for h in (0, 1)]
    for level, horizon, shape in rows:
        steps, seconds, states = value(level, horizon, shape)
        label = ("exact" if horizon is None else str(horizon)) + ("" if shape else " colour")
        print(f"{level:>10} {label:>14} {steps:>15.4f} {seconds:>8.1f} {states:>8}")


if __name__ == "__main__":
    main()
