"""Rows kept on resume are checked, banks are part of provenance, bank arrays fit their
config (issue 24, items 1-3).

Each test is a way a user's table changed without a word before: a doubled, torn or
edited row in ``episodes.csv`` or a sweep shard, a resume into the same folder with
another bank of the same configuration, and a bank whose arrays were altered with its
checksum recomputed. All use freshly rendered view banks and the real commands.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.compare import CompareArgs, compare
from analysis.episodes import EpisodeFileError
from analysis.sweep import SweepArgs, sweep
from envs.view_bank import ViewBank, ViewBankError, render_bank

SCENES = "10000-10003"


def _compare(out: Path, bank: Path, agents: list[str]) -> None:
    compare(
        CompareArgs(
            out=out,
            scene_seeds=SCENES,
            agents=agents,
            backend="bank",
            bank=bank,
            figures=False,
        )
    )


@pytest.fixture()
def finished(small_bank, tmp_path) -> tuple[Path, Path]:
    """A finished comparison of random search and grid search on the small bank."""
    _, bank = small_bank
    out = tmp_path / "cmp"
    _compare(out, bank, ["random", "grid"])
    return out, bank


def _rows(out: Path) -> list[str]:
    return (out / "episodes.csv").read_text().splitlines()


def test_a_duplicated_row_is_refused_and_nothing_is_written(finished) -> None:
    out, bank = finished
    lines = _rows(out)
    doubled = "\n".join([*lines, lines[1], lines[2]]) + "\n"
    (out / "episodes.csv").write_text(doubled)
    with pytest.raises(EpisodeFileError, match=r"episodes.csv row 9 repeats the episode of row 1"):
        _compare(out, bank, ["random", "grid"])
    assert (out / "episodes.csv").read_text() == doubled  # the user's file is left as it was


def test_a_torn_last_row_is_refused(finished) -> None:
    out, bank = finished
    text = (out / "episodes.csv").read_text().rstrip("\n")
    (out / "episodes.csv").write_text(text[: len(text) - 30] + "\n")  # a write cut short
    with pytest.raises(EpisodeFileError, match=r"episodes.csv row 8 (is not a valid|does not)"):
        _compare(out, bank, ["random", "grid"])


def _edit(path: Path, row: int, column: str, value: object) -> None:
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    df.loc[row, column] = str(value)
    df.to_csv(path, index=False)


def test_steps_that_disagree_with_the_poses_are_refused(finished) -> None:
    out, bank = finished
    _edit(out / "episodes.csv", 0, "steps", 3)  # random's first scene took more looks
    with pytest.raises(EpisodeFileError, match=r"row 1 is not a valid episode \(steps 3 but"):
        _compare(out, bank, ["random", "grid"])


def test_a_consistent_hand_edit_is_caught_by_the_row_checksum(finished) -> None:
    out, bank = finished
    df = pd.read_csv(out / "episodes.csv", dtype=str, keep_default_na=False)
    grid = df.index[df["agent"] == "grid"][0]
    df.loc[grid, "travel_m"] = "0.0"  # a plausible value, every rule still holds
    df.to_csv(out / "episodes.csv", index=False)
    with pytest.raises(EpisodeFileError, match=rf"row {grid + 1} does not match its checksum"):
        _compare(out, bank, ["random", "grid"])


def test_a_success_that_the_poses_do_not_show_is_refused(finished) -> None:
    out, bank = finished
    df = pd.read_csv(out / "episodes.csv", dtype=str, keep_default_na=False)
    assert df.loc[0, "success"] == "True"
    df.loc[0, "success"] = "False"  # the last pose is still the goal
    df.to_csv(out / "episodes.csv", index=False)
    with pytest.raises(EpisodeFileError, match=r"row 1 is not a valid episode \(success False"):
        _compare(out, bank, ["random", "grid"])


def test_a_goal_that_is_not_the_scenes_is_refused(finished) -> None:
    """Issue #45: any low pose passed for the goal; now it must be the scene's own."""
    out, bank = finished
    df = pd.read_csv(out / "episodes.csv", dtype=str, keep_default_na=False)
    df.loc[0, "goal_index"] = str((int(df.loc[0, "poses"].split()[-1]) + 1) % 25)
    df.to_csv(out / "episodes.csv", index=False)
    with pytest.raises(EpisodeFileError, match=r"row 1 is not a valid episode \(goal \d+ is not"):
        _compare(out, bank, ["random", "grid"])


def test_a_resume_with_another_bank_of_the_same_config_is_refused(
    finished, small_bank, tmp_path
) -> None:
    out, _ = finished
    bank, _ = small_bank
    other = tmp_path / "other.npz"
    render_bank([10_000, 10_001, 10_002, 10_003, 10_004], bank.config, other, progress=False)
    with pytest.raises(ValueError, match=r"holds episodes made with other scenes"):
        _compare(out, other, ["random", "grid"])


