"""The comparison's multiple-comparison correction and equivalence test on analytic cases."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from analysis.stats import holm, markdown_table, paired_against, summarise, tost_p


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
