"""The comparison command: outputs, resume without duplicates, clear refusals."""

from __future__ import annotations

import pandas as pd
import pytest

from analysis.compare import EPISODE_COLUMNS, CompareArgs, compare
from analysis.stats import SUMMARY_COLUMNS, bootstrap_ci
from tests.conftest import held_by_another_thread


def _args(tmp_path, bank_path, agents) -> CompareArgs:
    return CompareArgs(
        out=tmp_path / "cmp",
        scene_seeds="10000-10003",
        agents=agents,
        backend="bank",
        bank=bank_path,
        figures=True,
    )


def test_compare_writes_tables_and_resumes_without_duplicates(small_bank, tmp_path) -> None:
    _, path = small_bank
    summary, table = compare(_args(tmp_path, path, ["grid", "oracle"]))
    out = tmp_path / "cmp"
    episodes = pd.read_csv(out / "episodes.csv")
    assert list(episodes.columns) == EPISODE_COLUMNS
    assert len(episodes) == 8 and list(summary.columns) == SUMMARY_COLUMNS
    assert (out / "table.md").read_text() == table and (out / "steps_ecdf.png").exists()
    assert summary.set_index("agent").loc["oracle", "mean_steps"] == 1.0
    # an interrupted run: drop two rows, run again with one more agent
    episodes.iloc[:-2].to_csv(out / "episodes.csv", index=False)
    compare(_args(tmp_path, path, ["grid", "oracle", "heuristic"]))
    again = pd.read_csv(out / "episodes.csv")
    assert len(again) == 12
    assert not again.duplicated(["agent", "scene_seed"]).any()
    # wall time (and so the row's checksum) differs on a rerun
    timeless = [c for c in EPISODE_COLUMNS if c not in ("decision_s", "row_sha256")]
    pd.testing.assert_frame_equal(
        again[again.agent != "heuristic"]
        .sort_values(["agent", "scene_seed"])
        .reset_index(drop=True)[timeless],
        episodes.sort_values(["agent", "scene_seed"]).reset_index(drop=True)[timeless],
    )


def test_compare_refuses_to_resume_under_other_conditions(
    small_bank, tmp_path, monkeypatch
) -> None:
    _, path = small_bank
    compare(_args(tmp_path, path, ["random"]))
    before = (tmp_path / "cmp" / "episodes.csv").read_text()
    args = _args(tmp_path, path, ["random"])
    args.policy_seed = 7
    with pytest.raises(ValueError, match="other policy_seed"):
        compare(args)
    assert (tmp_path / "cmp" / "episodes.csv").read_text() == before  # nothing lost
    import analysis.run_provenance as provenance_module

    edited = provenance_module.policy_code_sha256()[::-1]  # as if agent code had changed
    monkeypatch.setattr(provenance_module, "policy_code_sha256", lambda: edited)
    with pytest.raises(ValueError, match="other policy_code_sha256"):
        compare(_args(tmp_path, path, ["random"]))
    assert (tmp_path / "cmp" / "episodes.csv").read_text() == before


def test_compare_refuses_unknown_agent_and_train_seeds(small_bank, tmp_path) -> None:
    _, path = small_bank
    with pytest.raises(ValueError, match="unknown agent"):
        compare(_args(tmp_path, path, ["alphago"]))
    args = _args(tmp_path, path, ["grid"])
    args.scene_seeds = "5-7"
    with pytest.raises(ValueError, match="train"):
        compare(args)


def test_comparison_with_aif_reports_the_paired_test(small_bank, tmp_path) -> None:
    _, path = small_bank
    summary, table = compare(_args(tmp_path, path, ["aif", "random", "oracle"]))
    assert list(summary["agent"]) == ["aif", "random", "oracle"]
    assert summary.set_index("agent").loc["aif", "success_rate"] == 1.0
    header, _, *rows = [line for line in table.splitlines() if line.startswith("|")]
    assert "Wilcoxon p" in header
    by_agent = {row.split("|")[1].strip(): row.split("|") for row in rows}
    p_index = [c.strip() for c in header.split("|")].index("Wilcoxon p")
    assert by_agent["aif"][p_index].strip() == ""  # the reference itself
    assert 0 < float(by_agent["random"][p_index]) <= 1
    assert 0 < float(by_agent["oracle"][p_index]) <= 1


def test_bootstrap_interval_brackets_the_mean() -> None:
    values = [1, 2, 3, 4, 10]
    low, high = bootstrap_ci(values, seed=0)
    assert low < 4.0 < high
    assert bootstrap_ci(values, seed=0) == (low, high)


@pytest.mark.parametrize("backend", ["bank", "live"])
def test_worker_threads_give_the_same_episodes(small_bank, tmp_path, backend: str) -> None:
    """Two worker threads with one torch thread each (issue #26: make compare's speed) run
    the same episodes as one worker alone, and write them in the table's order; on the live
    task each worker renders in its own env."""
    from analysis.compare import CompareArgs, compare

    _, bank = small_bank
    live = backend == "live"
    agents = ["random", "grid"] if live else ["random", "grid", "aif", "ppo-lstm", "bayes"]
    scenes = 2 if live else 4
    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        compare(
            CompareArgs(
                out=out,
                scene_seeds=f"10000-{10000 + scenes - 1}",
                agents=agents,
                backend=backend,
                bank=None if live else bank,
                workers=workers,
                figures=False,
            ),
            [],
        )
        runs[workers] = pd.read_csv(out / "episodes.csv").drop(columns=["decision_s", "row_sha256"])
    pd.testing.assert_frame_equal(runs[1], runs[2])
    assert runs[2]["agent"].tolist() == [a for a in agents for _ in range(scenes)]


