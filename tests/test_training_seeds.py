"""The across-training-seed tables are a function of the shipped records, and a sweep's
training seed 0 is held to the held-out record it extends."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from analysis.agents import get_agent
from analysis.records import make_record, read_record, write_record
from analysis.training_seeds import check_seed_zero, main, per_seed_markdown, per_seed_table
from envs.errors import UserError
from tests.conftest import REPO_ROOT

SEEDS = REPO_ROOT / "docs/results/seeds"
HELDOUT = REPO_ROOT / "docs/results/records"


def test_the_shipped_seed_tables_rebuild_from_the_shipped_records(tmp_path: Path) -> None:
    main(
        [
            "--records",
            str(SEEDS / "records"),
            "--heldout-records",
            str(HELDOUT),
            "--out",
            str(tmp_path),
        ]
    )
    for name in ("seeds_summary.csv", "seeds_paired.csv", "seeds_per_seed.csv"):
        assert (tmp_path / name).read_bytes() == (SEEDS / name).read_bytes(), name
    shipped = sorted(p.name for p in (SEEDS / "records").glob("*.json"))
    assert shipped and sorted(p.name for p in (tmp_path / "records").glob("*.json")) == shipped
    for name in shipped:
        assert (tmp_path / "records" / name).read_bytes() == (
            SEEDS / "records" / name
        ).read_bytes(), name
    levels = {name.split("__")[0] for name in shipped}
    assert sorted(p.name for p in tmp_path.glob("seeds_*.md")) == sorted(
        [f"seeds_{level}.md" for level in levels] + ["seeds_per_seed.md"]
    )


def test_the_per_seed_table_counts_each_seeds_failures_regret_and_high_openings() -> None:
    """Hand-made episodes on zoom (low poses 0-24, high 25-33) and paper (no high poses)."""
    rows = [  # level, agent, training seed, steps, success, poses, expected regret
        ("zoom", "aif", 0, 2, True, "30 7", 0.5),
        ("zoom", "aif", 0, 1, True, "3", 0.0),
        ("zoom", "aif", 1, 50, False, " ".join(["25"] + ["1"] * 49), 47.0),
        ("zoom", "aif", 1, 2, True, "26 4", 1.0),
        ("zoom", "random", 0, 3, True, "30 1 2", 2.0),  # not learned: left out
        ("paper", "aif", 0, 1, True, "4", 0.0),
        ("paper", "aif", 1, 3, True, "0 1 2", 2.0),
        ("paper", "ppo", 0, 2, True, "1 2", 1.0),  # one seed: left out
    ]
    columns = ["level", "agent", "training_seed", "steps", "success", "poses", "expected_regret"]
    table = per_seed_table(pd.DataFrame(rows, columns=columns).assign(scene_seed=0))
    assert table[["level", "agent", "training_seed"]].values.tolist() == [
        ["paper", "aif", 0],
        ["paper", "aif", 1],
        ["zoom", "aif", 0],
        ["zoom", "aif", 1],
    ]
    assert table["mean_steps"].tolist() == [1.0, 3.0, 1.5, 26.0]
    assert table["failures"].tolist() == [0, 0, 0, 1]
    assert table["expected_regret"].tolist() == [0.0, 2.0, 0.25, 24.0]
    assert table["opening_high"].iloc[2:].tolist() == [0.5, 1.0]
    assert table["opening_high"].iloc[:2].isna().all()  # paper has no high poses
    markdown = per_seed_markdown(table)
    assert "| zoom | aif | 1 | 2 | 26.00 | 1 | 24.00 | 100% |" in markdown
    assert "| paper | aif | 0 | 1 | 1.00 | 0 | 0.00 |  |" in markdown


def _seed_zero(level: str, agent: str):
    record = read_record(HELDOUT / f"{level}__{agent}.json")
    swept = record.frame().assign(training_seed=0)
    heldout = record.frame().assign(training_seed=0)
    return record, swept, heldout


def test_a_sweeps_seed_zero_must_be_the_heldout_records_episodes() -> None:
    record, swept, heldout = _seed_zero("zoom", "aif")
    loaded = {("zoom", "aif"): record.checkpoint_sha256}
    check_seed_zero(swept, heldout, [record], loaded)  # the same episodes: accepted
    changed = swept.copy()
    changed.loc[changed.index[7], "steps"] += 1
    with pytest.raises(UserError, match="differ from its held-out record on 1 scene"):
        check_seed_zero(changed, heldout, [record], loaded)
    other = {("zoom", "aif"): {**record.checkpoint_sha256, "safetensors": "0" * 16}}
    with pytest.raises(UserError, match="loaded checkpoint"):
        check_seed_zero(swept, heldout, [record], other)
    with pytest.raises(UserError, match="no held-out record"):
        check_seed_zero(swept, heldout.iloc[0:0], [record], loaded)


def test_a_records_training_seed_names_its_file(tmp_path: Path) -> None:
    record = read_record(HELDOUT / "zoom__aif.json")
    frame = record.frame()
    again = make_record(
        get_agent("aif"),
        "zoom",
        frame,
        record.scenes,
        record.scene_source,
        policy_seed=1,
        training_seed=3,
        commit=record.commit,
    )
    path = write_record(again, tmp_path)
    assert path.name == "zoom__aif__train3__policy1.json"
    assert read_record(path).training_seed == 3


def test_a_level_whose_runs_ran_other_scenes_is_refused() -> None:
    import pandas as pd

    from analysis.training_seeds import check_scene_sets

    rows = [
        dict(level="paper", agent=a, training_seed=k, scene_seed=s)
        for a, k, scenes in (("aif", 0, (1, 2, 3)), ("aif", 1, (1, 2, 3)), ("ppo", 1, (1, 2)))
        for s in scenes
    ]
    check_scene_sets(pd.DataFrame(rows[:6]))  # the same scenes: accepted
    with pytest.raises(UserError, match=r"ppo/1 \(2 scenes\) ran other scenes than the level's 3"):
        check_scene_sets(pd.DataFrame(rows))
