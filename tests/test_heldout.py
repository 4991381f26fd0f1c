"""The held-out tables are a function of the shipped result records: rebuilt from them they
come out byte for byte, and a new sweep of one agent replaces only that agent's record."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.heldout import main, policy_seed_spread, with_records
from analysis.records import read_record
from tests.conftest import REPO_ROOT

RESULTS = REPO_ROOT / "docs/results"


def test_the_shipped_tables_rebuild_from_the_shipped_records(tmp_path: Path) -> None:
    main(["--records", str(RESULTS / "records"), "--out", str(tmp_path)])
    for name in ("heldout_summary.csv", "heldout_paired.csv", "heldout_policy_seeds.csv"):
        assert (tmp_path / name).read_bytes() == (RESULTS / name).read_bytes(), name
    shipped = sorted(p.name for p in (RESULTS / "records").glob("*.json"))
    assert sorted(p.name for p in (tmp_path / "records").glob("*.json")) == shipped
    for name in shipped:
        assert (tmp_path / "records" / name).read_bytes() == (
            RESULTS / "records" / name
        ).read_bytes(), name


def test_a_sweep_replaces_only_its_own_pairs_record(capsys) -> None:
    record = read_record(RESULTS / "records/paper__random.json")
    swept = record.frame().assign(training_seed=float("nan"), policy_seed=0)
    swept["steps"] = swept["steps"] + 1  # other episodes than recorded
    episodes, kept = with_records(swept, [RESULTS / "records"])
    assert ("paper", "random", 0) not in kept and ("paper", "grid", 0) in kept
    mine = episodes[
        (episodes["level"] == "paper")
        & (episodes["agent"] == "random")
        & (episodes["policy_seed"] == 0)
    ]
    assert len(mine) == len(swept) and (mine["steps"].to_numpy() == swept["steps"]).all()
    said = capsys.readouterr().out
    assert "random on paper (policy seed 0): the sweep's episodes replace its record" in said
    others = episodes[episodes["agent"] == "grid"]
    assert len(others) == 4 * 300 and set(others["commit"]) == {
        read_record(RESULTS / "records/paper__grid.json").commit
    }


def test_the_spread_across_policy_seeds_is_the_sd_of_the_seeds_means() -> None:
    steps = {0: [3, 4, 5], 1: [3, 3, 3], 2: [6, 4, 5]}
    rows = [
        dict(
            level="paper",
            agent="aif",
            policy_seed=k,
            scene_seed=30000 + i,
            steps=v,
            expected_regret=v / 10,
        )
        for k, values in steps.items()
        for i, v in enumerate(values)
    ]
    one_seed = dict(
        level="paper", agent="grid", policy_seed=0, scene_seed=30000, steps=9, expected_regret=1.0
    )
    spread = policy_seed_spread(pd.DataFrame([*rows, one_seed]))
    assert list(spread["agent"]) == ["aif"]  # one seed: no spread to report
    (row,) = spread.itertuples()
    means = [np.mean(v) for v in steps.values()]
    assert row.policy_seeds == "0 1 2" and row.scenes == 3
    assert row.steps_per_seed == "4.00 3.00 5.00"
    assert row.mean_steps == pytest.approx(np.mean(means))
    assert row.sd_steps_across_seeds == pytest.approx(np.std(means, ddof=1))
    assert row.sd_expected_regret_across_seeds == pytest.approx(np.std(means, ddof=1) / 10)
    with pytest.raises(ValueError, match="different scenes"):
        policy_seed_spread(pd.DataFrame(rows[:-1]))


def test_the_caption_names_the_levels_agents_without_test_rows(monkeypatch) -> None:
    """``not_run`` reads the registry: an agent of the level with no episodes is named (with
    its reason where one is known), an agent of another level is not, and a level whose
    agents all ran gets no sentence."""
    from analysis import heldout
    from analysis.agents import agents_for
    from analysis.heldout import not_run

    paper = agents_for("paper")
    every = pd.DataFrame({"agent": paper})
    assert not_run("paper", every) == ""
    sentence = not_run("paper", every[every["agent"] != "aif-explore"])
    assert sentence == " Not run on the test split: aif-explore."
    # aif-explore runs on the paper level only: never named on another level
    large = pd.DataFrame({"agent": [a for a in agents_for("large") if a != "grid"]})
    assert not_run("large", large) == " Not run on the test split: grid."
    monkeypatch.setitem(heldout.NOT_RUN_WHY, "grid", "too slow")
    assert not_run("large", large) == " Not run on the test split: grid (too slow)."


def test_the_caption_gives_the_registrys_measured_reason_where_an_agent_fails() -> None:
    """``known_failures`` reads ``AgentSpec.failures``: ppo-lstm's reason on large (with
    its success on these episodes), nothing on a level it learns or for an agent from
    outside the suite."""
    from analysis.agents import AGENTS
    from analysis.heldout import known_failures

    episodes = pd.DataFrame(
        {"agent": ["aif", "ppo-lstm", "ppo-lstm", "mypkg.mod:make"], "success": [1, 1, 0, 0]}
    )
    reason = AGENTS["ppo-lstm"].failure_on("large")
    assert reason and "visited mask" in reason
    assert known_failures("large", episodes) == (
        f" Why it fails here: ppo-lstm (50% success): {reason}."
    )
    assert known_failures("paper", episodes) == ""
    assert known_failures("large", episodes[episodes["agent"] == "aif"]) == ""
    # and the level's caption carries it
    from analysis.heldout import caption

    rows = episodes.assign(level="large", scene_seed=[30000, 30000, 30001, 30000])
    assert f"ppo-lstm (50% success): {reason}." in caption("large", rows, commit="abc1234")
    assert "Why it fails here" not in caption("large", rows.iloc[:1])
