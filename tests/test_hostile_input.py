"""Hostile input to the comparison, the view bank and the command lines (issue 13).

Each test is a way a real user lost data or got a wrong number before; all use
freshly rendered view banks (real rendering) and the real commands.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pandas as pd
import pytest

from analysis.compare import CompareArgs, compare
from envs.runs import FolderBusyError, exclusive_folder
from envs.view_bank import CHECKSUMMED_ARRAYS, ViewBank, ViewBankError
from tests.conftest import REPO_ROOT


def _args(out, bank_path, agents, seeds="10000-10003") -> CompareArgs:
    return CompareArgs(
        out=out, scene_seeds=seeds, agents=agents, backend="bank", bank=bank_path, figures=False
    )


def test_a_second_comparison_into_the_same_folder_is_refused(small_bank, tmp_path) -> None:
    _, path = small_bank
    out = tmp_path / "cmp"
    compare(_args(out, path, ["grid"]))
    before = (out / "episodes.csv").read_text()
    held, release = threading.Event(), threading.Event()

    def first_writer() -> None:  # another comparison, still running
        with exclusive_folder(out):
            held.set()
            release.wait(30)

    thread = threading.Thread(target=first_writer)
    thread.start()
    held.wait(30)
    try:
        with pytest.raises(FolderBusyError, match="being written"):
            compare(_args(out, path, ["random"]))
    finally:
        release.set()
        thread.join()
    assert (out / "episodes.csv").read_text() == before  # nothing the first run wrote is lost
    compare(_args(out, path, ["random"]))  # once it has finished, the folder is free again
    assert set(pd.read_csv(out / "episodes.csv")["agent"]) == {"grid", "random"}


def test_two_comparison_processes_never_lose_a_run(small_bank, tmp_path) -> None:
    _, path = small_bank
    out = tmp_path / "cmp"
    command = [sys.executable, "-m", "analysis.compare", "--out", str(out), "--backend", "bank"]
    command += ["--bank", str(path), "--scene-seeds", "10000-10003", "--no-figures", "--agents"]
    procs = [
        subprocess.Popen([*command, agent], cwd=REPO_ROOT, stderr=subprocess.PIPE, text=True)
        for agent in ("random", "grid")
    ]
    results = [(p.wait(120), p.stderr.read() if p.stderr else "") for p in procs]
    episodes = pd.read_csv(out / "episodes.csv")
    finished = {a for a, (rc, _) in zip(("random", "grid"), results, strict=True) if rc == 0}
    refused = [err for rc, err in results if rc != 0]
    assert finished, results
    assert set(episodes["agent"]) == finished  # every run that exited 0 kept its rows
    for err in refused:
        assert "being written" in err and err.strip().count("\n") == 0


def test_episode_seeds_come_from_the_scene_not_its_place_in_the_list(small_bank, tmp_path) -> None:
    _, path = small_bank
    compare(_args(tmp_path / "a", path, ["random"], seeds="10000,10001,10002"))
    compare(_args(tmp_path / "b", path, ["random"], seeds="10002,10001"))
    a = pd.read_csv(tmp_path / "a" / "episodes.csv").set_index("scene_seed")
    b = pd.read_csv(tmp_path / "b" / "episodes.csv").set_index("scene_seed")
    for seed in (10_001, 10_002):
        assert a.loc[seed, "poses"] == b.loc[seed, "poses"]
    # a resume with a longer list keeps exactly what a fresh run would produce
    compare(_args(tmp_path / "b", path, ["random"], seeds="10000-10003"))
    compare(_args(tmp_path / "c", path, ["random"], seeds="10000-10003"))
    resumed = pd.read_csv(tmp_path / "b" / "episodes.csv").set_index("scene_seed").sort_index()
    fresh = pd.read_csv(tmp_path / "c" / "episodes.csv").set_index("scene_seed").sort_index()
    pd.testing.assert_series_equal(resumed["poses"], fresh["poses"])


def test_resume_is_refused_when_a_checkpoint_config_changed(small_bank, tmp_path) -> None:
    import shutil

    from aif.checkpoint import DEFAULT_MODEL

    _, path = small_bank
    stem = tmp_path / "model"
    for suffix in (".json", ".safetensors"):
        shutil.copy(DEFAULT_MODEL.with_suffix(suffix), stem.with_suffix(suffix))
    args = _args(tmp_path / "cmp", path, ["grid"])
    args.model = stem
    compare(args)
    meta = stem.with_suffix(".json")
    meta.write_text(meta.read_text().replace("{", '{"edited": 1, ', 1))  # weights untouched
    with pytest.raises(ValueError, match="checkpoint_sha256"):
        compare(args)


def test_repeated_scenes_and_agents_are_counted_once(small_bank, tmp_path) -> None:
    _, path = small_bank
    with pytest.warns(UserWarning, match="repeats"):
        summary, _ = compare(_args(tmp_path / "s", path, ["random"], seeds="10000,10000,10001"))
    assert int(summary.set_index("agent").loc["random", "n"]) == 2
    with pytest.warns(UserWarning, match="repeats"):
        summary, _ = compare(_args(tmp_path / "a", path, ["random", "random"], seeds="10000-10001"))
    assert len(summary) == 1 and int(summary["n"].iloc[0]) == 2
    assert len(pd.read_csv(tmp_path / "a" / "episodes.csv")) == 2


@pytest.mark.parametrize("name", CHECKSUMMED_ARRAYS)
def test_bank_checksum_covers_every_array_that_decides_an_outcome(
    small_bank, tmp_path, name: str
) -> None:
    _, path = small_bank
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k].copy() for k in data.files}
    array = arrays[name]
    # e.g. goal_index all 0: "success" in one step; an empty array (no distractors on the
    # paper task) gains a row instead
    arrays[name] = np.zeros_like(array) if array.size else np.zeros((len(array), 1, 3))
    edited = tmp_path / f"edited_{name}.npz"
    np.savez_compressed(edited, **arrays)
    with pytest.raises(ViewBankError, match="checksum"):
        ViewBank.load(edited)


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120
    )


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (("analysis.compare", "--scene-seeds", "5-7", "--agents", "grid"), "train"),
        (("analysis.compare", "--scene-seeds", "10000-x", "--agents", "grid"), "scene seed"),
        (("analysis.compare", "--agents", "alphago"), "unknown agent"),
        (("envs.view_bank", "--split", "nonsense", "--out", "/tmp/never.npz"), "scene seed spec"),
    ],
)
def test_command_line_errors_are_one_line(command: tuple[str, ...], message: str) -> None:
    result = _run(*command)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (
            ("envs.view_bank", "--split", "dev", "--out", "x.npz", "--config.spacing-m", "0"),
            "spacing_m",
        ),
        (("analysis.compare", "--policy-seed", "abc"), "policy-seed"),
        (("analysis.compare", "--no-such-flag"), "no-such-flag"),
    ],
)
def test_bad_flags_are_one_line_with_tyros_words(command: tuple[str, ...], message: str) -> None:
    """A flag tyro cannot parse is reported in tyro's words (its panel's text, frame and
    option help dropped: ``envs.runs.panel_line``) on one ``error:`` line, the one convention
    of every command (issue #44), exit status 2, no traceback, nothing on stdout."""
    result = _run(*command)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip() and "WARNING" not in line]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert message in lines[0] and "Traceback" not in result.stderr, result.stderr
    assert result.stdout == ""


