"""Choose the learned agent's model by the task's own measure, and find stuck runs (#47).

    python -m analysis.selection score --level zoom --training-seed 2     # its shipped model
    python -m analysis.selection score --level zoom --training-seed 5 --run runs/select/zoom/<run>
    python -m analysis.selection judge                                    # -> selection.md
    python -m analysis.selection ship --level zoom --training-seed 5 --run runs/select/zoom/<run>

The rule, written before any run it judges was scored (2026-12-25), and never looking at
the ``validation`` or ``test`` scenes:

1. **Score.** A model's score is ``aif``'s mean expected regret (``analysis.regret``, exact
   on every level) over the 300 ``select`` scenes (``envs.splits.SPLITS``), policy seed 0,
   on the level's view bank of them. Expected regret scores each decision against the
   limit's best one from the same belief, so it is free of scene luck: it needs far fewer
   scenes than mean steps to rank two models.
2. **Checkpoint.** A run's candidates are its snapshots from ``CANDIDATE_FROM`` of its budget
   on (``TrainConfig.snapshot_every``: every fifth, so 60%, 80% and the final model). The
   run keeps the candidate with the lowest score; a tie keeps the later one. A run that
   predates snapshots has one candidate, its final model.
3. **Restart.** A run is *stuck* when its kept score is above ``STUCK_FACTOR`` times the
   median kept score of the level's first ``FIRST_RUNS`` runs (training seeds 0-4). A stuck
   run is rejected and the recipe is trained again with the next unused training seed
   (5, 6, ...), until ``FIRST_RUNS`` runs are accepted. The shipped runs are the accepted
   ones, under their own training seeds (the seed reproduces them); every rejected run is
   listed in ``selection.md`` with its reason.

Scores are kept in ``docs/results/selection/scores.csv`` (one row per candidate, with the
model's checksum); ``judge`` applies rules 2 and 3 to it and writes ``selection.md``.
"""

from __future__ import annotations

import fcntl
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Annotated, NamedTuple

import pandas as pd
import tyro

from analysis.per_seed import STUCK_FACTOR
from envs.errors import MissingFileError, UserError
from envs.levels import LEVELS, Level, bank_path, get_level
from envs.splits import SPLITS

SPLIT = "select"
"""The scenes that score a model (never trained on, never in a table)."""
POLICY_SEED = 0
"""The ``aif`` policy seed of every score."""
CANDIDATE_FROM = 0.6
"""A snapshot is a candidate from this fraction of its run's budget on."""
# A run is stuck above STUCK_FACTOR times the median of the level's first runs: the factor
# the per-seed table flags a stuck seed by on the test split (#47's goal), one constant.
FIRST_RUNS = 5
"""How many runs a level ships, and how many first runs (seeds 0..4) set the median."""
REPO = Path(__file__).resolve().parent.parent
SCORES = Path("docs/results/selection/scores.csv")
REPORT = Path("docs/results/selection/selection.md")
COLUMNS = [
    "level",
    "training_seed",
    "iteration",
    "budget",
    "candidate",
    "weights_sha256",
    "scenes",
    "expected_regret",
    "mean_steps",
]

__all__ = [
    "Candidate",
    "Verdict",
    "judge_level",
    "keep_candidate",
    "main",
    "score_model",
]


class Candidate(NamedTuple):
    """One scored model of a run."""

    iteration: int
    """Its training iteration."""
    score: float
    """``aif``'s mean expected regret on the ``select`` scenes."""
    stem: str
    """Its checkpoint stem."""


class Verdict(NamedTuple):
    """What the rule made of one run."""

    training_seed: int
    kept: Candidate
    accepted: bool
    reason: str


def keep_candidate(candidates: Sequence[Candidate]) -> Candidate:
    """Rule 2: the lowest score, a tie going to the later iteration."""
    if not candidates:
        raise UserError("a run needs at least one scored candidate")
    return min(candidates, key=lambda c: (c.score, -c.iteration))


