"""Scene splits and the view bank: disjointness, round trip, live agreement, refusal."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from envs.config import SearchConfig
from envs.splits import SPLITS, parse_seeds, refuse_split, split_of, target_for
from envs.view_bank import ViewBank, ViewBankError, ViewBankSearchEnv, render_bank
from tests.conftest import view_at

# Live and bank images come from the same renderer and the same poses; we allow
# SAPIEN/lavapipe a pixel or two of difference: at most 2 levels on at most 1% of values.
PIXEL_TOLERANCE = 2
MAX_DIFFERING_FRACTION = 0.01


def test_splits_are_disjoint_and_sized() -> None:
    sets = {k: set(v) for k, v in SPLITS.items()}
    assert len(sets["train"]) == 250 and len(sets["validation"]) == 30
    assert not sets["train"] & sets["dev"]
    assert not sets["train"] & sets["validation"]
    assert not sets["dev"] & sets["validation"]
    assert sets["train"] < sets["train-large"]
    assert not sets["train-large"] & (sets["dev"] | sets["validation"])
    assert len(sets["test"]) == 300
    assert not sets["test"] & (sets["train-large"] | sets["dev"] | sets["validation"])
    assert split_of(30_299) == "test" and split_of(30_300) is None
    assert (
        split_of(20_000) == "validation"
        and split_of(5) == "train"
        and split_of(2_999) == "train-large"
        and split_of(99_999) is None
    )


def test_validation_targets_are_fixed_and_mixed() -> None:
    targets = [target_for(s) for s in SPLITS["validation"]]
    assert targets == [target_for(s) for s in SPLITS["validation"]]
    assert set(targets) == {0, 1, 2}


PINNED_TEST_TARGETS = [0, 2, 1, 2, 0, 1, 2, 2]
"""The first test scenes' target colours (``target_for``: drawn from each scene's seed)."""


def test_test_targets_are_fixed_and_balanced() -> None:
    targets = np.array([target_for(s) for s in SPLITS["test"]])
    # pinned: a change of the rule would silently change every test-split table
    assert targets[:8].tolist() == PINNED_TEST_TARGETS
    counts = np.bincount(targets, minlength=3)
    assert counts.min() >= 80, counts  # about 100 each of red, green, blue


def test_parse_seeds() -> None:
    assert parse_seeds("1000-1003") == [1000, 1001, 1002, 1003]
    assert parse_seeds("5, 7,9") == [5, 7, 9]
    assert parse_seeds("validation") == list(range(20_000, 20_030))
    with pytest.raises(ValueError, match="bad scene seed"):
        parse_seeds("ten")
    with pytest.raises(ValueError, match="train"):
        refuse_split([3, 20_000], "train", "evaluation")


def test_bank_round_trip(small_bank, tmp_path) -> None:
    bank, path = small_bank
    loaded = ViewBank.load(path, expect=bank.config)
    np.testing.assert_array_equal(loaded.images, bank.images)
    assert loaded.images.shape == (4, 25, 64, 64, 3)
    assert loaded.manifest()["checksum"] == bank.checksum()
    assert not (path.parent / (path.name + ".parts")).exists()


def test_bank_matches_live_rendering(small_bank, live_env: gym.Env) -> None:
    bank, _ = small_bank
    for s, seed in enumerate(bank.seeds[:2]):
        live_env.reset(seed=int(seed))
        for a in (0, 7, 12, 24):
            live = view_at(live_env, a).astype(int)  # 24 comes after seed 10000's goal
            diff = np.abs(live - bank.images[s, a].astype(int))
            assert (diff > PIXEL_TOLERANCE).mean() <= MAX_DIFFERING_FRACTION


def test_bank_env_has_live_semantics(small_bank, live_env: gym.Env) -> None:
    bank, _ = small_bank
    bank_env = ViewBankSearchEnv(bank)
    assert bank_env.observation_space == live_env.observation_space
    assert bank_env.action_space == live_env.action_space
    seed = int(bank.seeds[1])
    live_obs, live_info = live_env.reset(seed=seed)
    bank_obs, bank_info = bank_env.reset(seed=seed)
    assert live_info["goal_index"] == bank_info["goal_index"]
    np.testing.assert_allclose(live_info["cube_xyz"], bank_info["cube_xyz"])
    assert (live_obs["pose_index"], live_obs["target"]) == (
        bank_obs["pose_index"],
        bank_obs["target"],
    )
    for a in (3, 11, live_info["goal_index"]):
        lo, lr, lt, ltr, li = live_env.step(a)
        bo, br, bt, btr, bi = bank_env.step(a)
        assert (lr, lt, ltr, li["steps"], li["success"]) == (
            br,
            bt,
            btr,
            bi["steps"],
            bi["success"],
        )
        np.testing.assert_allclose(lo["pose"], bo["pose"], atol=1e-6)
    assert lt  # the goal was reached in both


def test_bank_from_another_configuration_is_refused(small_bank) -> None:
    _, path = small_bank
    other = dataclasses.replace(SearchConfig(), fov_rad=1.4)
    with pytest.raises(ViewBankError, match="fov_rad"):
        ViewBank.load(path, expect=other)


def test_damaged_bank_is_refused(small_bank, tmp_path) -> None:
    _, path = small_bank
    damaged = tmp_path / "damaged.npz"
    data = bytearray(path.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 64] = b"\x00" * 64
    damaged.write_bytes(bytes(data))
    with pytest.raises(ViewBankError, match="damaged"):
        ViewBank.load(damaged)


def test_bank_env_refuses_unknown_scene_and_bad_action(small_bank) -> None:
    env = ViewBankSearchEnv(small_bank[0])
    with pytest.raises(KeyError, match="not in this view bank"):
        env.reset(options={"scene_seed": 123})
    env.reset(seed=10_000)
    with pytest.raises(ValueError, match="off the grid"):
        env.step(99)


def test_render_bank_resumes_from_finished_chunks(tmp_path, config) -> None:
    out = tmp_path / "resume.npz"
    first = render_bank(
        [10_020, 10_021], config, tmp_path / "first.npz", chunk_size=1, progress=False
    )
    parts = tmp_path / "resume.npz.parts"
    parts.mkdir()
    # a finished chunk from an interrupted run (its images marked, so reading it shows),
    # and a torn one
    ViewBank(
        **{
            **first.__dict__,
            "seeds": first.seeds[:1],
            "images": np.full_like(first.images[:1], 7),
            "cube_xyz": first.cube_xyz[:1],
            "goal_index": first.goal_index[:1],
            "targets": first.targets[:1],
            "distractor_xyz": first.distractor_xyz[:1],
        }
    ).save(parts / "chunk_00000.npz")
    (parts / "chunk_00001.npz").write_bytes(b"torn")
    bank = render_bank([10_020, 10_021], config, out, chunk_size=1, progress=False)
    assert (bank.images[0] == 7).all(), "the finished chunk was rendered again, not read"
    np.testing.assert_array_equal(bank.images[1], first.images[1])  # the torn one re-rendered
    assert not parts.exists()