@pytest.fixture(scope="module")
def sweep_banks(tmp_path_factory: pytest.TempPathFactory, small_bank) -> Path:
    """The small dev bank where the sweep looks for the paper level's bank of SCENES."""
    _, path = small_bank
    folder = tmp_path_factory.mktemp("banks")
    (folder / "paper").mkdir()
    shutil.copy(path, folder / "paper" / f"{SCENES}.npz")
    return folder


def _sweep(out: Path, banks: Path) -> str:
    args = SweepArgs(
        agents=["random"],
        scene_seeds=SCENES,
        out=out,
        banks=banks,
        shard_size=2,
        engine="local",
        progress_bar=False,
    )
    return sweep(args, [])


@pytest.fixture()
def swept(sweep_banks, tmp_path) -> tuple[Path, list[Path]]:
    out = tmp_path / "sweep"
    _sweep(out, sweep_banks)
    shards = sorted((out / "shards").glob("*.csv"))
    assert len(shards) == 2
    return out, shards


def test_a_shard_cut_mid_row_is_refused(swept, sweep_banks) -> None:
    out, shards = swept
    text = shards[0].read_text().rstrip("\n")
    shards[0].write_text(text[: len(text) - 40] + "\n")
    with pytest.raises(EpisodeFileError, match=rf"{shards[0].name} row 2"):
        _sweep(out, sweep_banks)


def test_an_edited_shard_is_refused(swept, sweep_banks) -> None:
    out, shards = swept
    df = pd.read_csv(shards[1], dtype=str, keep_default_na=False)
    poses = df.loc[0, "poses"].split()
    df.loc[0, "poses"] = " ".join(poses[1:])  # one look fewer, steps to match
    df.loc[0, "steps"] = str(len(poses) - 1)
    df.to_csv(shards[1], index=False)
    with pytest.raises(EpisodeFileError, match=rf"{shards[1].name} row 1"):
        _sweep(out, sweep_banks)


def test_a_shard_with_foreign_columns_is_refused_by_name(swept, sweep_banks) -> None:
    out, shards = swept
    df = pd.read_csv(shards[0]).assign(note="mine")
    df.to_csv(shards[0], index=False)
    with pytest.raises(EpisodeFileError, match=rf"{shards[0].name} has other columns.*'note'"):
        _sweep(out, sweep_banks)


def test_an_episode_in_two_shards_is_refused(swept, sweep_banks) -> None:
    out, shards = swept
    shutil.copy(shards[0], out / "shards" / "copy.csv")
    with pytest.raises(EpisodeFileError, match=r"repeats an episode of"):
        _sweep(out, sweep_banks)


def test_a_sweep_resumed_with_another_bank_is_refused(swept, small_bank, tmp_path) -> None:
    out, _ = swept
    bank, _ = small_bank
    other = tmp_path / "banks2"
    (other / "paper").mkdir(parents=True)
    # the same scenes and configuration, another file: the sweep's --banks pointed elsewhere
    reordered = [10_003, 10_002, 10_001, 10_000]
    render_bank(reordered, bank.config, other / "paper" / f"{SCENES}.npz", progress=False)
    with pytest.raises(ValueError, match=r"made with other scenes"):
        _sweep(out, other)


def _forge(bank: ViewBank, path: Path, **arrays: np.ndarray) -> Path:
    """Save ``bank`` with some arrays replaced, its checksum recomputed (a deliberate edit)."""
    ViewBank(**{**bank.__dict__, **arrays}).save(path)
    manifest = json.loads(np.load(path)["manifest"].tobytes().decode())
    assert manifest["checksum"] == ViewBank(**{**bank.__dict__, **arrays}).checksum()
    return path


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("float images", r"images is float32 .* expected u1"),
        ("nan cubes", r"cube_xyz holds non-finite"),
        ("32 px images", r"images is uint8 \(4, 25, 32, 32, 3\)"),
        ("24 poses", r"images is uint8 \(4, 24,"),
        ("moved goal", r"goal poses are not the low poses nearest the cubes"),
        ("repeated seed", r"scene seeds are not distinct"),
        ("other targets", r"targets are not the scenes' fixed target colours"),
    ],
)
def test_bank_arrays_that_do_not_fit_the_config_are_refused(
    small_bank, tmp_path, case: str, message: str
) -> None:
    bank, _ = small_bank
    changes: dict[str, np.ndarray] = {
        "float images": dict(images=bank.images.astype(np.float32)),
        "nan cubes": dict(cube_xyz=np.where(bank.cube_xyz > 0, np.nan, bank.cube_xyz)),
        "32 px images": dict(images=bank.images[:, :, ::2, ::2].copy()),
        "24 poses": dict(images=bank.images[:, :24].copy(), poses=bank.poses[:24].copy()),
        "moved goal": dict(goal_index=(bank.goal_index + 1) % 25),
        "repeated seed": dict(seeds=np.array([10_000, 10_000, 10_002, 10_003])),
        "other targets": dict(targets=(bank.targets + 1) % 3),
    }[case]
    path = _forge(bank, tmp_path / "forged.npz", **changes)
    with pytest.raises(ViewBankError, match=message):
        ViewBank.load(path)
    assert ViewBank.load(_forge(bank, tmp_path / "same.npz")).checksum() == bank.checksum()