def judge_level(runs: Mapping[int, Sequence[Candidate]]) -> list[Verdict]:
    """Rule 3 over one level's runs, by training seed: the stuck ones rejected against the
    median of seeds ``0..FIRST_RUNS-1``, and runs past the first ``FIRST_RUNS`` accepted
    marked as not needed. Refuses a level whose first runs are not all scored."""
    first = list(range(FIRST_RUNS))
    missing = [s for s in first if s not in runs]
    if missing:
        raise UserError(
            f"the rule needs the first {FIRST_RUNS} runs scored; missing seeds {missing}"
        )
    kept = {seed: keep_candidate(cands) for seed, cands in runs.items()}
    median = statistics.median(kept[s].score for s in first)
    limit = STUCK_FACTOR * median
    verdicts, accepted = [], 0
    for seed in sorted(kept):
        k = kept[seed]
        if accepted >= FIRST_RUNS:
            verdicts.append(
                Verdict(seed, k, False, f"not needed: {FIRST_RUNS} runs accepted before it")
            )
        elif k.score > limit:
            reason = f"stuck: {k.score:.3f} > {STUCK_FACTOR} x median {median:.3f} = {limit:.3f}"
            verdicts.append(Verdict(seed, k, False, reason))
        else:
            accepted += 1
            verdicts.append(Verdict(seed, k, True, f"{k.score:.3f} <= {limit:.3f}"))
    return verdicts


def score_model(
    level: Level,
    stem: Path,
    progress: bool = True,
    seeds: Sequence[int] | None = None,
    bank: Path | None = None,
) -> tuple[float, float, int]:
    """Rule 1: (mean expected regret, mean steps, scenes) of ``aif`` with the model at
    ``stem`` on ``level``'s ``select`` bank (rendered once if missing). ``seeds`` and
    ``bank`` replace the split and its bank (tests score a handful of scenes)."""
    from analysis.api import evaluate

    spec = SPLIT if seeds is None else ",".join(str(s) for s in seeds)
    bank = bank_path(level.name, SPLIT) if bank is None else bank
    result = evaluate(
        "aif",
        level=level.name,
        scene_seeds=spec,
        backend="bank",
        bank=bank,
        policy_seed=POLICY_SEED,
        progress=progress,
        model=stem,
    )
    summary = result.summary.iloc[0]  # its expected regret: analysis.regret, exact
    return float(summary["expected_regret"]), float(summary["mean_steps"]), len(result.episodes)


def run_candidates(run: Path) -> list[tuple[int, int, Path]]:
    """(iteration, budget, stem) of a run folder's candidates under rule 2."""
    from aif.train import SNAPSHOTS
    from aif.train_config import config_from_json
    from envs.runs import read_run_config

    budget = config_from_json(read_run_config(run)).iterations
    stems = sorted((run / SNAPSHOTS).glob("model_*.json"))
    found = [(int(p.stem.split("_")[1]), p.with_suffix("")) for p in stems]
    chosen = [(it, budget, stem) for it, stem in found if it >= CANDIDATE_FROM * budget]
    if not chosen:
        raise MissingFileError(
            f"{run} keeps no snapshot from {CANDIDATE_FROM:.0%} of its budget on"
        )
    return chosen


def shipped_seeds(level: Level) -> list[int]:
    """The training seeds of ``aif``'s map model shipped on ``level``."""
    from analysis.agents import AGENTS

    return AGENTS["aif"].training_seeds(level.name)


def shipped_candidate(level: Level, seed: int) -> tuple[int, int, Path]:
    """(iteration, budget, stem) of the shipped ``aif`` model of ``seed`` on ``level``."""
    import json

    from analysis.agents import AGENTS

    stem = AGENTS["aif"].checkpoint_for(level.name, seed)
    if stem is None or not stem.with_suffix(".json").exists():
        raise MissingFileError(f"no shipped aif model of training seed {seed} on {level.name!r}")
    meta = json.loads(stem.with_suffix(".json").read_text())
    budget = int(meta["train_config"]["iterations"])
    return budget, budget, stem


@dataclass
class Score:
    """Score the candidates of one run on the ``select`` scenes and record them in scores.csv
    (a candidate whose weights are scored there already is skipped)."""

    level: str
    """Task level."""
    training_seed: int
    """The run's training seed."""
    run: Path | None = None
    """Its run folder (its snapshots are the candidates); None: the shipped model of that seed."""
    scores: Path = SCORES
    """The scores file (rows of the same level, seed and iteration are replaced)."""
    threads: int = 1
    """torch and render threads (1: two scorings run side by side on two cores)."""


