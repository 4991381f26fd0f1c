"""Resume integrity and hostile input to training (issue 24, items 4-6).

- Non-finite training: NaN, infinite or non-positive step sizes are refused; a run whose
  loss or weights become NaN stops with an error; no model with such weights is ever
  saved, exported or loaded.
- An edited ``config.json`` is refused on resume, its changed fields named.
- A PPO checkpoint carries its variant (derived from the zip itself for shipped ones)
  and is refused under another variant's name.

Everything runs on freshly rendered view banks and the real commands.
"""

from __future__ import annotations

import io
import json
import math
import shutil
import zipfile
from pathlib import Path

import pytest
import torch

from aif.checkpoint import GQN_MODEL, CheckpointError, load_model, save_model
from aif.train import main as aif_main
from baselines.ppo.callbacks import FiniteTrainingCallback, TrainingDivergedError
from baselines.ppo.cli import main as ppo_main
from baselines.ppo.policy import DEFAULT_CHECKPOINT, PPOCheckpointError, load_ppo, saved_variant
from baselines.ppo.train import build_ppo, explicit_argv, train, training_envs
from envs.io import sha256_bytes
from envs.runs import (
    CONFIG_CHECKSUM_NAME,
    RunConfigChangedError,
    read_run_config,
    run_cli,
    write_run_files,
)
from tests.conftest import tiny_train_config

CHECKPOINTS = DEFAULT_CHECKPOINT.parent
TINY_MODEL = ["--model.encoder-channels", "8", "8", "8", "8"]
TINY_MODEL += ["--model.decoder-channels", "8", "8", "8", "8"]


@pytest.fixture(scope="module")
def train_bank(tmp_path_factory, config) -> Path:
    """A view bank of one train-split scene (the generative model trains on it)."""
    from envs.view_bank import render_bank

    path = tmp_path_factory.mktemp("integrity_bank") / "train_one.npz"
    render_bank([0], config, path, progress=False)
    return path


def _aif_argv(train_bank: Path, dev_bank: Path, runs: Path, *extra: str) -> list[str]:
    return [
        "--train-bank", str(train_bank), "--dev-bank", str(dev_bank), "--runs-dir", str(runs),
        "--batch-scenes", "2", "--eval-every", "2", "--warmup-iterations", "0", "--threads", "1",
        "--iterations", "2", *TINY_MODEL, *extra,
    ]  # fmt: skip


