"""The Ray sweep: a real two-shard sweep on local Ray equals analysis.compare; resume and
provenance; the across-seed statistics on analytic cases."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.agents import AGENTS as REGISTRY
from analysis.compare import CompareArgs, compare
from analysis.seed_stats import (
    improvement_table,
    iqm,
    probability_of_improvement,
    seed_interval,
    steps_matrix,
    two_way_bootstrap,
)
from analysis.sweep import SweepArgs, plan, sweep
from analysis.sweep_shards import BANKS_ENV
from envs.view_bank import ViewBank

SCENES = "10000-10003"
AGENTS = ["grid", "heuristic", "aif", "bayes"]
SEEDS = "0-1"  # the learned agents' shipped training seeds 0 and 1


@pytest.fixture(scope="module")
def banks(tmp_path_factory: pytest.TempPathFactory, small_bank):
    """The shared small dev bank, where the sweep looks for the paper level's bank."""
    _, path = small_bank
    folder = tmp_path_factory.mktemp("banks")
    (folder / "paper").mkdir()
    (folder / "paper" / f"{SCENES}.npz").symlink_to(path)
    return folder


@pytest.fixture(scope="module")
def ray_sweep(tmp_path_factory: pytest.TempPathFactory, banks):
    """The sweep on a local Ray instance, with an empty ``YOLO_BANKS`` folder in its
    environment: its workers read the driver's banks, so none may be copied there."""
    out = tmp_path_factory.mktemp("sweep")
    node_banks = tmp_path_factory.mktemp("node_banks")
    args = SweepArgs(
        agents=[*AGENTS, "ppo"],
        training_seeds=SEEDS,
        scene_seeds=SCENES,
        out=out,
        banks=banks,
        shard_size=2,
        num_cpus=2,
        progress_bar=False,
    )
    import ray

    put_bytes: list[int] = []  # sizes of the bytes objects the driver put in the object store
    real_put = ray.put

    def spy(value, *a, **k):
        if isinstance(value, bytes):
            put_bytes.append(len(value))
        return real_put(value, *a, **k)

    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(BANKS_ENV, str(node_banks))
        patch.setattr(ray, "put", spy)
        table = sweep(args, [])
    assert put_bytes == [], "a local instance's sweep put bank bytes in the object store"
    return args, table, node_banks


def test_ray_sweep_equals_compare(ray_sweep, small_bank, tmp_path) -> None:
    args, table, node_banks = ray_sweep
    # a local instance runs on the driver's machine: no bank went through the object store
    assert list(node_banks.iterdir()) == []
    shards = sorted(p.name for p in (args.out / "shards").glob("*.csv"))
    # two shards of two scenes per run: grid, heuristic, bayes once; aif and ppo per seed
    assert len(shards) == 2 * (3 + 2 + 2)
    every = pd.read_csv(args.out / "episodes.csv")
    assert len(every) == 4 * 7 and set(every["level"]) == {"paper"}
    assert every[every["agent"] == "aif"]["training_seed"].tolist() == [0] * 4 + [1] * 4
    assert every[every["agent"] == "grid"]["training_seed"].isna().all()
    seeds = pd.read_csv(args.out / "seeds.csv").set_index("agent")
    assert seeds.loc["ppo", "n_seeds"] == 2 and len(seeds.loc["ppo", "seed_means"].split()) == 2
    ppo = every[every["agent"] == "ppo"]
    assert seeds.loc["ppo", "mean_of_means"] == pytest.approx(ppo["steps"].mean())
    improvement = pd.read_csv(args.out / "improvement.csv").set_index("agent")
    assert set(improvement.index) == {"grid", "heuristic", "bayes", "ppo"}
    assert improvement.loc["grid", "p_reference_better"] > 0.5  # aif beats grid search
    # what analysis.compare runs: the default checkpoints (training seed 0)
    episodes = every[every["training_seed"].fillna(0) == 0]
    episodes = episodes[episodes["agent"] != "ppo"]
    _, bank = small_bank
    compare(
        CompareArgs(
            out=tmp_path / "cmp",
            scene_seeds=SCENES,
            agents=AGENTS,
            backend="bank",
            bank=bank,
            figures=False,
        ),
        [],
    )
    reference = pd.read_csv(tmp_path / "cmp" / "episodes.csv")
    key = ["agent", "scene_seed"]
    cols = ["steps", "success", "poses", "goal_index", "target"]
    mine = episodes.set_index(key).sort_index()[cols]
    theirs = reference.set_index(key).sort_index()[cols]
    pd.testing.assert_frame_equal(mine, theirs)
    for agent in ["grid", "heuristic", "bayes"]:
        expected = theirs.loc[agent]["steps"].mean()
        assert seeds.loc[agent, "mean_of_means"] == pytest.approx(expected)
    assert "| paper | aif | 2 |" in table and "| paper | grid | 1 |" in table