@dataclass
class Judge:
    """Apply the checkpoint and restart rules to scores.csv and write the report."""

    scores: Path = SCORES
    """The scores file."""
    out: Path = REPORT
    """The report to write."""
    levels: list[str] = field(default_factory=lambda: list(LEVELS))
    """Levels to judge (those with scores)."""


def repo_relative(stem: str | Path) -> str:
    """A checkpoint stem as the scores file names it: relative to the repository when in it."""
    path = Path(stem).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


@dataclass
class Ship:
    """Ship an accepted run's kept candidate as ``aif``'s checkpoint of its training seed,
    with the run's log and command beside it (a rejected run is refused)."""

    level: str
    """Task level."""
    training_seed: int
    """The run's training seed."""
    run: Path
    """Its run folder."""
    scores: Path = SCORES
    """The scores file (rule 2 and 3 are applied to it)."""
    to: Path | None = None
    """Checkpoint stem to write (None: ``aif``'s shipped one of that seed on the level)."""


def read_scores(path: Path) -> pd.DataFrame:
    if not path.exists():
        return pd.DataFrame(columns=COLUMNS)
    frame = pd.read_csv(path)
    if list(frame.columns) != COLUMNS:
        raise UserError(f"{path} has columns {list(frame.columns)}, expected {COLUMNS}")
    return frame


