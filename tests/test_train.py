"""Training: resumption of every part of the state, one-unit checkpoints, the command line.

Tiny banks (two train scenes, the shared dev scenes) and a tiny model, with the
warm-up off so that the GECO update, and its restoration on resume, do run.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import aif.train as train_module
from aif.checkpoint import CheckpointError, load_model
from aif.model import ModelConfig
from aif.train import (
    WindowMax,
    gradient_norm,
    main,
    normalised_model_config,
    start_state,
    train,
    train_step,
)
from aif.train_config import TrainConfig, config_from_json, config_to_json
from aif.train_state import CHECKPOINT_NAME, TrainingState, read_checkpoint
from envs.runs import run_cli
from tests.conftest import REPO_ROOT

TINY_MODEL = ["--model.encoder-channels", "8", "8", "8", "8"]
TINY_MODEL += ["--model.decoder-channels", "8", "8", "8", "8"]


@pytest.fixture(scope="module")
def banks(small_bank, tmp_path_factory, config) -> tuple[Path, Path]:
    """(train bank of two train-split scenes, dev bank of four dev scenes)."""
    from envs.view_bank import render_bank

    path = tmp_path_factory.mktemp("train_bank") / "train_tiny.npz"
    render_bank([0, 1], config, path, progress=False)
    return path, small_bank[1]


def _cfg(banks: tuple[Path, Path], runs: Path, iterations: int = 10) -> TrainConfig:
    return TrainConfig(
        iterations=iterations,
        eval_every=5,
        batch_scenes=2,
        warmup_iterations=0,
        threads=1,
        train_bank=banks[0],
        dev_bank=banks[1],
        runs_dir=runs,
        model=ModelConfig(encoder_channels=(8, 8, 8, 8), decoder_channels=(8, 8, 8, 8)),
    )


def _run(cfg: TrainConfig, run_dir: Path) -> dict:
    run_dir.mkdir(exist_ok=True)
    return train(cfg, run_dir, progress=False)


def _same_weights(a: Path, b: Path) -> bool:
    """Whether the checkpoint stems (or run folders' models) ``a`` and ``b`` hold one model."""
    x, _ = load_model(a / "model" if a.is_dir() else a)
    y, _ = load_model(b / "model" if b.is_dir() else b)
    return all(
        torch.equal(p, q)
        for p, q in zip(x.state_dict().values(), y.state_dict().values(), strict=True)
    )


@pytest.fixture(scope="module")
def straight(banks, tmp_path_factory) -> tuple[TrainConfig, Path, dict]:
    """Ten uninterrupted iterations, and their metrics."""
    runs = tmp_path_factory.mktemp("runs")
    cfg = _cfg(banks, runs)
    metrics = _run(cfg, runs / "straight")
    return cfg, runs / "straight", metrics


def _interrupted(cfg: TrainConfig, tmp_path: Path) -> Path:
    run_dir = tmp_path / "interrupted"
    _run(dataclasses.replace(cfg, iterations=5), run_dir)  # "killed" after 5
    return run_dir


def test_training_resumes_to_the_same_state(straight, tmp_path, monkeypatch) -> None:
    cfg, straight_dir, metrics = straight
    assert metrics["final_lagrange"] != cfg.lagrange_init  # GECO did run (no warm-up)
    run_dir = _interrupted(cfg, tmp_path)
    steps: list[int] = []

    def counted(cfg, state, *args):  # type: ignore[no-untyped-def]
        steps.append(state.iteration)
        return train_step(cfg, state, *args)

    monkeypatch.setattr(train_module, "train_step", counted)
    resumed = _run(cfg, run_dir)
    assert steps == [5, 6, 7, 8, 9]  # went on from the checkpoint, not from the start
    assert _same_weights(straight_dir, run_dir)
    assert resumed["final_lagrange"] == metrics["final_lagrange"]
    with open(run_dir / "train_log.csv") as fh:
        assert [row.split(",")[0] for row in fh.read().split()[1:]] == ["5", "10"]


def _log_rows(run_dir: Path) -> list[dict[str, str]]:
    """The run's log rows without their wall times."""
    with open(run_dir / "train_log.csv", newline="") as fh:
        return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in csv.DictReader(fh)]