def _ray_node(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """One Ray node in the foreground (``--block``) in its own session, so that stopping
    it stops what it started and no other Ray on the machine."""
    ray = Path(sys.executable).with_name("ray")
    flags = ["--num-cpus", "1", "--object-store-memory", "100000000", "--block"]
    if "--head" in args:
        flags += ["--include-dashboard", "false", "--disable-usage-stats"]
    return subprocess.Popen(
        [str(ray), "start", *args, *flags],
        env=env,
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _stop(node: subprocess.Popen) -> None:
    """Stop one node (SIGTERM to its session, SIGKILL if it does not go in 60 s)."""
    try:
        os.killpg(node.pid, signal.SIGTERM)
        node.wait(timeout=60)
    except ProcessLookupError:
        pass  # already gone
    except subprocess.TimeoutExpired:
        os.killpg(node.pid, signal.SIGKILL)
        node.wait(timeout=30)


def _wait_for_nodes(address: str, count: int, timeout_s: float = 90.0) -> None:
    import ray

    deadline = time.monotonic() + timeout_s
    ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        while sum(node["Alive"] for node in ray.nodes()) < count:
            if time.monotonic() > deadline:
                raise TimeoutError(f"the Ray cluster at {address} has not {count} nodes")
            time.sleep(0.5)
    finally:
        ray.shutdown()


def test_two_node_cluster_gives_the_local_episodes_and_feeds_a_node_without_banks(
    ray_sweep, tmp_path
) -> None:
    """A real cluster on this machine: a head node and a second node joining it, one CPU
    each; the second keeps its banks in an empty folder (YOLO_BANKS), so it lacks the bank
    and must take the driver's copy. The sweep, joined with --address, gives the local
    Ray run's episodes."""
    local, _, _ = ray_sweep
    with socket.socket() as probe:  # a free port for the head node
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    address = f"127.0.0.1:{port}"
    env = {**os.environ, "RAY_worker_niceness": "0"}
    env.pop(BANKS_ENV, None)
    node_banks = tmp_path / "node2_banks"
    nodes = [_ray_node(["--head", "--port", str(port)], env, tmp_path / "head.log")]
    try:
        _wait_for_nodes(address, 1)
        nodes.append(
            _ray_node(
                ["--address", address], {**env, BANKS_ENV: str(node_banks)}, tmp_path / "node2.log"
            )
        )
        _wait_for_nodes(address, 2)
        agents = ["grid", "heuristic", "aif"]
        args = SweepArgs(
            **{
                **vars(local),
                "out": tmp_path / "cluster",
                "agents": agents,
                "training_seeds": "0",
                "shard_size": 1,
                "num_cpus": None,
                "address": address,
            }
        )
        sweep(args, [])
    finally:
        for node in reversed(nodes):  # the joining node first, while the head still answers
            _stop(node)
        # `ray start` left the head's address for plain ray.init() calls to join: not ours
        current = Path("/tmp/ray/ray_current_cluster")
        if current.exists() and str(port) in current.read_text():
            current.unlink()
    fetched = node_banks / "paper" / f"{SCENES}.npz"
    assert fetched.exists(), "no shard ran on the node without banks"
    driver_bank = ViewBank.load(local.banks / "paper" / f"{SCENES}.npz")
    assert ViewBank.load(fetched).checksum() == driver_bank.checksum()
    key, cols = ["agent", "scene_seed"], ["steps", "success", "poses", "goal_index", "target"]
    mine = pd.read_csv(args.out / "episodes.csv").set_index(key).sort_index()[cols]
    every = pd.read_csv(local.out / "episodes.csv")
    every = every[every["agent"].isin(agents) & (every["training_seed"].fillna(0) == 0)]
    pd.testing.assert_frame_equal(mine, every.set_index(key).sort_index()[cols])


def test_resume_reruns_only_what_is_missing(ray_sweep, tmp_path) -> None:
    args, _, _ = ray_sweep
    before = pd.read_csv(args.out / "episodes.csv")
    out = tmp_path / "copy"
    import shutil

    shutil.copytree(args.out, out)
    lost = sorted((out / "shards").glob("paper__heuristic__*.csv"))[0]
    lost.unlink()
    kept = {p: p.stat().st_mtime_ns for p in (out / "shards").glob("*.csv")}
    resumed = SweepArgs(**{**vars(args), "out": out, "engine": "local", "shard_size": 3})
    before_commits = json.loads((out / "commits.json").read_text())
    with pytest.MonkeyPatch.context() as patch:  # the resume runs at another commit
        patch.setattr("analysis.sweep.git_commit", lambda: "0ther0commit")
        sweep(resumed, [])
    commits = json.loads((out / "commits.json").read_text())
    assert commits["paper/heuristic/None"] == [
        *before_commits["paper/heuristic/None"],
        "0ther0commit",
    ]
    assert {k: v for k, v in commits.items() if k != "paper/heuristic/None"} == {
        k: v for k, v in before_commits.items() if k != "paper/heuristic/None"
    }
    after = pd.read_csv(out / "episodes.csv")
    # wall time per decision: the one field a rerun changes (and so the row's checksum)
    timing = ["decision_s", "row_sha256"]
    pd.testing.assert_frame_equal(before.drop(columns=timing), after.drop(columns=timing))
    assert lost.exists()  # the two missing scenes ran again, as one shard
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # nothing else reran


def test_resume_with_other_conditions_is_refused(ray_sweep, tmp_path) -> None:
    args, _, _ = ray_sweep
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(args.out, out)
    changed = SweepArgs(**{**vars(args), "out": out, "engine": "local", "policy_seed": 1})
    with pytest.raises(ValueError, match="policy_seed"):
        sweep(changed, [])
    extended = SweepArgs(**{**vars(args), "out": out, "engine": "local", "agents": ["random"]})
    sweep(extended, [])  # a new agent in the same folder is an extension, not a mismatch
    assert set(pd.read_csv(out / "episodes.csv")["agent"]) == {"random"}
    with pytest.raises(ValueError, match="analysis.compare"):
        plan(SweepArgs(agents=["zoo"], scene_seeds=SCENES))


def test_a_sweeps_recorded_commit_wins_and_a_contradicting_one_is_refused() -> None:
    from analysis.heldout import sweep_commits
    from envs.errors import UserError

    episodes = pd.DataFrame({"sweep": ["a", "b", "b"], "ran_commit": ["abc", None, None]})
    assert sweep_commits(episodes, {"b": "def"}) == ["abc", "def", "def"]
    assert sweep_commits(episodes, default="123") == ["abc", "123", "123"]
    with pytest.raises(UserError, match="recorded that commit abc ran it, not def"):
        sweep_commits(episodes, {"a": "def"})


def test_plan_refuses_bad_input(banks) -> None:
    with pytest.raises(ValueError, match="training seed"):
        plan(SweepArgs(agents=["aif"], training_seeds="50-99", scene_seeds=SCENES))
    with pytest.warns(UserWarning, match="has only training seeds"):
        runs, _ = plan(SweepArgs(agents=["ppo"], training_seeds="0-99", scene_seeds=SCENES))
    assert [seed for _, _, seed in runs] == REGISTRY["ppo"].training_seeds("paper")
    with pytest.raises(ValueError, match="'train' split"):
        plan(SweepArgs(agents=["grid"], scene_seeds="0-3"))
    with pytest.raises(ValueError, match="shard-size"):
        plan(SweepArgs(agents=["grid"], shard_size=0))
    with pytest.raises(ValueError, match="--num-cpus"):
        plan(SweepArgs(agents=["grid"], num_cpus=1, address="auto"))
    runs, _ = plan(SweepArgs(agents=["grid", "aif"], training_seeds="0", scene_seeds=SCENES))
    assert runs == [("paper", "grid", None), ("paper", "aif", 0)]


def test_across_seed_statistics_on_analytic_cases() -> None:
    # X always one step better than Y on every scene: P(X better) = 1; identical: 1/2
    x = np.array([[2.0, 3.0, 4.0], [2.0, 3.0, 4.0]])
    assert probability_of_improvement(x, x + 1) == 1.0
    assert probability_of_improvement(x, x) == 0.5
    assert probability_of_improvement(x + 1, x) == 0.0
    # one seed of X ties Y, the other beats it: (1 + 0.5) / 2 on each scene
    assert probability_of_improvement(np.array([[1.0], [2.0]]), np.array([[2.0]])) == 0.75
    # t-interval of seed means 1, 2, 3: mean 2, half-width t(0.975, 2) * 1 / sqrt(3)
    low, high = seed_interval(np.array([1.0, 2.0, 3.0]))
    assert (low + high) / 2 == pytest.approx(2.0)
    assert high - 2.0 == pytest.approx(4.302653 / np.sqrt(3), rel=1e-5)
    assert np.isnan(seed_interval(np.array([3.0]))[0])
    # the IQM drops the top and bottom quarter: of 1..8 it is the mean of 3..6
    assert iqm(np.arange(1.0, 9.0)) == 4.5
    episodes = pd.DataFrame(
        dict(training_seed=[0, 0, 1, 1, 1], scene_seed=[5, 6, 5, 6, 7], steps=[1, 2, 3, 4, 9])
    )
    steps, seeds, scenes = steps_matrix(episodes)
    assert seeds == [0, 1] and steps.tolist() == [[1, 2], [3, 4]]  # scene 7: not every seed
    assert scenes == [5, 6]
    with pytest.raises(ValueError, match="lacks scene"):
        steps_matrix(episodes, [5, 6, 7])
    with pytest.raises(ValueError):
        steps_matrix(pd.concat([episodes, episodes.iloc[:1]]))  # a repeated episode
    # two agents whose missing episodes differ are compared on the scenes both ran fully
    twin = episodes.assign(steps=[1, 2, 3, 4, 1])
    table = improvement_table(
        pd.concat(
            [
                episodes.assign(agent="aif", level="paper"),
                twin.drop(index=4).assign(agent="ppo", level="paper"),
            ]
        )
    )
    assert table["n_scenes"].tolist() == [2] and table["p_reference_better"].tolist() == [0.5]
    # the two-way bootstrap of a constant is that constant; of one seed, a scene bootstrap
    assert two_way_bootstrap(np.full((3, 4), 2.0), iqm) == (2.0, 2.0)
    low, high = two_way_bootstrap(np.array([[1.0, 2.0, 3.0, 10.0]]), np.mean)
    assert 1.0 <= low < 4.0 < high <= 10.0
    assert seed_interval(np.array([3.0, 3.0])) == (3.0, 3.0)


def test_train_sweep_runs_the_recipe_per_seed_on_ray(small_bank, tmp_path) -> None:
    from analysis.sweep_train import TrainSweepArgs, train_sweep

    _, bank = small_bank
    recipes = tmp_path / "recipes.toml"
    tiny = [
        "baselines.ppo", "train", "--total-timesteps", "128", "--n-envs", "2", "--n-steps",
        "64", "--batch-size", "64", "--n-epochs", "1", "--eval-freq", "128", "--train-scenes",
        "10000-10001", "--eval-scenes", "10002-10003", "--train-bank", str(bank), "--dev-bank",
        str(bank), "--no-progress-bar",
    ]  # fmt: skip
    recipes.write_text(
        f'[ppo.paper]\ncommand = {tiny!r}\nruns_dir_flag = "--output-dir"\n'.replace("'", '"')
        + 'export_command = ["baselines.ppo", "export"]\n'
    )
    args = TrainSweepArgs(
        agents=["ppo"],
        training_seeds="5-6",
        runs_dir=tmp_path / "runs",
        recipes=recipes,
        num_cpus=2,
    )
    done = train_sweep(args)
    assert sorted(line.split(":")[0] for line in done) == ["ppo/paper/seed 5", "ppo/paper/seed 6"]
    for seed in (5, 6):
        (run,) = (tmp_path / "runs" / "paper").glob(f"PandaActiveSearch-v1__ppo__{seed}__*")
        assert (run / "model.zip").is_file() and (run / "command.txt").is_file()
        assert (
            f"--seed {seed}" in (tmp_path / "runs" / "paper" / f"ppo__seed{seed}.log").read_text()
        )
    shipped = TrainSweepArgs(**{**vars(args), "ship": True, "dry_run": True})
    (line, _) = train_sweep(shipped)
    assert line.endswith("--to " + str(REGISTRY["ppo"].checkpoint_for("paper", 5).with_suffix("")))
    with pytest.raises(ValueError, match="no training recipe"):
        train_sweep(TrainSweepArgs(**{**vars(args), "agents": ["grid"]}))


def test_heldout_reports_an_agent_over_the_policy_seeds_of_its_sweeps(banks, tmp_path) -> None:
    """Two sweeps under policy seeds 0 and 1 (issue #23: stochastic agents over several
    seeds): the tables keep seed 0, the spread table and a record per seed hold both."""
    from analysis.heldout import main as heldout

    folders = []
    for seed in (0, 1):
        out = tmp_path / f"p{seed}"
        sweep(
            SweepArgs(
                agents=["random", "grid"],
                scene_seeds=SCENES,
                out=out,
                banks=banks,
                engine="local",
                policy_seed=seed,
                progress_bar=False,
            ),
            [],
        )
        folders.append(out)
    tables = tmp_path / "tables"
    heldout(["--sweeps", *map(str, folders), "--out", str(tables)])
    spread = pd.read_csv(tables / "heldout_policy_seeds.csv")
    assert list(spread["agent"]) == ["random"] and spread["scenes"].item() == 4  # grid: same
    runs = [pd.read_csv(f / "episodes.csv") for f in folders]
    means = [run[run["agent"] == "random"]["steps"].mean() for run in runs]
    assert spread["steps_per_seed"].item() == " ".join(f"{m:.2f}" for m in means)
    summary = pd.read_csv(tables / "heldout_summary.csv").set_index("agent")
    assert summary.loc["random", "mean_steps"] == pytest.approx(means[0])  # seed 0's
    names = sorted(p.name for p in (tables / "records").glob("*.json"))
    assert names == [
        "paper__grid.json",
        "paper__grid__policy1.json",
        "paper__random.json",
        "paper__random__policy1.json",
    ]
    assert "Across policy seeds" in (tables / "heldout_paper.md").read_text()


def test_training_seeds_tables_a_sweeps_seeds_against_its_heldout_record(
    banks, tmp_path, capsys
) -> None:
    """A real sweep of ppo over training seeds 0-1 (and grid, without training): its seed 0
    made the held-out record, seed 1 becomes its own record and joins the across-seed
    tables; a sweep without seed 0 is refused, and so is a seed 0 that the record lacks."""
    from analysis.heldout import main as heldout
    from analysis.records import read_record
    from analysis.training_seeds import main as training_seeds
    from envs.errors import UserError

    def run(out: Path, seeds: str) -> pd.DataFrame:
        args = SweepArgs(
            agents=["ppo", "grid"],
            training_seeds=seeds,
            scene_seeds=SCENES,
            out=out,
            banks=banks,
            engine="local",
            progress_bar=False,
        )
        sweep(args, [])
        return pd.read_csv(out / "episodes.csv")

    episodes = run(tmp_path / "both", SEEDS)
    from envs.runs import git_commit

    commits_path = tmp_path / "both" / "commits.json"
    commits = json.loads(commits_path.read_text())
    assert commits == {k: [git_commit()] for k in ("paper/ppo/0", "paper/ppo/1", "paper/grid/None")}
    # the records name the commit the sweep recorded, not the checkout that tabulates it
    commits["paper/ppo/1"] = ["feedface0000"]
    commits_path.write_text(json.dumps(commits))
    heldout(["--sweeps", str(tmp_path / "both"), "--out", str(tmp_path / "heldout")])
    out = tmp_path / "seeds"
    common = ["--heldout-records", str(tmp_path / "heldout" / "records"), "--out", str(out)]
    training_seeds(["--sweeps", str(tmp_path / "both"), *common])
    assert "left out (no training, or a policy seed other than 0): grid" in capsys.readouterr().out
    assert sorted(p.name for p in (out / "records").glob("*.json")) == ["paper__ppo__train1.json"]
    record = read_record(out / "records" / "paper__ppo__train1.json")
    seed1 = episodes[(episodes["agent"] == "ppo") & (episodes["training_seed"] == 1)]
    assert record.training_seed == 1
    assert record.commit == "feedface0000"
    assert record.episodes["steps"] == seed1.sort_values("scene_seed")["steps"].tolist()
    summary = pd.read_csv(out / "seeds_summary.csv").set_index("agent")
    ppo = episodes[episodes["agent"] == "ppo"].groupby("training_seed")["steps"].mean()
    assert summary.loc["ppo", "n_seeds"] == 2 and summary.loc["grid", "n_seeds"] == 1
    assert summary.loc["ppo", "seed_means"] == " ".join(f"{m:.3f}" for m in ppo)
    # rebuilt from its own records (the default <out>/records): the same tables
    before = (out / "seeds_summary.csv").read_bytes()
    training_seeds(common)
    assert (out / "seeds_summary.csv").read_bytes() == before
    run(tmp_path / "one", "1")
    with pytest.raises(UserError, match="lacks training seed 0"):
        training_seeds(["--sweeps", str(tmp_path / "one"), *common])
    lying = tmp_path / "heldout" / "records" / "paper__ppo.json"
    data = json.loads(lying.read_text())
    steps = data["episodes"]["steps"]
    data["episodes"]["steps"] = [s + 1 for s in steps]
    lying.write_text(json.dumps(data))
    with pytest.raises(UserError, match="steps \\d+ but \\d+ poses"):  # refused on read now
        read_record(lying)
    # a record whose episodes are valid, but not the ones its sweep ran: one step each
    goals = data["episodes"]["goal_index"]
    data["episodes"].update(steps=[1] * len(goals), success=[True] * len(goals))
    data["episodes"]["poses"] = [str(g) for g in goals]
    lying.write_text(json.dumps(data))
    assert read_record(lying).episodes["steps"] != steps
    with pytest.raises(UserError, match=r"differ from its held-out record on \d scene"):
        training_seeds(["--sweeps", str(tmp_path / "both"), *common])