def _refused(main, argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The one-line error of a command that must exit with status 2."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        run_cli(main, argv)
    assert exc.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert "error: " in last, last
    return last[last.index("error: ") :]  # a progress bar's last redraw may precede it


def _only_run(runs: Path) -> Path:
    (run_dir,) = [p for p in runs.iterdir() if p.is_dir()]
    return run_dir


# --- 4. non-finite training ---------------------------------------------------------


@pytest.mark.parametrize(
    ("flag", "value"),
    [
        ("--learning-rate", "inf"),
        ("--learning-rate", "nan"),
        ("--learning-rate", "0"),
        ("--learning-rate", "-0.001"),
        ("--max-grad-norm", "nan"),
        ("--max-grad-norm", "inf"),
        ("--max-grad-norm", "0"),
    ],
)
def test_aif_train_refuses_non_finite_or_non_positive_step_sizes(
    train_bank, small_bank, tmp_path, capsys, flag, value
) -> None:
    runs = tmp_path / "runs"
    argv = _aif_argv(train_bank, small_bank[1], runs, flag, value)
    assert flag in _refused(aif_main, argv, capsys)
    assert not runs.exists()  # refused before a run folder is made


def test_aif_training_that_diverges_stops_and_saves_no_model(
    train_bank, small_bank, tmp_path, capsys
) -> None:
    """A finite but absurd learning rate: the loss turns NaN at the second step."""
    runs, export = tmp_path / "runs", tmp_path / "export"
    argv = _aif_argv(train_bank, small_bank[1], runs, "--learning-rate", "1e30")
    argv += ["--iterations", "4", "--export", str(export)]
    err = _refused(aif_main, argv, capsys)
    assert "training diverged at iteration 1: the loss is nan" in err
    run_dir = _only_run(runs)
    assert not list(run_dir.glob("*.safetensors"))  # no model, no training checkpoint
    assert not export.with_suffix(".json").exists()


def _nan_copy_of(stem: Path, out: Path) -> Path:
    """``stem`` copied to ``out`` with one weight NaN, its checksums made to match again
    (so only the weights' values are wrong, as in a model saved from a diverged run)."""
    model, meta = load_model(stem)
    tensors = model.state_dict()
    name = next(iter(tensors))
    tensors[name].view(-1)[0] = float("nan")
    from safetensors.torch import save as save_safetensors

    weights = save_safetensors({k: v.contiguous() for k, v in tensors.items()})
    out.with_suffix(".safetensors").write_bytes(weights)
    meta["checksums"]["weights_sha256"] = sha256_bytes(weights)
    out.with_suffix(".json").write_text(json.dumps(meta))
    return out


def test_generative_models_with_non_finite_weights_are_never_saved_or_loaded(tmp_path) -> None:
    nan_model = _nan_copy_of(GQN_MODEL, tmp_path / "nan_model")
    with pytest.raises(CheckpointError, match="1 of .* values NaN or infinite"):
        load_model(nan_model)
    model, meta = load_model(GQN_MODEL)
    with torch.no_grad():
        next(model.parameters()).view(-1)[0] = float("inf")
    from envs.config import SearchConfig

    with pytest.raises(CheckpointError, match="NaN or infinite"):
        save_model(tmp_path / "saved", model, SearchConfig.from_dict(meta["search_config"]))
    assert not list(tmp_path.glob("saved*"))


@pytest.mark.parametrize(
    "override",
    [
        dict(learning_rate=math.inf),
        dict(learning_rate=math.nan),
        dict(max_grad_norm=math.nan),
        dict(max_grad_norm=math.inf),
        dict(max_grad_norm=0.0),
    ],
)
def test_ppo_train_refuses_non_finite_or_non_positive_step_sizes(
    small_bank, tmp_path, capsys, override
) -> None:
    out = tmp_path / "runs"
    argv = explicit_argv(tiny_train_config(small_bank[1], out, **override))
    (name,) = override
    assert f"--{name.replace('_', '-')}" in _refused(ppo_main, argv, capsys)
    assert not out.exists()


def test_ppo_training_that_diverges_stops_and_saves_no_model(small_bank, tmp_path) -> None:
    """A finite but absurd learning rate: the policy's logits overflow in the first update."""
    out = tmp_path / "runs"
    with pytest.raises(TrainingDivergedError, match="PPO training diverged after 128 env steps"):
        train(tiny_train_config(small_bank[1], out, learning_rate=1e30))
    assert not (_only_run(out) / "model.zip").exists()


def test_ppo_training_stops_once_an_update_leaves_a_non_finite_weight(small_bank) -> None:
    """The check after every update (SB3 would go on training a policy with NaN weights)."""
    bank, _ = small_bank
    config = tiny_train_config(Path("unused"), Path("unused"))
    model = build_ppo(config, training_envs(config, bank, [0, 1]), seed=0)
    with torch.no_grad():
        model.policy.value_net.weight[0, 0] = float("nan")  # as a diverged update leaves it
    with pytest.raises(TrainingDivergedError, match="1 of .* policy weights are NaN"):
        model.learn(64, callback=FiniteTrainingCallback())


def _zip_with_nan_weight(source: Path, out: Path) -> Path:
    """A copy of PPO zip ``source`` (and its JSON) with one policy weight NaN."""
    with zipfile.ZipFile(source) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    weights = torch.load(io.BytesIO(members["policy.pth"]), weights_only=True)
    weights[next(iter(weights))].view(-1)[0] = float("nan")
    buffer = io.BytesIO()
    torch.save(weights, buffer)
    members["policy.pth"] = buffer.getvalue()
    with zipfile.ZipFile(out, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    shutil.copy(source.with_suffix(".json"), out.with_suffix(".json"))
    return out


def test_ppo_checkpoints_with_non_finite_weights_are_never_loaded(tmp_path) -> None:
    path = _zip_with_nan_weight(DEFAULT_CHECKPOINT, tmp_path / "nan_ppo.zip")
    with pytest.raises(PPOCheckpointError, match="values NaN or infinite"):
        load_ppo(path)


# --- 5. --resume and an edited config.json -------------------------------------------


def test_aif_resume_refuses_an_edited_config_naming_the_changed_fields(
    train_bank, small_bank, tmp_path, capsys
) -> None:
    runs = tmp_path / "runs"
    run_cli(aif_main, _aif_argv(train_bank, small_bank[1], runs))
    run_dir = _only_run(runs)
    config_path, command_path = run_dir / "config.json", run_dir / "command.txt"
    original, command = config_path.read_text(), command_path.read_text()
    edited = json.loads(original)
    edited.update(learning_rate=0.01, seed=7, batch_scenes=3)
    config_path.write_text(json.dumps(edited))
    err = _refused(aif_main, ["--resume", str(run_dir)], capsys)
    assert "changed fields: batch_scenes, learning_rate, seed" in err
    assert json.loads(config_path.read_text()) == edited  # nothing recorded as the run's
    assert command_path.read_text() == command
    config_path.write_text(original)  # the edit undone: it resumes
    run_cli(aif_main, ["--resume", str(run_dir)])
    assert "# resumed at iteration budget 2:" in command_path.read_text()


def test_run_config_checksums_name_nested_added_and_removed_fields(tmp_path) -> None:
    config = dict(seed=0, train=dict(learning_rate=3e-4, net=[32, 64]), task="x")
    write_run_files(tmp_path, config, "tests", [])
    assert read_run_config(tmp_path) == config
    edited = dict(seed=0, train=dict(learning_rate=3e-4, net=[32, 65]), extra=1)
    (tmp_path / "config.json").write_text(json.dumps(edited))
    with pytest.raises(RunConfigChangedError, match=r"changed fields: extra, task, train\.net\)"):
        read_run_config(tmp_path)
    (tmp_path / CONFIG_CHECKSUM_NAME).unlink()  # a folder whose checksums are gone
    with pytest.raises(RunConfigChangedError, match="cannot be told apart"):
        read_run_config(tmp_path)


def test_ppo_run_folders_checksum_their_config(small_bank, tmp_path) -> None:
    out = tmp_path / "runs"
    with pytest.raises(TrainingDivergedError):  # the run folder is written before training
        train(tiny_train_config(small_bank[1], out, learning_rate=1e30))
    run_dir = _only_run(out)
    config = read_run_config(run_dir)
    assert config["train"]["learning_rate"] == 1e30
    config["train"]["learning_rate"] = 3e-4
    (run_dir / "config.json").write_text(json.dumps(config))
    with pytest.raises(RunConfigChangedError, match=r"changed fields: train\.learning_rate\)"):
        read_run_config(run_dir)


# --- 6. a PPO checkpoint carries its variant ------------------------------------------


def test_shipped_ppo_checkpoints_carry_their_variant() -> None:
    """Derived from the zip itself (``ppo_default.json`` predates the ``agent`` field)."""
    zips = sorted(CHECKPOINTS.rglob("*.zip"))
    assert len(zips) >= 12
    for path in zips:
        expected = path.stem.split("_default")[0].replace("_", "-")
        assert saved_variant(path).name == expected, path
        recorded = json.loads(path.with_suffix(".json").read_text()).get("agent")
        assert recorded in (None, expected), path


@pytest.mark.parametrize("name", ["ppo_lstm_default.zip", "ppo_mask_default.zip"])
def test_ppo_flag_refuses_another_variants_checkpoint(small_bank, tmp_path, capsys, name) -> None:
    from analysis.compare import main as compare_main

    argv = ["--agents", "ppo", "--ppo", str(CHECKPOINTS / name), "--backend", "bank"]
    argv += ["--bank", str(small_bank[1]), "--scene-seeds", "10000-10001", "--no-figures"]
    argv += ["--out", str(tmp_path / "cmp")]
    variant = name.split("_default")[0].replace("_", "-")
    err = _refused(compare_main, argv, capsys)
    assert f"holds a {variant} model, not a ppo one" in err
    assert not (tmp_path / "cmp" / "episodes.csv").exists()


def test_a_model_json_beside_another_variants_zip_is_refused(tmp_path) -> None:
    """``ppo``'s weights fit ``ppo-mask``'s network: only the zip's saved classes tell."""
    path = tmp_path / "model.zip"
    shutil.copy(DEFAULT_CHECKPOINT, path)
    shutil.copy(CHECKPOINTS / "ppo_mask_default.json", path.with_suffix(".json"))
    with pytest.raises(PPOCheckpointError, match="says its model is ppo-mask, but .* ppo model"):
        load_ppo(path)
    # a JSON from before the agent was recorded: the zip's own variant is used
    shutil.copy(CHECKPOINTS / "ppo_lstm_default.zip", path)
    shutil.copy(CHECKPOINTS / "ppo_default.json", path.with_suffix(".json"))
    assert load_ppo(path).name == "ppo-lstm"


# --- issue #45: held-out scenes are never training or selection data --------------------


@pytest.fixture(scope="module")
def test_split_bank(tmp_path_factory, config) -> Path:
    """A view bank of one scene of the test split, under a name that hides it."""
    from envs.view_bank import render_bank

    path = tmp_path_factory.mktemp("heldout_bank") / "train_more.npz"
    render_bank([30_000], config, path, progress=False)
    return path


def test_aif_train_refuses_test_scenes_in_its_train_or_dev_bank(
    train_bank, test_split_bank, small_bank, tmp_path, capsys
) -> None:
    runs = tmp_path / "runs"
    as_train = _refused(aif_main, _aif_argv(test_split_bank, small_bank[1], runs), capsys)
    assert "'test' split" in as_train and "training" in as_train
    as_dev = _refused(aif_main, _aif_argv(train_bank, test_split_bank, runs), capsys)
    assert "'test' split" in as_dev and "model selection" in as_dev
    assert not runs.exists()


@pytest.mark.parametrize("field", ["train_scenes", "eval_scenes"])
def test_ppo_train_refuses_test_scenes(small_bank, tmp_path, capsys, field) -> None:
    out = tmp_path / "runs"
    argv = explicit_argv(tiny_train_config(small_bank[1], out, **{field: "30000-30004"}))
    assert "'test' split" in _refused(ppo_main, argv, capsys)
    assert not out.exists()


def test_a_missing_bank_renders_only_as_its_levels_bank(tmp_path) -> None:
    """A preset's missing bank is rendered with the configuration of the level whose bank
    path it is (lookalike's, not the paper level's as before); a path that is no level's
    bank is refused rather than rendered with a guessed configuration."""
    from aif.train_data import bank_level, load_or_render
    from envs.errors import UserError
    from envs.levels import bank_path

    assert bank_level(bank_path("lookalike", "dev"), "dev") == "lookalike"
    assert bank_level(bank_path("zoom", "train-large"), "train-large") == "zoom"
    assert bank_level(Path("data/banks/train_large.npz"), "train-large") == "paper"
    assert bank_level(bank_path("lookalike", "dev"), "train") is None  # another split's
    with pytest.raises(UserError, match="no level's dev bank"):
        load_or_render(tmp_path / "dev.npz", "dev")
    assert not (tmp_path / "dev.npz").exists()