def test_a_window_s_maxima_start_again_after_each_row() -> None:
    window = WindowMax()
    for kl, norm in ((5.0, 1.0), (2.0, 7.0)):
        window.update(dict(kl=kl, grad_norm=norm))
    assert window.take() == dict(kl_window_max=5.0, grad_norm_window_max=7.0)
    window.update(dict(kl=1.0, grad_norm=0.5))
    assert window.take() == dict(kl_window_max=1.0, grad_norm_window_max=0.5)


def test_the_measured_gradient_norm_is_clip_grad_norm_s_and_changes_no_gradient() -> None:
    model = torch.nn.Linear(3, 2)
    model(torch.ones(4, 3)).pow(2).sum().backward()
    grads = [p.grad.clone() for p in model.parameters()]
    norm = gradient_norm(model)
    assert all(torch.equal(p.grad, g) for p, g in zip(model.parameters(), grads, strict=True))
    torch.testing.assert_close(norm, torch.nn.utils.clip_grad_norm_(model.parameters(), 1e9))


def test_the_log_keeps_each_window_s_largest_batch_kl_and_gradient_norm(
    straight, tmp_path, monkeypatch
) -> None:
    """Each row holds the maxima over the steps since the last row, which a resumed run
    logs as the uninterrupted one did (a divergence between rows stays in the log)."""
    cfg, straight_dir, _ = straight
    seen: list[dict[str, float]] = []

    def recorded(cfg, state, *args):  # type: ignore[no-untyped-def]
        seen.append(train_step(cfg, state, *args))
        return seen[-1]

    monkeypatch.setattr(train_module, "train_step", recorded)
    _run(cfg, tmp_path / "again")
    rows = _log_rows(tmp_path / "again")
    assert [int(r["iteration"]) for r in rows] == [5, 10]
    for row, window in zip(rows, (seen[:5], seen[5:]), strict=True):
        assert float(row["kl_window_max"]) == max(w["kl"] for w in window)
        assert float(row["grad_norm_window_max"]) == max(w["grad_norm"] for w in window) > 0
    assert float(rows[0]["kl_window_max"]) > float(rows[0]["kl"])  # not the row's last batch
    assert rows == _log_rows(straight_dir) != []  # the same seed logs the same maxima
    monkeypatch.undo()
    resumed = _interrupted(cfg, tmp_path)
    _run(cfg, resumed)
    keep = ("kl_window_max", "grad_norm_window_max")
    assert [{k: r[k] for k in keep} for r in _log_rows(resumed)] == [
        {k: r[k] for k in keep} for r in rows
    ]


def _restored(cfg: TrainConfig, run_dir: Path) -> TrainingState:
    from envs.view_bank import ViewBank

    bank = ViewBank.load(cfg.train_bank)
    model = normalised_model_config(cfg.model, bank.config, bank.poses)
    return start_state(dataclasses.replace(cfg, model=model), run_dir, bank.config)


def test_resume_reads_every_part_of_the_saved_state(straight, tmp_path) -> None:
    """The state a resumed run starts from is the saved one, not a fresh one recomputed."""
    cfg, _, _ = straight
    run_dir = _interrupted(cfg, tmp_path)
    scalars, tensors = read_checkpoint(run_dir / CHECKPOINT_NAME)
    state = _restored(cfg, run_dir)
    assert state.iteration == scalars["iteration"] == 5
    assert state.geco.lagrange == scalars["lagrange"] != cfg.lagrange_init
    assert state.geco.constraint_ma == scalars["constraint_ma"] is not None
    assert state.rng.bit_generator.state == scalars["numpy_rng"]
    assert state.rng.bit_generator.state != np.random.default_rng(cfg.seed).bit_generator.state
    assert torch.equal(state.noise.get_state(), tensors["rng.noise"])
    adam = state.optimizer.state_dict()["state"]
    assert float(adam[0]["step"]) == 5.0
    assert torch.equal(adam[0]["exp_avg"], tensors["optim.0.exp_avg"])
    # each part is used: change one in the checkpoint, and the resumed state has it
    state.geco.lagrange, state.iteration = 3.25, 7
    state.rng = np.random.default_rng(99)
    state.noise.manual_seed(99)
    state.save(run_dir / CHECKPOINT_NAME)
    again = _restored(cfg, run_dir)
    assert (again.geco.lagrange, again.iteration) == (3.25, 7)
    assert again.rng.bit_generator.state == np.random.default_rng(99).bit_generator.state
    assert torch.equal(again.noise.get_state(), torch.Generator().manual_seed(99).get_state())


