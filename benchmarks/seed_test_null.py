"""How often the across-seed comparison rejects a true null: its size, by simulation.

    python benchmarks/seed_test_null.py --replications 4000 --seed 0

Each replication draws 300 scenes (difficulty N(3, 1.5) steps, shared by both agents), a
learned agent over k training seeds (a seed effect N(0, seed SD) plus per-episode noise
N(0, 1)) and an agent without training (one row, the same expected steps), and tests the
difference with ``analysis.stats.two_way_difference`` (the smallest degrees of freedom of
its variance's parts) and, beside it, with the same variance and Welch-Satterthwaite's
degrees of freedom (tried first, not adopted). A test of size 0.05 rejects about 5% of the
time; each rate's standard error is about sqrt(0.05 * 0.95 / replications).
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy import stats

from analysis.stats import two_way_difference


def satterthwaite_p(reference: np.ndarray, other: np.ndarray) -> float:
    """The same t statistic as ``two_way_difference`` with Welch-Satterthwaite's dof."""
    diff = other.mean() - reference.mean()
    parts = [
        (m.var(ddof=1) / len(m), len(m) - 1)
        for m in (reference.mean(1), other.mean(1), other.mean(0) - reference.mean(0))
        if len(m) > 1
    ]
    var = sum(v for v, _ in parts)
    dof = var**2 / sum(v**2 / d for v, d in parts if v > 0)
    return float(2 * stats.t.sf(abs(diff) / np.sqrt(var), dof))


def rates(
    seeds: int, seed_sd: float, replications: int, rng: np.random.Generator
) -> tuple[float, float]:
    """Shares of replications with p < 0.05: (the suite's test, Satterthwaite's)."""
    suite = satterthwaite = 0
    for _ in range(replications):
        scenes = rng.normal(3.0, 1.5, 300)
        noise = rng.normal(0.0, 1.0, (seeds, 300))
        learned = scenes + rng.normal(0.0, seed_sd, (seeds, 1)) + noise
        fixed = scenes[None, :] + rng.normal(0.0, 1.0, (1, 300))
        suite += two_way_difference(learned, fixed).p < 0.05
        satterthwaite += satterthwaite_p(learned, fixed) < 0.05
    return suite / replications, satterthwaite / replications


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replications", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    print("| training seeds | seed SD | P(p < 0.05): two_way_difference | Satterthwaite's dof |")
    print("|---:|---:|---:|---:|")
    for seed_sd in (0.5, 0.1, 0.0):
        for seeds in (3, 5):
            suite, satterthwaite = rates(seeds, seed_sd, args.replications, rng)
            print(f"| {seeds} | {seed_sd} | {suite:.3f} | {satterthwaite:.3f} |")


if __name__ == "__main__":
    main()