def score(args: Score) -> pd.DataFrame:
    """Score a run's candidates and merge them into the scores file; returns the new rows."""
    from envs.io import atomic_write_text
    from envs.runs import file_sha256
    from envs.threads import configure_threads

    level = get_level(args.level)
    configure_threads(args.threads)
    if args.training_seed < 0:
        raise UserError(f"--training-seed must be non-negative, got {args.training_seed}")
    found = run_candidates(args.run) if args.run else [shipped_candidate(level, args.training_seed)]
    old = read_scores(args.scores)
    rows = []
    done = set(old["weights_sha256"]) if len(old) else set()
    for iteration, budget, stem in found:
        if file_sha256(stem.with_suffix(".safetensors")) in done:  # scored already
            continue
        regret, steps, scenes = score_model(level, stem)
        rows.append(
            dict(
                level=level.name,
                training_seed=args.training_seed,
                iteration=iteration,
                budget=budget,
                candidate=repo_relative(stem),
                weights_sha256=file_sha256(stem.with_suffix(".safetensors")),
                scenes=scenes,
                expected_regret=round(regret, 6),
                mean_steps=round(steps, 6),
            )
        )
    new = pd.DataFrame(rows, columns=COLUMNS)
    key = ["level", "training_seed", "iteration"]
    args.scores.parent.mkdir(parents=True, exist_ok=True)
    with open(args.scores.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # two scorings side by side: neither loses rows
        old = read_scores(args.scores)
        if len(old):
            old = old[~old.set_index(key).index.isin(new.set_index(key).index)]
        merged = pd.concat([old, new] if len(old) else [new], ignore_index=True)
        merged = merged.sort_values(key, kind="stable")
        merged["candidate"] = merged["candidate"].map(repo_relative)
        atomic_write_text(args.scores, merged.to_csv(index=False))
    return new


def verdicts_of(frame: pd.DataFrame, level: str) -> list[Verdict]:
    rows = frame[frame["level"] == level]
    runs: dict[int, list[Candidate]] = {}
    for r in rows.itertuples():
        runs.setdefault(int(r.training_seed), []).append(
            Candidate(int(r.iteration), float(r.expected_regret), str(r.candidate))
        )
    return judge_level(runs)


def judge(args: Judge) -> str:
    """The report's Markdown (also written to ``args.out``)."""
    from envs.io import atomic_write_text

    frame = read_scores(args.scores)
    lines = [
        "# Model selection of `aif`'s map model (generated by `python -m analysis.selection judge`)",
        "",
        f"Rule (analysis/selection.py): score = `aif`'s mean expected regret on the {len(SPLITS[SPLIT])} "
        f"`{SPLIT}` scenes; a run keeps its best candidate (snapshots from {CANDIDATE_FROM:.0%} "
        f"of its budget on); a run is stuck above {STUCK_FACTOR} x the median of seeds "
        f"0-{FIRST_RUNS - 1}, and is replaced by the next training seed.",
        "",
    ]
    for name in args.levels:
        level = get_level(name)
        if not (frame["level"] == level.name).any():
            continue
        lines += [
            f"## {level.name}",
            "",
            "| training seed | kept iteration | candidates | expected regret | verdict |",
            "|---:|---:|---:|---:|---|",
        ]
        counts = frame[frame["level"] == level.name].groupby("training_seed").size()
        verdicts = verdicts_of(frame, level.name)
        for v in verdicts:
            verdict = "accepted" if v.accepted else "rejected"
            if v.reason.startswith("not needed"):
                verdict = "not shipped"
            lines.append(
                f"| {v.training_seed} | {v.kept.iteration} | {counts[v.training_seed]} | "
                f"{v.kept.score:.3f} | {verdict} ({v.reason}) |"
            )
        accepted = [v.training_seed for v in verdicts if v.accepted]
        shipped = shipped_seeds(level)
        lines += ["", f"Accepted: seeds {accepted}; shipped: seeds {shipped}."]
        if len(accepted) < FIRST_RUNS:
            following = max(v.training_seed for v in verdicts) + 1
            lines.append(
                f"Needs {FIRST_RUNS - len(accepted)} more accepted run(s): train seed {following} "
                "by the recipe, score it, judge."
            )
        lines.append("")
    text = "\n".join(lines)
    atomic_write_text(args.out, text)
    return text


def _copy(source: Path, target: Path) -> None:
    target.write_bytes(source.read_bytes())


def ship(args: Ship) -> Path:
    """Copy the kept candidate of an accepted run to its shipped checkpoint, with the run's
    log and command beside it; returns the stem."""
    from aif.checkpoint import load_model
    from analysis.agents import AGENTS
    from envs.io import atomic_write, atomic_write_text
    from envs.runs import file_sha256

    level = get_level(args.level)
    found = verdicts_of(read_scores(args.scores), level.name)
    verdict = next((v for v in found if v.training_seed == args.training_seed), None)
    what = f"training seed {args.training_seed} on {level.name!r}"
    if verdict is None:
        raise UserError(f"{what} has no score in {args.scores}")
    if not verdict.accepted:
        raise UserError(f"{what} was not accepted: {verdict.reason}")
    stem = REPO / verdict.kept.stem
    if not stem.resolve().is_relative_to(args.run.resolve()):
        raise UserError(f"the kept candidate {verdict.kept.stem} is not of the run {args.run}")
    target = args.to or AGENTS["aif"].checkpoint_for(level.name, args.training_seed)
    assert target is not None
    if target.with_suffix(".json").exists():
        raise UserError(f"{target} is shipped already; remove it first to replace it")
    load_model(stem, expect=level.config)  # verified before anything is written
    final = args.run / "model"
    if final.with_suffix(".json").exists() and file_sha256(
        final.with_suffix(".safetensors")
    ) == file_sha256(stem.with_suffix(".safetensors")):
        stem = final  # the same weights, with the finished run's metrics
    target.parent.mkdir(parents=True, exist_ok=True)
    for suffix in (".safetensors", ".json"):
        source = stem.with_suffix(suffix)
        atomic_write(target.with_suffix(suffix), partial(_copy, source))
    if file_sha256(target.with_suffix(".safetensors")) != file_sha256(
        stem.with_suffix(".safetensors")
    ):
        raise UserError(f"{target}: the copy differs from {stem}")
    for name in ("train_log.csv", "command.txt"):
        atomic_write_text(target.with_name(f"{target.name}_{name}"), (args.run / name).read_text())
    return target


def main(argv: list[str]) -> None:
    from envs.runs import parse_args

    spec = (
        Annotated[Score, tyro.conf.subcommand("score")]
        | Annotated[Judge, tyro.conf.subcommand("judge")]
        | Annotated[Ship, tyro.conf.subcommand("ship")]
    )
    args = parse_args(spec, argv, "analysis.selection")
    if isinstance(args, Score):
        print(score(args).to_string(index=False))
    elif isinstance(args, Ship):
        print(f"shipped {ship(args)}")
    else:
        print(judge(args))


if __name__ == "__main__":
    from envs.runs import run_cli

    run_cli(main)
