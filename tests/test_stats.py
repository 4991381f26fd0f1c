"""The comparison's multiple-comparison correction and equivalence test on analytic cases."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from analysis.null_size import min_dof_test, null_rejection_rate, shipped_shares
from analysis.seed_stats import two_way_difference
from analysis.stats import (
    equivalent,
    holm,
    markdown_table,
    paired_against,
    summarise,
    tost_p,
    tost_power,
)


def test_holm_matches_the_step_down_by_hand() -> None:
    # sorted: 0.005 x4 = 0.02, 0.01 x3 = 0.03, 0.03 x2 = 0.06, 0.04 x1 = 0.04 -> 0.06 (monotone)
    adjusted = holm(np.array([0.01, 0.04, 0.03, 0.005, np.nan]))
    np.testing.assert_allclose(adjusted[:4], [0.03, 0.06, 0.06, 0.02])
    assert np.isnan(adjusted[4])
    assert holm(np.array([0.6, 0.9]))[1] == 1.0  # capped at 1


def test_tost_is_the_larger_one_sided_t_test() -> None:
    rng = np.random.default_rng(0)
    diff = rng.normal(0.1, 1.0, 300)
    lower = stats.ttest_1samp(diff, -0.5, alternative="greater").pvalue
    upper = stats.ttest_1samp(diff, 0.5, alternative="less").pvalue
    assert tost_p(diff, 0.5) == pytest.approx(max(lower, upper))
    assert tost_p(diff, 0.5) < 0.05  # 300 scenes with SD 1 show a 0.1-step gap is within 0.5
    assert tost_p(diff[:10], 0.5) > 0.05  # 10 scenes do not
    assert tost_p(np.full(5, 1.0), 0.5) == 1.0 and tost_p(np.zeros(5), 0.5) == 0.0


def test_tost_power_matches_a_simulation_and_gates_the_claim() -> None:
    """The power of a TOST of two agents of equal means, by its formula and by counting
    how often a simulated TOST says equivalent; no claim below 0.8 power."""
    rng = np.random.default_rng(4)
    n, sd, margin = 300, 1.5, 0.2
    power = tost_power(margin, sd / np.sqrt(n), n - 1)
    hits = np.mean([tost_p(rng.normal(0.0, sd, n), margin) < 0.05 for _ in range(2000)])
    assert power == pytest.approx(hits, abs=0.03)
    assert 0.3 < power < 0.9  # a case where it matters
    assert tost_power(margin, 1.0, 10) == 0.0 and np.isnan(tost_power(margin, float("nan"), 10))
    assert tost_power(margin, 0.0, 10) == 1.0  # nothing varies: the exact test cannot miss
    assert equivalent(0.01, 0.85) and not equivalent(0.01, 0.79) and not equivalent(0.06, 0.99)


def test_the_table_carries_holm_and_tost_columns() -> None:
    scenes = np.arange(40)
    rng = np.random.default_rng(1)
    ref = rng.integers(2, 6, 40)
    rows = [dict(agent="aif", scene_seed=s, steps=int(v)) for s, v in zip(scenes, ref, strict=True)]
    rows += [
        dict(agent="grid", scene_seed=s, steps=int(v) + 3) for s, v in zip(scenes, ref, strict=True)
    ]
    rows += [
        dict(agent="random", scene_seed=s, steps=int(v) + int(s % 2))
        for s, v in zip(scenes, ref, strict=True)
    ]
    episodes = pd.DataFrame(rows).assign(success=True, travel_m=0.0)
    paired = paired_against(episodes, "aif", margin=0.5).set_index("agent")
    raw = paired["wilcoxon_p"].to_numpy()
    np.testing.assert_allclose(paired["holm_p"], holm(raw))
    np.testing.assert_allclose(paired["tost_holm_p"], holm(paired["tost_p"].to_numpy()))
    assert paired.loc["grid", "tost_p"] == 1.0  # always 3 steps worse: never within 0.5
    table = markdown_table(summarise(episodes, paper_level=False), paired.reset_index(), "caption")
    assert "| p (Holm) | TOST within ±0.50: p (Holm), power |" in table
    grid_line = next(line for line in table.splitlines() if line.startswith("| grid |"))
    # always 3 steps worse: exact, so full power, and never equivalent
    assert grid_line.rstrip().endswith(f"| {paired.loc['grid', 'holm_p']:.2g} | 1, power 1.00 |")
    random_line = next(line for line in table.splitlines() if line.startswith("| random |"))
    power = paired.loc["random", "tost_power"]
    assert 0 < power < 1 and f", power {power:.2f}" in random_line


def test_the_two_way_difference_reduces_to_the_classic_tests() -> None:
    """Without seeds it is the paired t-test over scenes; without scene-to-scene variation
    a t-test on the seed means: one-sample against an agent with one row, Welch's test
    (with Welch-Satterthwaite's degrees of freedom) between two seeded agents."""
    rng = np.random.default_rng(2)
    ref, other = rng.normal(3, 1, size=(1, 300)), rng.normal(3.2, 1, size=(1, 300))
    test = two_way_difference(ref, other, 0.5)
    paired = stats.ttest_rel(other[0], ref[0])
    assert test.p == pytest.approx(paired.pvalue) and test.dof == pytest.approx(299)
    assert test.tost_p == pytest.approx(tost_p(other[0] - ref[0], 0.5))
    aif_seeds = np.array([2.39, 2.46, 3.59, 2.41, 2.50])
    ppo_seeds = np.array([4.61, 4.40, 4.90, 4.75])
    flat = two_way_difference(
        np.repeat(aif_seeds[:, None], 300, axis=1), np.repeat(ppo_seeds[:, None], 300, axis=1), 0.5
    )
    welch = stats.ttest_ind(ppo_seeds, aif_seeds, equal_var=False)
    assert flat.p == pytest.approx(welch.pvalue)
    assert flat.dof == pytest.approx(float(welch.df))
    assert flat.mean_diff == pytest.approx(ppo_seeds.mean() - aif_seeds.mean())
    one = two_way_difference(
        np.repeat(aif_seeds[:, None], 300, axis=1), np.full((1, 300), 2.96), 0.5
    )
    assert one.p == pytest.approx(stats.ttest_1samp(aif_seeds, 2.96).pvalue)
    assert one.dof == pytest.approx(4)
    low, high = stats.t.interval(0.95, 4, loc=2.96 - aif_seeds.mean(), scale=stats.sem(aif_seeds))
    assert [one.ci_low, one.ci_high] == pytest.approx([low, high])
    # TOST with seeds: the larger one-sided p against ±0.5 on the same t reference
    se = stats.sem(aif_seeds)
    d = 2.96 - aif_seeds.mean()
    expected = max(stats.t.sf((d + 0.5) / se, 4), stats.t.cdf((d - 0.5) / se, 4))
    assert one.tost_p == pytest.approx(expected)
    nothing = two_way_difference(np.array([[3.0]]), np.array([[4.0]]), 0.5)
    assert nothing.mean_diff == 1 and np.isnan(nothing.p) and np.isnan(nothing.ci_low)


def test_the_seeds_part_leaves_out_the_noise_the_scenes_part_carries() -> None:
    """Seeds that differ only by per-episode noise: their seed means vary by that noise,
    which the per-scene differences already count; the test counts it once, so its SE is
    the paired t-test's on the seed-averaged steps (up to the moment estimate's floor)."""
    rng = np.random.default_rng(5)
    scenes = rng.normal(3, 1.5, 300)
    learned = scenes + rng.normal(0, 1, (5, 300))  # no seed effect at all
    fixed = scenes[None, :] + rng.normal(0, 1, (1, 300))
    test = two_way_difference(learned, fixed, 0.5)
    per_scene = fixed[0] - learned.mean(axis=0)
    scene_only = per_scene.std(ddof=1) / np.sqrt(300)
    assert test.se == pytest.approx(scene_only, rel=0.05)
    assert min_dof_test(learned, fixed, 0.5).se > 1.05 * test.se  # the old rule counted it twice


@pytest.fixture(scope="module")
def shipped() -> list:
    """Every shipped comparison against aif on the test split whose agent does not run
    aif's own seed-0 checkpoint (the test assumes independent agents)."""
    shares = [s for s in shipped_shares() if not s.shares_checkpoint]
    assert len(shares) >= 30 and {s.reference_seeds for s in shares} == {5}
    return sorted(shares, key=lambda s: s.seed_share)


def test_the_two_way_difference_holds_its_size_over_the_shipped_variance_shares(
    shipped: list,
) -> None:
    """Issue #46: under a true null built from the shipped records (the agents' difference
    removed, scenes resampled, fresh seed effects of the measured size), the test rejects
    at 0.05 between 3% and 7% of the time, at 5 seeds, at the smallest, middle and largest
    seed-to-scene variance share the tables meet, and where both agents have 5 seeds.
    The earlier rule (smallest degrees of freedom, noise counted twice) fails it."""
    both = [s for s in shipped if s.other_seeds > 1]
    chosen = [shipped[0], shipped[len(shipped) // 2], shipped[-1], both[0], both[-1]]
    # the range is covered: the largest share is 0.86 (zoom's ppo-lstm against aif) since
    # the selection rule withdrew zoom's stuck aif seed, whose comparisons passed 0.9
    assert chosen[0].seed_share < 0.01 and chosen[2].seed_share > 0.8
    rates = {
        f"{s.level}/{s.agent} ({s.seed_share:.3f})": null_rejection_rate(
            s.reference, s.other, replications=2000, seed=1
        )
        for s in chosen
    }
    assert all(0.03 <= r <= 0.07 for r in rates.values()), rates
    old = null_rejection_rate(
        chosen[0].reference, chosen[0].other, replications=1000, seed=1, test=min_dof_test
    )
    assert old < 0.03  # what the earlier rule did where the scenes' part dominates


def test_the_two_way_difference_of_a_constant_shift_is_exact() -> None:
    steps = np.random.default_rng(2).integers(1, 30, size=(1, 300)).astype(float)
    test = two_way_difference(steps, steps + 1, 0.5)
    assert [test.mean_diff, test.ci_low, test.ci_high] == pytest.approx([1, 1, 1])
    assert test.p == 0.0 and test.tost_p == 1.0
    same = two_way_difference(steps, steps.copy(), 0.5)
    assert same.mean_diff == 0 and same.p == 1.0 and same.tost_p == 0.0


def test_the_two_way_difference_counts_the_spread_of_training_seeds() -> None:
    """Seed means 2.4 2.5 3.6 against a fixed 2.96 (zoom's aif against heuristic-template):
    a scene-level test on the seed-averaged steps finds 0.15 steps for certain, but a new
    training run can land on either side, and the test over seeds and scenes says so."""
    rng = np.random.default_rng(3)
    scenes = rng.normal(0.0, 0.05, size=300)
    aif = np.array([[2.39], [2.46], [3.59]]) + scenes
    heuristic = np.full((1, 300), 2.96) + scenes
    test = two_way_difference(aif, heuristic, 0.5)
    assert test.mean_diff == pytest.approx(heuristic.mean() - aif.mean())
    assert test.ci_low < 0 < test.ci_high and test.p > 0.2 and test.dof == pytest.approx(2)
    fixed_seeds = stats.wilcoxon(heuristic[0] - aif.mean(axis=0)).pvalue
    assert fixed_seeds < 1e-6  # what holding the seeds fixed would have claimed


def test_the_two_way_difference_refuses_other_scenes() -> None:
    with pytest.raises(ValueError, match="scene counts differ"):
        two_way_difference(np.ones((2, 3)), np.ones((2, 4)), 0.5)