def test_debug_flag_shows_the_traceback() -> None:
    result = _run("analysis.compare", "--agents", "alphago", "--debug")
    assert result.returncode != 0 and "Traceback" in result.stderr


def _one_error_line(result: subprocess.CompletedProcess) -> str:
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1, result.stderr
    return errors[0]


@pytest.mark.parametrize(
    ("command", "allowed"),
    [
        (("analysis.sweep", "--num-cpus", "0", "--agents", "grid"), "at least 1"),
        (("analysis.sweep", "train", "--num-cpus", "0", "--dry-run"), "at least 1"),
        (("analysis.sweep", "--agents", "--engine", "local"), "names none; choose from"),
        (("analysis.sweep", "train", "--agents", "--dry-run"), "names none; choose from"),
        (("analysis.sweep", "--policy-seed", "-1", "--agents", "grid"), "non-negative integer"),
        (("analysis.compare", "--agents", "--scene-seeds", "10000"), "names none; choose from"),
        (
            (
                "analysis.compare",
                "--policy-seed",
                "-1",
                "--agents",
                "grid",
                "--scene-seeds",
                "10000",
            ),
            "--policy-seed must be a non-negative integer",
        ),
        (
            ("analysis.compare", "--num-samples", "0", "--agents", "aif", "--scene-seeds", "10000"),
            "--num-samples must be a positive integer",
        ),
    ],
)
def test_odd_arguments_are_refused_saying_what_is_allowed(
    tmp_path, command: tuple[str, ...], allowed: str
) -> None:
    # an output folder of its own: the old code ran an empty comparison into results/
    out = () if command[1] == "train" else ("--out", str(tmp_path / "out"))
    line = _one_error_line(_run(*command, *out))
    assert allowed in line, line
    assert not (tmp_path / "out").exists()  # refused before anything was written


@pytest.mark.parametrize("chunk_size", ["0", "-1"])
def test_bad_chunk_sizes_are_refused_leaving_no_parts_folder(tmp_path, chunk_size: str) -> None:
    out = tmp_path / "bank.npz"
    command = ("envs.view_bank", "--split", "10000", "--out", str(out), "--chunk-size", chunk_size)
    line = _one_error_line(_run(*command))
    assert "--chunk-size must be a positive integer" in line, line
    assert list(tmp_path.iterdir()) == []  # no stale bank.npz.parts