def test_a_kill_after_the_tensors_were_written_resumes_consistently(straight, tmp_path) -> None:
    """Tensors of iteration 10 beside the rest of iteration 5's checkpoint (a kill between
    the writes): the run must not go on from mismatched halves."""
    cfg, straight_dir, _ = straight
    run_dir = _interrupted(cfg, tmp_path)
    shutil.copy(straight_dir / CHECKPOINT_NAME, run_dir / CHECKPOINT_NAME)
    _run(cfg, run_dir)
    assert _same_weights(straight_dir, run_dir)


def test_damaged_or_old_format_training_checkpoints_are_refused(straight, tmp_path) -> None:
    cfg, _, _ = straight
    run_dir = _interrupted(cfg, tmp_path)
    path = run_dir / CHECKPOINT_NAME
    data = bytearray(path.read_bytes())
    data[-100:-36] = bytes(b ^ 0xFF for b in data[-100:-36])
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="damaged"):
        _run(cfg, run_dir)
    (run_dir / "checkpoint.json").write_text("{}")
    with pytest.raises(CheckpointError, match="old two-file format"):
        _run(cfg, run_dir)


def test_init_from_starts_from_the_given_weights(straight, tmp_path) -> None:
    cfg, straight_dir, _ = straight
    second = dataclasses.replace(cfg, init_from=straight_dir / "model", seed=5)
    state = _restored(second, tmp_path)
    start, _ = load_model(straight_dir / "model")
    for (name, x), (_, y) in zip(
        start.state_dict().items(), state.model.state_dict().items(), strict=True
    ):
        torch.testing.assert_close(x, y, msg=name)
    wider = dataclasses.replace(
        second, model=ModelConfig(encoder_channels=(8, 8, 8, 16), decoder_channels=(8, 8, 8, 8))
    )
    with pytest.raises(ValueError, match="another architecture"):
        _restored(wider, tmp_path)


def test_training_refuses_held_out_scenes_as_training_data(straight, tmp_path) -> None:
    cfg, _, _ = straight
    with pytest.raises(ValueError, match=r"cannot be used for training \(train bank\)"):
        _run(dataclasses.replace(cfg, train_bank=cfg.dev_bank), tmp_path / "r")


def test_old_configs_load_and_retired_options_are_refused(straight) -> None:
    cfg, _, _ = straight
    data = config_to_json(cfg)
    assert config_from_json(data) == cfg
    assert config_from_json({**data, "normalise_viewpoints": True, "objective": "prior"}) == cfg
    with pytest.raises(ValueError, match="normalise_viewpoints=False"):
        config_from_json({**data, "normalise_viewpoints": False})
    with pytest.raises(ValueError, match="objective='conditional'"):
        config_from_json({**data, "objective": "conditional"})
    shipped = json.loads((REPO_ROOT / "aif/checkpoints/spatial_default.json").read_text())
    assert config_from_json(shipped["train_config"]).model.architecture == "spatial"


# --- the command line ---------------------------------------------------------------


def _argv(banks: tuple[Path, Path], runs: Path, *extra: str) -> list[str]:
    return [
        "--train-bank", str(banks[0]), "--dev-bank", str(banks[1]), "--runs-dir", str(runs),
        "--batch-scenes", "2", "--eval-every", "2", "--warmup-iterations", "0", "--threads", "1",
        *TINY_MODEL, *extra,
    ]  # fmt: skip


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        run_cli(main, argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    return err


def _only_run(runs: Path) -> Path:
    (run_dir,) = [p for p in runs.iterdir() if p.is_dir()]
    return run_dir


@pytest.mark.parametrize("iterations", ["0", "-3"])
def test_cli_refuses_a_budget_below_one(banks, tmp_path, capsys, iterations) -> None:
    export = tmp_path / "export"
    argv = _argv(banks, tmp_path / "runs", f"--iterations={iterations}", "--export", str(export))
    assert "--iterations must be at least 1" in _refused(argv, capsys)
    assert not export.with_suffix(".json").exists()  # never an untrained model
    assert not (tmp_path / "runs").exists()


def test_cli_records_its_own_arguments_and_refuses_stop_below_saved(banks, tmp_path, capsys):
    argv = _argv(banks, tmp_path / "runs", "--iterations", "4")
    run_cli(main, argv)
    run_dir = _only_run(tmp_path / "runs")
    assert (run_dir / "command.txt").read_text() == shlex.join(
        ["python", "-m", "aif.train", *argv]
    ) + "\n"
    assert run_dir.name.startswith("PandaActiveSearch-v1__gqn__0__")
    export = tmp_path / "export"
    resume = ["--resume", str(run_dir), "--stop-at", "3", "--export", str(export)]
    assert "--stop-at 3 is below the iteration 4" in _refused(resume, capsys)
    assert not export.with_suffix(".json").exists()
    assert "--stop-at ends a resumed run early" in _refused([*argv, "--stop-at", "2"], capsys)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "aif.train", *args],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.slow
