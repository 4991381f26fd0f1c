"""The comparison's multiple-comparison correction and equivalence test on analytic cases."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from analysis.stats import (
    holm,
    markdown_table,
    paired_against,
    seed_level_test,
    summarise,
    tost_p,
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
    assert tost_p(diff) == pytest.approx(max(lower, upper))
    assert tost_p(diff) < 0.05  # 300 scenes with SD 1 show a 0.1-step gap is within 0.5
    assert tost_p(diff[:10]) > 0.05  # 10 scenes do not
    assert tost_p(np.full(5, 1.0)) == 1.0 and tost_p(np.zeros(5)) == 0.0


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
    paired = paired_against(episodes, "aif").set_index("agent")
    raw = paired["wilcoxon_p"].to_numpy()
    np.testing.assert_allclose(paired["holm_p"], holm(raw))
    assert paired.loc["grid", "tost_p"] == 1.0  # always 3 steps worse: never within 0.5
    table = markdown_table(summarise(episodes, paper_level=False), paired.reset_index(), "caption")
    assert "| p (Holm) | TOST p (±0.5) |" in table
    grid_line = next(line for line in table.splitlines() if line.startswith("| grid |"))
    assert grid_line.rstrip().endswith(f"| {paired.loc['grid', 'holm_p']:.2g} | 1 |")


def test_the_seed_level_test_is_welchs_t_test_with_the_seeds_as_units() -> None:
    aif = np.array([2.39, 2.46, 3.59, 2.41, 2.50])
    ppo = np.array([4.61, 4.40, 4.90, 4.75])
    test = seed_level_test(aif, ppo, margin=0.5)
    assert test.mean_diff == pytest.approx(ppo.mean() - aif.mean())
    welch = stats.ttest_ind(ppo, aif, equal_var=False)
    assert test.p == pytest.approx(welch.pvalue)
    # TOST: the larger of the two one-sided Welch tests against -0.5 and +0.5
    lower = stats.ttest_ind(ppo + 0.5, aif, equal_var=False, alternative="greater").pvalue
    upper = stats.ttest_ind(ppo - 0.5, aif, equal_var=False, alternative="less").pvalue
    assert test.tost_p == pytest.approx(max(lower, upper))


def test_against_an_agent_with_one_seed_the_seed_level_test_is_one_sample() -> None:
    aif = np.array([2.39, 2.46, 3.59])
    heuristic = np.array([2.96])
    test = seed_level_test(aif, heuristic)
    assert test.mean_diff == pytest.approx(2.96 - aif.mean())
    assert test.p == pytest.approx(stats.ttest_1samp(aif, 2.96).pvalue)
    assert test.tost_p == pytest.approx(tost_p(2.96 - aif))
    # the sign follows "other minus reference" whichever side has one seed
    flipped = seed_level_test(heuristic, aif)
    assert flipped.mean_diff == pytest.approx(-test.mean_diff)
    assert flipped.p == pytest.approx(test.p)
    one_each = seed_level_test(np.array([3.0]), np.array([4.0]))
    assert one_each.mean_diff == 1.0 and np.isnan(one_each.p) and np.isnan(one_each.tost_p)
