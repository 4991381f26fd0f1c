"""``analysis.rescore``: a record whose expected regret is stale is found and rewritten."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from analysis.rescore import main
from envs.errors import UserError
from tests.conftest import REPO_ROOT

SHIPPED = REPO_ROOT / "docs/results/records/paper__grid.json"


def test_a_stale_record_is_found_then_rewritten_as_shipped(tmp_path: Path) -> None:
    path = tmp_path / SHIPPED.name
    data = json.loads(SHIPPED.read_text())
    data["episodes"]["expected_regret"][3] += 0.5  # as if scored by another rule
    path.write_text(json.dumps(data))
    before = path.read_bytes()
    with pytest.raises(UserError, match="1 of 1 records score otherwise"):
        main([str(path), "--check", "--no-progress"])
    assert path.read_bytes() == before  # --check writes nothing
    main([str(path), "--no-progress"])
    fixed, shipped = json.loads(path.read_text()), json.loads(SHIPPED.read_text())
    regret = fixed["episodes"].pop("expected_regret")
    assert regret == pytest.approx(shipped["episodes"].pop("expected_regret"), abs=1e-12)
    assert fixed == shipped  # the rest of the record as it was
    main([str(path), "--check", "--no-progress"])  # and now it is current


def test_a_renamed_record_is_refused_not_written_elsewhere(tmp_path: Path) -> None:
    path = tmp_path / "renamed.json"
    data = json.loads(SHIPPED.read_text())
    data["episodes"]["expected_regret"][0] += 0.5
    path.write_text(json.dumps(data))
    with pytest.raises(UserError, match="not the name of its record"):
        main([str(path), "--no-progress"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["renamed.json"]


def test_the_shipped_records_are_scored_as_this_suite_scores() -> None:
    """The shipped records of the fast levels hold the exact expected regret (``large``'s,
    seconds a record, are checked through ``tests/test_regret_phases.py``'s table)."""
    folders = [REPO_ROOT / "docs/results/records", REPO_ROOT / "docs/results/seeds/records"]
    files = [p for f in folders for p in sorted(f.glob("*.json")) if not p.name.startswith("large")]
    assert len(files) > 50
    main([*map(str, files), "--check", "--no-progress"])


def test_a_record_of_another_task_configuration_is_not_rescored(tmp_path: Path) -> None:
    """Its limit is not the level's: refused, the file as it was."""
    path = tmp_path / SHIPPED.name
    data = json.loads(SHIPPED.read_text())
    data["level_fingerprint"] = "0" * len(data["level_fingerprint"])
    path.write_text(json.dumps(data))
    before = path.read_bytes()
    with pytest.raises(UserError, match="another task configuration"):
        main([str(path), "--no-progress"])
    assert path.read_bytes() == before