def test_cli_trains_resumes_and_exports(banks, tmp_path) -> None:
    runs = tmp_path / "runs"
    first = _cli(*_argv(banks, runs, "--iterations", "4"))
    assert first.returncode == 0, first.stderr
    run_dir = _only_run(runs)
    assert json.loads(first.stdout)["iterations"] == 4
    export = tmp_path / "exported"
    again = _cli("--resume", str(run_dir), "--stop-at", "6", "--export", str(export))
    assert again.returncode == 0, again.stderr
    assert f"resuming {run_dir} from iteration 4" in again.stderr
    _, meta = load_model(export)
    assert meta["metrics"]["iterations"] == 6 and _same_weights(run_dir, export)
    command = (run_dir / "command.txt").read_text().splitlines()
    assert command[0].startswith("python -m aif.train --train-bank")
    assert command[1:] == [
        "# resumed at iteration budget 6:",
        f"python -m aif.train --resume {run_dir} --stop-at 6 --export {export}",
    ]
    assert (tmp_path / "exported_command.txt").read_text().splitlines() == command
    refused = _cli("--resume", str(run_dir), "--stop-at", "5")
    assert refused.returncode == 2
    assert refused.stderr.strip().splitlines() == [
        f"error: --stop-at 5 is below the iteration 6 that {run_dir} was saved at "
        "(rerun with --debug for the traceback)"
    ]


PRESET_MODELS = [
    *[(f"spatial-{level}", level, "aif") for level in ("paper", "lookalike", "large", "zoom")],
    ("gqn-paper", "paper", None),  # no agent loads it: the first stage of gqn_default
    ("gqn-default", "paper", "aif-gqn"),
]


@pytest.mark.parametrize(("name", "level", "agent"), PRESET_MODELS)
def test_presets_are_the_shipped_models_recipes(name: str, level: str, agent: str | None) -> None:
    """The shipped configuration lives in code (issue #26): each preset is the training
    config the shipped model it names recorded (``spatial_default`` per level, the GQNs)."""
    import dataclasses
    import json

    from aif.train_config import PRESETS
    from analysis.agents import AGENTS

    gqn_paper = REPO_ROOT / "aif/checkpoints/gqn_paper"
    stem = AGENTS[agent].checkpoint_for(level) if agent else gqn_paper
    shipped = json.loads(stem.with_suffix(".json").read_text())["train_config"]
    preset = json.loads(json.dumps(dataclasses.asdict(PRESETS[name]()), default=str))
    # where and how it ran (init_from: the stage-2 folder is a run folder, not shipped)
    where = ("runs_dir", "export", "threads", "resume", "stop_at", "init_from", "snapshot_every")
    differ = {
        k: (shipped.get(k), v)
        for k, v in preset.items()
        if k not in where and k != "model" and shipped.get(k) != v
    }
    # the task fills in the viewpoint normalisation and the high views' geometry at training
    derived = (
        "view_half_width",
        "viewpoint_center",
        "viewpoint_scale",
        "high_above_m",
        "high_view_half_width",
    )
    # a field a model predates (the GQNs record no architecture) took its default
    from aif.model import ModelConfig

    model = {**dataclasses.asdict(ModelConfig()), **shipped["model"]}
    differ.update(
        {
            f"model.{k}": (model.get(k), v)
            for k, v in preset["model"].items()
            if k not in derived and json.loads(json.dumps(model.get(k))) != v
        }
    )
    assert not differ
