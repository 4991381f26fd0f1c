"""How often the across-seed comparison rejects a true null: its size, by simulation.

    python benchmarks/seed_test_null.py --replications 2000 --seed 0

For every comparison against ``aif`` in the shipped test-split records (policy seed 0,
five training seeds of ``aif``), ``analysis.null_size.null_rejection_rate`` removes the
difference between the two agents, resamples the scenes and draws fresh seed effects of
the measured size, and counts how often each rule rejects at 0.05:
``analysis.seed_stats.two_way_difference`` (Welch-Satterthwaite's degrees of freedom, the
seeds' part with the per-episode noise the scenes' part already carries taken out) and the
earlier rule (the same statistic without that correction, on the smallest degrees of
freedom of its parts, ``min_dof_test``). A test of size 0.05 rejects about 5% of the time;
each rate's standard error is about sqrt(0.05 * 0.95 / replications) (0.005 at 2000).
"""

from __future__ import annotations

import argparse

from analysis.null_size import min_dof_test, null_rejection_rate, shipped_shares


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replications", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(
        "| level | agent | its seeds | seed share | P(p < 0.05): two_way_difference "
        "| earlier rule |"
    )
    print("|---|---|---:|---:|---:|---:|")
    for s in sorted(shipped_shares(), key=lambda s: s.seed_share):
        now = null_rejection_rate(s.reference, s.other, args.replications, args.seed)
        before = null_rejection_rate(
            s.reference, s.other, args.replications, args.seed, test=min_dof_test
        )
        note = " (runs aif's seed-0 checkpoint)" if s.shares_checkpoint else ""
        print(
            f"| {s.level} | {s.agent}{note} | {s.other_seeds} | {s.seed_share:.3f} "
            f"| {now:.3f} | {before:.3f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