def test_worker_envs_reset_and_step_under_the_global_stream_lock(small_bank) -> None:
    """ManiSkill's reset forks and reseeds torch's global stream, so a worker thread's env
    resets and steps only while it holds ``GLOBAL_RANDOM_STREAM`` (the lock a sampling PPO
    agent draws under): held by another thread, the reset waits for it."""
    import threading

    from analysis.compare import CompareArgs, SerialEnv, make_workers
    from envs.threads import GLOBAL_RANDOM_STREAM
    from envs.view_bank import ViewBankSearchEnv

    bank, bank_file = small_bank
    env = SerialEnv(ViewBankSearchEnv(bank))
    for call in (lambda: env.reset(seed=10000), lambda: env.step(3)):
        done = threading.Event()
        worker = threading.Thread(target=lambda call=call, done=done: (call(), done.set()))
        with GLOBAL_RANDOM_STREAM:
            worker.start()
            assert not done.wait(1.0)  # waits for the lock
        worker.join(timeout=60)
        assert done.is_set()
    args = CompareArgs(backend="bank", bank=bank_file, search=bank.config)
    workers = make_workers(args, [10000], 2)
    assert all(isinstance(w.env, SerialEnv) for w in workers)  # every worker thread's env


def test_an_episode_that_raises_stops_the_rest_and_is_the_error_raised() -> None:
    """With worker threads, once an episode raises no episode after it starts, and the
    command fails with that episode's error."""
    import threading
    import time as clock

    from analysis.compare import CompareArgs, Worker, run_jobs

    started: list[int] = []
    lock = threading.Lock()

    class FakeWorker(Worker):
        def run(self, args, agent, scenes):
            with lock:
                started.append(scenes[0])
            if scenes[0] == 0:
                raise ValueError("episode 0 broke")
            clock.sleep(0.3)
            return agent, [], 0.0

    workers = [FakeWorker(env=None), FakeWorker(env=None)]
    with pytest.raises(ValueError, match="episode 0 broke"):
        list(run_jobs(CompareArgs(), [("grid", s) for s in range(10)], workers))
    assert 0 in started and set(started) <= {0, 1}  # the one beside it may have started


def test_a_worker_builds_its_policies_under_the_global_stream_lock(
    small_bank, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A model's construction draws its initial weights from torch's global stream, so a
    worker builds an agent's policy only while it holds ``GLOBAL_RANDOM_STREAM``."""
    import analysis.compare as compare_module
    from envs.threads import GLOBAL_RANDOM_STREAM
    from envs.view_bank import ViewBankSearchEnv

    held: list[bool] = []
    build = compare_module.build_policy

    def recording_build(*args, **kwargs):
        held.append(held_by_another_thread(GLOBAL_RANDOM_STREAM))
        return build(*args, **kwargs)

    monkeypatch.setattr(compare_module, "build_policy", recording_build)
    bank, _ = small_bank
    worker = compare_module.Worker(ViewBankSearchEnv(bank))
    args = compare_module.CompareArgs(search=bank.config)
    worker.run(args, "grid", [10000])
    worker.run(args, "grid", [10001])  # built once
    assert held == [True]


@pytest.mark.parametrize(("free", "given", "expected"), [(2, None, 2), (1, None, 1), (2, "1", 1)])
def test_the_command_starts_one_worker_per_free_core(
    monkeypatch: pytest.MonkeyPatch, free: int, given: str | None, expected: int
) -> None:
    """``make compare`` shares its episodes among the free cores, one thread each (issue
    #26), unless told how many workers; beside a busy process it runs in one process."""
    import analysis.compare as compare_module

    seen: list[int | None] = []

    def record_workers(args: CompareArgs, argv: list[str] | None) -> tuple[None, str]:
        seen.append(args.workers)
        return None, ""

    monkeypatch.setattr(compare_module, "configure_threads", lambda: free)
    monkeypatch.setattr(compare_module, "compare", record_workers)
    argv = ["--agents", "grid"] + (["--workers", given] if given else [])
    compare_module.main(argv)
    assert seen == [expected]


def test_a_subset_of_a_split_reads_the_splits_bank(small_bank, tmp_path, monkeypatch) -> None:
    """Scenes that an evaluation split's rendered bank holds run from it, with the same
    episodes as from that bank named outright; a seed it lacks still gets its own bank."""
    import shutil

    _, path = small_bank
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data" / "banks").mkdir(parents=True)
    shutil.copy(path, tmp_path / "data" / "banks" / "dev.npz")  # the paper level's dev bank
    timeless = [c for c in EPISODE_COLUMNS if c not in ("decision_s", "row_sha256")]

    def run(out: str, seeds: str, bank=None) -> pd.DataFrame:
        args = CompareArgs(
            out=tmp_path / out,
            scene_seeds=seeds,
            agents=["heuristic"],
            backend="bank",
            bank=bank,
            figures=False,
        )
        compare(args)
        return pd.read_csv(tmp_path / out / "episodes.csv")[timeless]

    from_split = run("split", "10001-10002")
    assert not (tmp_path / "data" / "banks" / "10001-10002.npz").exists()
    pd.testing.assert_frame_equal(from_split, run("named", "10001-10002", bank=path))
    run("own", "10003-10004")  # 10004 is not in the dev bank: rendered on its own
    assert (tmp_path / "data" / "banks" / "10003-10004.npz").exists()
