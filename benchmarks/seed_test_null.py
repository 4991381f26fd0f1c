"""How often the across-seed comparison rejects a true null: its size, by simulation.

    python benchmarks/seed_test_null.py --replications 2000 --seed 0

Each replication draws 300 scenes (difficulty N(3, 1.5) steps, shared by both agents), a
learned agent over k training seeds (a seed effect N(0, seed SD) plus per-episode noise
N(0, 1)) and an agent without training (one row, the same expected steps), and tests the
difference with ``analysis.stats.two_way_difference``. A test of size 0.05 rejects about
5% of the time and its 95% interval covers 0 about 95% of the time.
"""

from __future__ import annotations

import argparse

import numpy as np

from analysis.stats import two_way_difference


def rates(
    seeds: int, seed_sd: float, replications: int, rng: np.random.Generator
) -> tuple[float, float]:
    """(share of replications with p < 0.05, share whose 95% interval covers 0)."""
    rejected = covered = 0
    for _ in range(replications):
        scenes = rng.normal(3.0, 1.5, 300)
        learned = scenes + rng.normal(0.0, seed_sd, (seeds, 1)) + rng.normal(0.0, 1.0, (seeds, 300))
        fixed = scenes[None, :] + rng.normal(0.0, 1.0, (1, 300))
        test = two_way_difference(learned, fixed)
        rejected += test.p < 0.05
        covered += test.ci_low <= 0 <= test.ci_high
    return rejected / replications, covered / replications


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replications", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    print("| training seeds | seed SD | P(p < 0.05) | 95% interval covers 0 |")
    print("|---:|---:|---:|---:|")
    for seed_sd in (0.5, 0.1, 0.0):
        for seeds in (3, 5):
            reject, cover = rates(seeds, seed_sd, args.replications, rng)
            print(f"| {seeds} | {seed_sd} | {reject:.3f} | {cover:.3f} |")


if __name__ == "__main__":
    main()
