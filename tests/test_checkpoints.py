"""The shipped checkpoints' training table: generated from the files beside each checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from analysis.agents import AGENTS
from analysis.checkpoints import checkpoint_rows, main, read_row


def test_the_shipped_checkpoint_table_is_up_to_date() -> None:
    assert main(["--check"]) == 0, "docs/results/checkpoints.* are stale: run make tables"


def test_every_shipped_seed_has_its_json_values_in_one_row() -> None:
    table = checkpoint_rows()
    for level in ("paper", "zoom"):
        users = "aif aif-no-memory" if level == "paper" else "aif"
        for seed in AGENTS["aif"].training_seeds(level):
            path = AGENTS["aif"].checkpoint_for(level, seed)
            metrics = json.loads(Path(f"{path}.json").read_text())["metrics"]
            row = table[
                (table["level"] == level)
                & (table["training_seed"] == seed)
                & (table["agents"] == users)
            ]
            assert len(row) == 1  # aif-no-memory shares aif's checkpoint, and its row
            assert row["dev_sse"].item() == pytest.approx(metrics["dev_sse"])
            assert row["train_time_s"].item() == metrics["train_time_s"]
    ppo = table[(table["agents"] == "ppo") & (table["level"] == "lookalike")]
    assert ppo["training_seed"].tolist() == AGENTS["ppo"].training_seeds("lookalike")
    zip_json = AGENTS["ppo"].checkpoint_for("lookalike", 1).with_suffix(".json")  # type: ignore[union-attr]
    dev = json.loads(zip_json.read_text())["dev_eval"]["ppo"]["mean_steps"]
    assert ppo[ppo["training_seed"] == 1]["dev_mean_steps"].item() == pytest.approx(dev)


def test_a_json_recording_no_training_is_refused(tmp_path: Path) -> None:
    (tmp_path / "model.json").write_text(json.dumps({"format": 1}))
    with pytest.raises(ValueError, match="neither a model's metrics nor a policy's dev_eval"):
        read_row(tmp_path / "model", ["aif"], "paper", 0)
