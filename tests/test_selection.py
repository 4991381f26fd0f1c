"""The selection split, the checkpoint rule and the restart rule (#47): analysis.selection."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from aif.model import ModelConfig
from aif.train import snapshot_stem, train
from aif.train_config import TrainConfig, check_config
from analysis.selection import (
    CANDIDATE_FROM,
    FIRST_RUNS,
    STUCK_FACTOR,
    Candidate,
    Judge,
    judge,
    judge_level,
    keep_candidate,
    run_candidates,
    score_model,
)
from envs.errors import UserError
from envs.levels import get_level
from envs.runs import write_run_files
from envs.splits import HELD_OUT_SPLITS, SELECTION_SPLITS, SPLIT_USES, SPLITS, TRAINING_SPLITS


def test_the_selection_split_has_300_scenes_apart_from_every_other() -> None:
    select = set(SPLITS["select"])
    assert len(select) >= 300
    for name, seeds in SPLITS.items():
        if name != "select":
            assert not select & set(seeds), name
    assert "select" in SELECTION_SPLITS
    assert not set(SELECTION_SPLITS) & {*TRAINING_SPLITS, *HELD_OUT_SPLITS}
    assert list(SPLIT_USES) == list(SPLITS)  # docs/task.md's table has a use for each


def _runs(scores: dict[int, float]) -> dict[int, list[Candidate]]:
    return {seed: [Candidate(100, score, f"seed{seed}")] for seed, score in scores.items()}


def test_a_stuck_run_is_rejected_and_the_next_seed_takes_its_place() -> None:
    # zoom's test-split shape: seed 2 never opens high
    verdicts = judge_level(_runs({0: 0.39, 1: 0.46, 2: 1.63, 3: 0.52, 4: 0.33, 5: 0.45, 6: 0.4}))
    accepted = [v.training_seed for v in verdicts if v.accepted]
    assert accepted == [0, 1, 3, 4, 5]
    reasons = {v.training_seed: v.reason for v in verdicts}
    assert reasons[2].startswith("stuck: 1.630 > 1.5 x median 0.460")
    assert reasons[6].startswith("not needed")


def test_the_median_is_of_the_first_runs_only() -> None:
    # a bad replacement does not move the bar: seed 5 is judged against seeds 0-4's median
    verdicts = judge_level(_runs({0: 1.0, 1: 1.0, 2: 9.0, 3: 1.0, 4: 1.0, 5: 1.6, 6: 1.4}))
    by_seed = {v.training_seed: v.accepted for v in verdicts}
    assert by_seed == {0: True, 1: True, 2: False, 3: True, 4: True, 5: False, 6: True}
    assert 1.6 > STUCK_FACTOR * 1.0 >= 1.4


def test_the_rule_needs_the_first_runs() -> None:
    with pytest.raises(UserError, match=r"missing seeds \[4\]"):
        judge_level(_runs({s: 1.0 for s in range(FIRST_RUNS - 1)}))


def test_a_run_keeps_its_lowest_scoring_candidate_and_a_tie_the_later() -> None:
    cands = [Candidate(600, 0.5, "a"), Candidate(800, 0.4, "b"), Candidate(1000, 0.45, "c")]
    assert keep_candidate(cands).iteration == 800
    tie = [Candidate(600, 0.4, "a"), Candidate(1000, 0.4, "c"), Candidate(800, 0.4, "b")]
    assert keep_candidate(tie).iteration == 1000
    with pytest.raises(UserError):
        keep_candidate([])


def test_snapshot_every_must_fall_on_an_evaluation() -> None:
    with pytest.raises(UserError, match="multiple of --eval-every 5"):
        check_config(TrainConfig(eval_every=5, snapshot_every=7))
    check_config(TrainConfig(eval_every=5, snapshot_every=10))


@pytest.fixture(scope="module")
def snapshotted_run(small_bank, tmp_path_factory, config) -> tuple[Path, TrainConfig]:
    """A tiny training run of 10 iterations keeping a snapshot every 5 (after warm-up 2)."""
    from envs.view_bank import render_bank

    train_bank = tmp_path_factory.mktemp("train_bank") / "train_two.npz"
    render_bank([0, 1], config, train_bank, progress=False)
    run = tmp_path_factory.mktemp("run")
    cfg = TrainConfig(
        iterations=12,
        eval_every=2,
        snapshot_every=4,
        batch_scenes=2,
        warmup_iterations=2,
        threads=1,
        train_bank=train_bank,
        dev_bank=small_bank[1],
        model=ModelConfig(
            architecture="spatial",
            map_rows=5,
            map_cols=5,
            cell_dim=2,
            latent_dim=50,
            encoder_channels=(8, 8, 8, 8),
            decoder_channels=(8, 8, 8, 8),
        ),
    )
    from aif.train_config import config_to_json

    write_run_files(run, config_to_json(cfg), "aif.train", [])
    train(cfg, run, progress=False)
    return run, cfg


def test_training_keeps_the_snapshots_the_rule_scores(snapshotted_run) -> None:
    from aif.checkpoint import load_model

    run, cfg = snapshotted_run
    kept = sorted(p.name for p in (run / "snapshots").glob("model_*.json"))
    assert kept == ["model_000004.json", "model_000008.json", "model_000012.json"]
    final, _ = load_model(run / "model")
    last, meta = load_model(snapshot_stem(run, 12))
    assert meta["metrics"]["iterations"] == 12 and "dev_sse" in meta["metrics"]
    assert all(
        (a == b).all()
        for a, b in zip(final.state_dict().values(), last.state_dict().values(), strict=True)
    )
    # candidates: from 60% of the 12-iteration budget on
    found = run_candidates(run)
    assert [it for it, _, _ in found] == [it for it in (4, 8, 12) if it >= CANDIDATE_FROM * 12]
    assert {budget for _, budget, _ in found} == {12}


def test_a_run_without_late_snapshots_is_refused(tmp_path, snapshotted_run) -> None:
    from aif.train_config import config_to_json

    _, cfg = snapshotted_run
    write_run_files(tmp_path, config_to_json(dataclasses.replace(cfg)), "aif.train", [])
    with pytest.raises(UserError, match="keeps no snapshot"):
        run_candidates(tmp_path)


def test_a_score_is_aif_s_expected_regret_and_repeats(snapshotted_run, small_bank) -> None:
    import pandas as pd

    from analysis.agents import BuildOptions, build_policy
    from analysis.compare import episode_row, open_env
    from analysis.regret import Limit, expected_regrets
    from envs.policy import episode_seed, run_episode
    from envs.splits import target_for

    run, _ = snapshotted_run
    level = get_level("paper")
    seeds = [10_000, 10_001]
    first = score_model(level, run / "model", progress=False, seeds=seeds, bank=small_bank[1])
    again = score_model(level, run / "model", progress=False, seeds=seeds, bank=small_bank[1])
    assert first == again
    # the same episodes through the comparison's own pieces, scored by analysis.regret
    env = open_env("paper", "bank", small_bank[1], level.config, seeds, "dev")
    policy = build_policy("aif", env, level.config, BuildOptions(model=run / "model"))
    rows = [
        episode_row(
            "aif",
            s,
            run_episode(env, policy, s, target=target_for(s), policy_seed=episode_seed(s, 0)),
        )
        for s in seeds
    ]
    env.close()
    episodes = pd.DataFrame(rows)
    assert first[0] == pytest.approx(expected_regrets(episodes, Limit.of_level("paper")).mean())
    assert first[1] == pytest.approx(episodes["steps"].mean()) and first[2] == 2
    assert first[0] >= 0


def test_judge_writes_each_level_s_verdicts(tmp_path) -> None:
    scores = tmp_path / "scores.csv"
    rows = [
        "level,training_seed,iteration,budget,candidate,weights_sha256,scenes,expected_regret,mean_steps"
    ]
    for seed, value in enumerate([0.39, 0.46, 1.63, 0.52, 0.33, 0.45]):
        rows.append(f"zoom,{seed},20000,20000,stem{seed},abc,300,{value},3.0")
    scores.write_text("\n".join(rows) + "\n")
    text = judge(Judge(scores=scores, out=tmp_path / "selection.md"))
    assert "| 2 | 20000 | 1 | 1.630 | rejected (stuck" in text
    assert "| 5 | 20000 | 1 | 0.450 | accepted" in text
    assert (tmp_path / "selection.md").read_text() == text
    scores.write_text(rows[0].replace("expected_regret", "regret") + "\n" + rows[1] + "\n")
    with pytest.raises(UserError, match="columns"):
        judge(Judge(scores=scores, out=tmp_path / "x.md"))


def test_ship_copies_an_accepted_run_s_kept_candidate_and_refuses_a_rejected_one(
    snapshotted_run, tmp_path
) -> None:
    from analysis.selection import COLUMNS, Ship, ship
    from envs.runs import file_sha256

    run, _ = snapshotted_run
    rows = [",".join(COLUMNS)]
    for seed, value in enumerate([1.0, 1.0, 9.0, 1.0, 1.0]):
        rows.append(f"paper,{seed},12,12,stem{seed},abc,300,{value},3.0")
    for it, value in ((8, 0.9), (12, 1.1)):  # seed 5 keeps iteration 8, its best
        rows.append(f"paper,5,{it},12,{run / 'snapshots' / f'model_{it:06d}'},abc,300,{value},3.0")
    scores = tmp_path / "scores.csv"
    scores.write_text("\n".join(rows) + "\n")
    to = tmp_path / "shipped" / "spatial_default_seed5"
    ship(Ship(level="paper", training_seed=5, run=run, scores=scores, to=to))
    assert file_sha256(to.with_suffix(".safetensors")) == file_sha256(
        snapshot_stem(run, 8).with_suffix(".safetensors")
    )
    assert (tmp_path / "shipped" / "spatial_default_seed5_train_log.csv").read_text() == (
        run / "train_log.csv"
    ).read_text()
    with pytest.raises(UserError, match="shipped already"):
        ship(Ship(level="paper", training_seed=5, run=run, scores=scores, to=to))
    with pytest.raises(UserError, match="not accepted: stuck"):
        ship(Ship(level="paper", training_seed=2, run=run, scores=scores, to=tmp_path / "x"))


def test_the_report_is_current_and_no_rejected_run_is_shipped(tmp_path) -> None:
    """The shipped report is the rule applied to the shipped scores, and a run the rule
    rejected ships no checkpoint (it is withdrawn and replaced: #47)."""
    from analysis.selection import REPORT, SCORES, read_scores, shipped_seeds, verdicts_of

    frame = read_scores(SCORES)
    assert len(frame), "no selection scores shipped"
    assert judge(Judge(out=tmp_path / "selection.md")) == REPORT.read_text(), "run judge"
    for name in sorted(set(frame["level"])):
        rejected = {v.training_seed for v in verdicts_of(frame, name) if not v.accepted}
        assert not rejected & set(shipped_seeds(get_level(name))), (name, rejected)
