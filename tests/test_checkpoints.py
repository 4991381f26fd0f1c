"""The shipped checkpoints' training table: generated from the files beside each checkpoint."""

from __future__ import annotations

import dataclasses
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


def test_seeds_shipped_out_of_order_are_listed_gaps_and_all(tmp_path: Path) -> None:
    # a copy of ppo's spec whose checkpoints live in tmp_path: seed 3 lands before seed 2
    spec = dataclasses.replace(AGENTS["ppo"], checkpoint=tmp_path / "ppo_default.zip")
    (tmp_path / "ppo_default.zip").write_bytes(b"")
    seeds = tmp_path / "seeds"
    assert spec.training_seeds("paper") == [0]  # no seeds/ folder yet
    seeds.mkdir()
    for name in ("ppo_default_seed3.zip", "ppo_default_seed1.json", "ppo_default_seed12.zip"):
        (seeds / name).write_bytes(b"")
    # files beside a seed, another agent's seed and a half-written one do not count
    for name in ("ppo_default_seed5_command.txt", "ppo_lstm_default_seed6.zip", "x_seed7.zip"):
        (seeds / name).write_bytes(b"")
    (seeds / "ppo_default_seed8.zip.tmp").write_bytes(b"")
    assert spec.training_seeds("paper") == [0, 1, 3, 12]
    assert spec.training_seeds("lookalike") == []  # no seed 0 there: it does not run


def test_a_json_recording_no_training_is_refused(tmp_path: Path) -> None:
    (tmp_path / "model.json").write_text(json.dumps({"format": 1}))
    with pytest.raises(ValueError, match="neither a model's metrics nor a policy's dev_eval"):
        read_row(tmp_path / "model", ["aif"], "paper", 0)


def test_curve_change_compares_the_last_two_100k_windows(tmp_path) -> None:
    """Episode length 10 up to 800k steps, 9 in the last 100k: -10%, not flat; then flat."""
    import pandas as pd
    import pytest

    from analysis.checkpoints import FLAT_CHANGE, curve_change

    steps = list(range(2048, 1_000_001, 2048))
    log = tmp_path / "log.csv"
    pd.DataFrame(
        {
            "timesteps": steps,
            "ep_len_mean": [9.0 if s > steps[-1] - 100_000 else 10.0 for s in steps],
        }
    ).to_csv(log, index=False)
    assert curve_change(log) == pytest.approx(-0.1)
    pd.DataFrame({"timesteps": steps, "ep_len_mean": [8.0] * len(steps)}).to_csv(log, index=False)
    assert abs(curve_change(log)) < FLAT_CHANGE