def test_ctrl_c_prints_one_line_and_exits_130(tmp_path) -> None:
    out = tmp_path / "bank.npz"
    command = [sys.executable, "-m", "envs.view_bank", "--split", "10000-10029", "--out", str(out)]
    proc = subprocess.Popen(
        [*command, "--chunk-size", "1"],
        cwd=REPO_ROOT,
        stderr=subprocess.PIPE,
        text=True,
        # a job started in the background (`cmd &`, as CI may be) inherits SIGINT ignored,
        # and Python then never raises KeyboardInterrupt: give the child a terminal's Ctrl-C
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    first_chunk = tmp_path / "bank.npz.parts" / "chunk_00000.npz"
    deadline = time.monotonic() + 240
    while not first_chunk.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)  # wait until it renders chunk after chunk (29 more of one scene each)
    assert first_chunk.exists(), "the command never started rendering"
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    lines = [line for line in stderr.replace("\r", "\n").splitlines() if "interrupted" in line]
    assert len(lines) == 1 and lines[0].startswith("interrupted: "), stderr
    assert "resume" in lines[0]


# --- issue #45: odd settings of the task and of training are refused ---------------------


def test_a_camera_the_task_cannot_honour_is_refused() -> None:
    """``sensor_configs=dict(width=128)`` was accepted and the views stayed 64 px."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the task)

    for given in (dict(width=128), {"hand_camera": dict(fov=1.0)}):
        with pytest.raises(ValueError, match="the task renders at"):
            gym.make("PandaActiveSearch-v1", sensor_configs=given)


def test_two_seeds_for_one_env_and_a_step_after_close_are_refused(live_env) -> None:
    """``reset(seed=[20000, 20001])`` on one env dropped the second seed; a step after
    ``close()`` was an AttributeError deep in ManiSkill."""
    import gymnasium as gym

    import envs

    with pytest.raises(ValueError, match="names 2 scenes for 1 environment"):
        live_env.reset(seed=[20_000, 20_001])
    with pytest.raises(ValueError, match="names 2 scenes for 1 environment"):
        live_env.reset(options={"scene_seed": [20_000, 20_001]})
    obs, _ = live_env.reset(seed=[20_000])  # one seed in a list is one seed
    assert obs["image"].shape == (64, 64, 3)
    env = envs.make_env()
    env.reset(seed=20_000)
    env.close()
    with pytest.raises(gym.error.ClosedEnvironmentError, match="was closed"):
        env.step(3)
    with pytest.raises(gym.error.ClosedEnvironmentError, match="was closed"):
        env.reset(seed=20_000)


def test_training_settings_that_make_no_sense_are_refused(small_bank, tmp_path) -> None:
    """A lagrange minimum above its maximum, a negative PPO reward scale or clip range
    trained without complaint."""
    from aif.train_config import TrainConfig, check_config
    from tests.conftest import tiny_train_config

    with pytest.raises(ValueError, match="lagrange-min <= --lagrange-init <= --lagrange-max"):
        check_config(TrainConfig(lagrange_min=200.0, lagrange_max=100.0))
    with pytest.raises(ValueError, match="lagrange-min"):
        check_config(TrainConfig(lagrange_init=500.0))
    for field, value in (("reward_scale", -0.1), ("clip_range", -0.2), ("clip_range", 0.0)):
        with pytest.raises(ValueError, match=f"--{field.replace('_', '-')} {value}"):
            tiny_train_config(small_bank[1], tmp_path, **{field: value}).check()


HANGING_AGENT = """
import os
import pathlib
import time


class Hang:
    name = "hang"

    def reset(self, target, preferred, seed):
        pass

    def act(self, obs):
        pathlib.Path(os.environ["HANG_MARKER"]).touch()  # it is deciding now
        while True:  # and never answers
            time.sleep(0.5)


def make_agent(config, options):
    return Hang()
"""


def test_ctrl_c_ends_a_comparison_whose_agent_never_answers(small_bank, tmp_path) -> None:
    """Issue #45: with ``--workers 2`` an agent that never returns kept the process alive
    after two SIGINTs; only SIGKILL ended it. Now one Ctrl-C ends it with 130, and the
    rows finished before it (grid's, run first) are kept."""
    import os

    _, bank = small_bank
    (tmp_path / "hang_agent.py").write_text(HANGING_AGENT)
    marker, out = tmp_path / "deciding", tmp_path / "cmp"
    command = [sys.executable, "-m", "analysis.compare", "--agents", "grid"]
    command += ["hang_agent:make_agent", "--workers", "2", "--backend", "bank"]
    command += ["--bank", str(bank), "--scene-seeds", "10000-10003", "--out", str(out)]
    env = {**os.environ, "HANG_MARKER": str(marker)}
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")])
    proc = subprocess.Popen(
        [*command, "--no-figures"],
        cwd=REPO_ROOT,
        env=env,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 240
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert marker.exists(), proc.communicate(timeout=5)[1][-2000:]
    time.sleep(1.0)  # both workers inside the agent's act
    proc.send_signal(signal.SIGINT)
    try:
        _, stderr = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError("one Ctrl-C did not end the comparison") from None
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-2000:]
    kept = pd.read_csv(out / "episodes.csv")
    assert set(kept["agent"]) == {"grid"} and len(kept) == 4
