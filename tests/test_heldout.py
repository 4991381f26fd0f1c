"""The held-out tables are a function of the shipped result records: rebuilt from them they
come out byte for byte, and a new sweep of one agent replaces only that agent's record."""

from __future__ import annotations

from pathlib import Path

from analysis.heldout import main, with_records
from analysis.records import read_record
from tests.conftest import REPO_ROOT

RESULTS = REPO_ROOT / "docs/results"


def test_the_shipped_tables_rebuild_from_the_shipped_records(tmp_path: Path) -> None:
    main(["--records", str(RESULTS / "records"), "--out", str(tmp_path)])
    for name in ("heldout_summary.csv", "heldout_paired.csv"):
        assert (tmp_path / name).read_bytes() == (RESULTS / name).read_bytes(), name
    shipped = sorted(p.name for p in (RESULTS / "records").glob("*.json"))
    assert sorted(p.name for p in (tmp_path / "records").glob("*.json")) == shipped
    for name in shipped:
        assert (tmp_path / "records" / name).read_bytes() == (
            RESULTS / "records" / name
        ).read_bytes(), name


def test_a_sweep_replaces_only_its_own_pairs_record(capsys) -> None:
    record = read_record(RESULTS / "records/paper__random.json")
    swept = record.frame().assign(training_seed=float("nan"))
    swept["steps"] = swept["steps"] + 1  # other episodes than recorded
    episodes, kept = with_records(swept, [RESULTS / "records"])
    assert ("paper", "random") not in kept and ("paper", "grid") in kept
    mine = episodes[(episodes["level"] == "paper") & (episodes["agent"] == "random")]
    assert len(mine) == len(swept) and (mine["steps"].to_numpy() == swept["steps"]).all()
    assert "random on paper: the sweep's episodes replace its record" in capsys.readouterr().out
    others = episodes[episodes["agent"] == "grid"]
    assert len(others) == 4 * 300 and set(others["commit"]) == {
        read_record(RESULTS / "records/paper__grid.json").commit
    }
