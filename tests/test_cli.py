"""The commands as users run them: subprocesses on tiny inputs (real rendering)."""

from __future__ import annotations

import shlex
import subprocess
import sys

import pandas as pd

from envs.view_bank import ViewBank
from tests.conftest import REPO_ROOT


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=300
    )


def test_view_bank_command_renders_a_bank(tmp_path, config) -> None:
    out = tmp_path / "bank.npz"
    command = ("envs.view_bank", "--split", "10010-10011", "--out", str(out), "--chunk-size", "1")
    result = _run(*command)
    assert result.returncode == 0, result.stderr
    bank = ViewBank.load(out, expect=config)
    assert bank.seeds.tolist() == [10_010, 10_011] and bank.images.shape[1] == 25
    assert "wrote" in result.stderr and not (tmp_path / "bank.npz.parts").exists()


def test_compare_command_writes_its_folder_and_resumes(small_bank, tmp_path) -> None:
    _, path = small_bank
    out = tmp_path / "cmp"
    args = ["analysis.compare", "--out", str(out), "--backend", "bank", "--bank", str(path)]
    args += ["--scene-seeds", "10000-10003", "--no-figures", "--agents", "grid", "heuristic"]
    result = _run(*args)
    assert result.returncode == 0, result.stderr
    for name in ("episodes.csv", "summary.csv", "table.md", "provenance.json", "args.json"):
        assert (out / name).exists(), name
    assert shlex.split((out / "command.txt").read_text())[1:] == ["-m", *args]
    assert "| heuristic |" in result.stdout
    episodes = pd.read_csv(out / "episodes.csv")
    episodes.iloc[:-3].to_csv(out / "episodes.csv", index=False)  # as if killed
    result = _run(*args)
    assert result.returncode == 0, result.stderr
    resumed = pd.read_csv(out / "episodes.csv")
    assert len(resumed) == 8 and not resumed.duplicated(["agent", "scene_seed"]).any()
    key = ["agent", "scene_seed", "steps", "poses"]
    pd.testing.assert_frame_equal(
        resumed.sort_values(key[:2]).reset_index(drop=True)[key],
        episodes.sort_values(key[:2]).reset_index(drop=True)[key],
    )


BAD_ARGUMENTS = {
    "analysis.heldout": ["--records", "/nonexistent/records"],
    "analysis.report": ["--records", "/nonexistent/records"],
    "analysis.training_seeds": ["--sweeps", "/nonexistent/sweep"],
    "analysis.golden": ["--level", "no-such-level"],
    "aif.checkpoint": ["--seal"],
    "analysis.rescore": ["/nonexistent/records"],
    "analysis.compare": ["--workers", "x"],
    "analysis.sweep": ["train", "--training-seeds", "4-1"],
    "baselines.ppo": ["train", "--n-envs", "x"],
    "analysis.selection": ["score", "--training-seed", "0", "--level", "moon"],
}
"""A mistake a user makes with an entry point; every other one gets an unknown flag (these
exited 1, some with a 29-line traceback, or printed tyro's 5-line panel: issues #44, #45)."""


def entry_points() -> list[str]:
    """Every module of the suite's packages that runs as ``python -m``."""
    found = []
    for package in ("envs", "aif", "baselines", "analysis"):
        for path in sorted((REPO_ROOT / package).rglob("*.py")):
            if '__name__ == "__main__"' in path.read_text():
                parts = path.relative_to(REPO_ROOT).with_suffix("").parts
                found.append(".".join(parts[:-1] if parts[-1] == "__main__" else parts))
    return found


def test_every_entry_point_refuses_a_bad_argument_in_one_line() -> None:
    """Exit 2 and one line, ``error: ...``, naming what was wrong; nothing on stdout."""
    modules = entry_points()
    assert len(modules) >= 20 and "baselines.ppo" in modules
    results = {}
    for batch in (modules[: len(modules) // 2], modules[len(modules) // 2 :]):
        running = {
            module: subprocess.Popen(
                [sys.executable, "-m", module, *BAD_ARGUMENTS.get(module, ["--no-such-flag"])],
                cwd=REPO_ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for module in batch
        }
        results.update({m: (p, *p.communicate(timeout=300)) for m, p in running.items()})
    for module, (process, out, err) in results.items():
        lines = [line for line in err.splitlines() if line.strip() and "WARNING" not in line]
        assert process.returncode == 2, (module, err[-2000:])
        assert len(lines) == 1 and lines[0].startswith("error: "), (module, err[-2000:])
        bad = BAD_ARGUMENTS.get(module, ["--no-such-flag"])[-1]
        assert bad in lines[0] or "unrecognized arguments" in lines[0], (module, lines[0])
        assert out == "", (module, out)


def test_only_a_user_error_is_one_line_a_numpy_or_os_error_keeps_its_traceback(capsys) -> None:
    import numpy as np
    import pytest

    from envs.errors import MissingFileError, UserError
    from envs.runs import run_cli

    def refuses(argv: list[str]) -> None:
        raise UserError("--level moon: choose from paper, lookalike, large, zoom")

    with pytest.raises(SystemExit) as exit_info:
        run_cli(refuses, [])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.splitlines() == [
        "error: --level moon: choose from paper, lookalike, large, zoom "
        "(rerun with --debug for the traceback)"
    ]
    with pytest.raises(SystemExit):  # a file the user named is theirs to fix
        run_cli(lambda argv: (_ for _ in ()).throw(MissingFileError("no view bank at x")), [])
    for bug in (
        lambda argv: np.zeros(4).reshape(3),  # numpy's ValueError: a bug, not the user's
        lambda argv: open("/nonexistent/dir/file"),  # an OSError no command checked for
        lambda argv: np.linalg.inv(np.zeros((2, 2))),
    ):
        with pytest.raises((ValueError, OSError)):
            run_cli(bug, [])


def test_a_missing_checkpoint_or_an_output_file_in_the_way_is_a_user_error(tmp_path) -> None:
    """Refused in one line where it used to reach a bare FileNotFoundError/FileExistsError."""
    from pathlib import Path

    import pytest

    from analysis.agents import AGENTS, BuildOptions
    from analysis.run_provenance import checkpoint_sha256
    from envs.errors import UserError
    from envs.runs import exclusive_folder

    with pytest.raises(UserError, match="no checkpoint file"):
        checkpoint_sha256(AGENTS["aif"], BuildOptions(model=Path("/nonexistent/model")))
    with pytest.raises(UserError, match="no checkpoint file"):
        checkpoint_sha256(AGENTS["ppo"], BuildOptions(ppo=Path("/nonexistent/ppo.zip")))
    blocker = tmp_path / "out"
    blocker.write_text("a file")
    with pytest.raises(UserError, match="is a file"), exclusive_folder(blocker):
        pass
    assert blocker.read_text() == "a file"
