"""Where an agent's expected regret comes from, phase by phase, over its training seeds.

    python -m analysis.regret_phases                       # aif, ppo, heuristic-template
    python -m analysis.regret_phases --agents aif --levels zoom

Reads the shipped result records of the 300 ``test`` scenes (``docs/results/records``:
training seed 0; ``docs/results/seeds/records``: seeds 1-4) and splits each episode's
decision gaps ``Q*(b, a) - V*(b)`` (``analysis.regret``: ``b`` the perfect-perception
belief after the views so far) by what the belief knew when the decision was made:

- ``opening``: the first decision (nothing seen yet);
- ``search``: the later decisions before any view showed the target;
- ``reach``: the decisions after a view showed it (one step to its pose is optimal, so
  every gap here is a detour).

Each episode's three parts must sum to the expected regret its record holds (refused
otherwise: the record is not of these scenes or this scoring). Per (level, agent, training
seed): the mean of each part over the episodes, and the share of episodes that detour once
the target is in view, and where those detours' first step goes: onto a same-colour
look-alike of the target, onto another object, or to an empty cell (perfect perception
would have gone to the target). Writes ``regret_phases.csv`` (one row per seed) and
``regret_phases.md`` (mean over seeds, with the seeds' range, beside issue #25's goal: 0.10
steps on ``paper``, a tenth of ``bayes``'s expected steps on the other levels) under
``--out`` (default ``docs/results/seeds``). ``--check`` changes nothing and exits 1 if the
files are out of date. Deterministic: no random draws.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
from tqdm import tqdm

from analysis.records import merge, record_files
from analysis.regret import Limit, limit_expected_steps
from baselines.bayes import decision_gaps, object_cells, replay_beliefs, scene_facts
from envs.errors import UserError
from envs.io import file_part, write_generated
from envs.levels import LEVELS, get_level
from envs.runs import parse_args, run_cli
from envs.scene import sample_scene

__all__ = [
    "Detour",
    "PhaseGaps",
    "episodes_of",
    "markdown",
    "phase_gaps",
    "phase_table",
    "regret_goal",
]

HELDOUT_RECORDS = Path("docs/results/records")
SEED_RECORDS = Path("docs/results/seeds/records")
OUT = Path("docs/results/seeds")
DEFAULT_AGENTS = ("aif", "ppo", "heuristic-template")
GOAL_SHARE_OF_LIMIT = 0.10
"""Issue #25's expected-regret goal as a share of ``bayes``'s expected steps, on a level
without a fixed goal (``Level.regret_goal_steps``: paper's is 0.10 steps)."""
SUM_TOLERANCE_STEPS = 1e-9
"""How far an episode's phases may sum from its recorded expected regret (rounding only)."""


class Detour(StrEnum):
    """Where an episode's first step after a view showed the target went, if not to it."""

    SAME_COLOUR = "same colour"
    """Onto the cell of one of the target's same-colour look-alikes."""
    OTHER_OBJECT = "other object"
    """Onto the cell of an object of another colour."""
    EMPTY = "empty"
    """Onto a cell without an object."""
    HIGH_POSE = "high pose"
    """Up to a high pose (levels with high poses)."""


class PhaseGaps(NamedTuple):
    """One episode's decision gaps summed by phase."""

    opening_steps: float
    """The first decision's gap (expected steps above the optimum)."""
    search_steps: float
    """The later decisions' before a view showed the target."""
    reach_steps: float
    """The decisions' after a view showed it (each gap a detour)."""
    detour: Detour | None
    """Where the first step after the target was in view went (None: straight to it, or
    the episode never saw it or ended there)."""

    @property
    def total_steps(self) -> float:
        """The episode's expected regret: the three parts' sum."""
        return self.opening_steps + self.search_steps + self.reach_steps


def phase_gaps(limit: Limit, scene_seed: int, target: int, poses: list[int]) -> PhaseGaps:
    """The gaps of an episode that looked from ``poses`` on scene ``scene_seed`` (target
    colour ``target``), summed over its opening, its search and its reach."""
    config = limit.config
    scene = sample_scene(int(scene_seed), config)
    facts = scene_facts(scene, config, int(target))
    planner = limit.planner(int(target))
    gaps = decision_gaps(planner, facts, poses, config)
    beliefs = replay_beliefs(planner, facts, poses, config)[:-1]  # what each decision knew
    opening = gaps[0] if gaps else 0.0
    search = sum(g for g, b in zip(gaps[1:], beliefs[1:], strict=True) if not b.located)
    reach = sum(g for g, b in zip(gaps[1:], beliefs[1:], strict=True) if b.located)
    located = [i for i, b in enumerate(beliefs) if b.located]
    detour = None
    if located and poses[located[0]] != facts.goal:
        step = poses[located[0]]
        if config.is_high(step):
            detour = Detour.HIGH_POSE
        elif step in facts.same_colour:
            detour = Detour.SAME_COLOUR
        elif step in set(int(c) for c in object_cells(scene, config)):
            detour = Detour.OTHER_OBJECT
        else:
            detour = Detour.EMPTY
    return PhaseGaps(float(opening), float(search), float(reach), detour)


def regret_goal(level: str, scene_seeds: list[int]) -> float:
    """Issue #25's expected-regret goal on ``level`` over ``scene_seeds``, in steps."""
    fixed = get_level(level).regret_goal_steps
    if fixed is not None:
        return fixed
    bayes = limit_expected_steps(Limit.of_level(level), scene_seeds)
    return GOAL_SHARE_OF_LIMIT * float(np.mean(bayes))


def episodes_of(levels: list[str], agents: list[str], folders: list[Path]) -> pd.DataFrame:
    """The policy-seed-0 episodes of ``agents`` on ``levels`` in the records of ``folders``."""
    # record files are named <level>__<agent>[__...].json (analysis.records.write_record)
    names = {f: f.stem.split("__") for f in record_files(folders)}
    encoded = {file_part(a) for a in agents}
    files = [f for f, n in names.items() if len(n) > 1 and n[0] in levels and n[1] in encoded]
    if not files:
        raise UserError(f"no result records of {agents} on {levels} in {[str(f) for f in folders]}")
    episodes, _ = merge(files)
    return episodes[episodes["policy_seed"] == 0].reset_index(drop=True)


def phase_table(episodes: pd.DataFrame, progress: bool = True) -> pd.DataFrame:
    """One row per (level, agent, training seed): its episodes' mean gap per phase, their
    total, the share of episodes that detour once the target is in view, and the steps."""
    rows = []
    groups = episodes.groupby(["level", "agent", "training_seed"], sort=False)
    for (level, agent, seed), group in tqdm(groups, desc="regret phases", disable=not progress):
        limit = Limit.of_level(str(level))
        parts = []
        for ep in group.itertuples():
            gaps = phase_gaps(
                limit, ep.scene_seed, ep.target, [int(p) for p in str(ep.poses).split()]
            )
            if abs(gaps.total_steps - ep.expected_regret) > SUM_TOLERANCE_STEPS:
                raise UserError(
                    f"{level} {agent} training seed {seed} scene {ep.scene_seed}: its phases sum "
                    f"to {gaps.total_steps:.6f}, its record holds {ep.expected_regret:.6f}; the "
                    "record was scored otherwise: rescore it (python -m analysis.rescore)"
                )
            parts.append(gaps)
        table = np.array([[g.opening_steps, g.search_steps, g.reach_steps] for g in parts])
        detours = [g.detour for g in parts if g.detour is not None]
        rows.append(
            dict(
                level=level,
                agent=agent,
                training_seed=int(seed),
                episodes=len(parts),
                mean_steps=float(group["steps"].mean()),
                opening_steps=table[:, 0].mean(),
                search_steps=table[:, 1].mean(),
                reach_steps=table[:, 2].mean(),
                expected_regret_steps=table.sum(axis=1).mean(),
                detour_share=len(detours) / len(parts),
                detours_onto_same_colour=_share(detours, Detour.SAME_COLOUR),
                detours_onto_other_object=_share(detours, Detour.OTHER_OBJECT),
                detours_to_high_pose=_share(detours, Detour.HIGH_POSE),
            )
        )
    out = pd.DataFrame(rows)
    out["level"] = pd.Categorical(out["level"], categories=list(LEVELS), ordered=True)
    out = out.sort_values(["level", "agent", "training_seed"], kind="stable")
    out["level"] = out["level"].astype(str)
    return out.reset_index(drop=True)


def _share(detours: list[Detour], kind: Detour) -> float:
    return sum(d == kind for d in detours) / len(detours) if detours else float("nan")


def _pooled(rows: pd.DataFrame, column: str) -> str:
    """A detour share pooled over the seeds' detours (a seed with few detours weighs little)."""
    detours = rows["detour_share"] * rows["episodes"]
    if detours.sum() == 0:
        return "-"
    return f"{(rows[column].fillna(0) * detours).sum() / detours.sum():.0%}"


def _cell(values: pd.Series, digits: int = 2, percent: bool = False) -> str:
    fmt = (lambda v: f"{v:.0%}") if percent else (lambda v: f"{v:.{digits}f}")
    if len(values) == 1:
        return fmt(values.iloc[0])
    return f"{fmt(values.mean())} ({fmt(values.min())}-{fmt(values.max())})"


def markdown(table: pd.DataFrame, goals: dict[str, float]) -> str:
    """The table over seeds, with its caption."""
    lines = [
        "| level | agent | seeds | expected regret | goal | opening | search | reach "
        "| episodes that detour once the target is in view | of those, onto a same-colour "
        "look-alike / another object / up to a high pose |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for (level, agent), rows in table.groupby(["level", "agent"], sort=False):
        lines.append(
            f"| {level} | {agent} | {len(rows)} | {_cell(rows['expected_regret_steps'])} "
            f"| {goals[str(level)]:.2f} | {_cell(rows['opening_steps'])} | {_cell(rows['search_steps'])} "
            f"| {_cell(rows['reach_steps'])} | {_cell(rows['detour_share'], percent=True)} "
            f"| {_pooled(rows, 'detours_onto_same_colour')} / "
            f"{_pooled(rows, 'detours_onto_other_object')} / "
            f"{_pooled(rows, 'detours_to_high_pose')} |"
        )
    lines += [
        "",
        "Expected regret (mean over episodes of the summed gaps Q*(b, a) - V*(b) of an "
        "episode's decisions, b the perfect-perception belief after its views so far), split "
        "by what the belief knew: the opening (first decision), the search (later decisions "
        "before a view showed the target) and the reach (decisions after it: every gap there "
        "is a detour). Where a detour's first step went is pooled over the seeds' detours. "
        "Each cell: the mean over training seeds of each seed's mean over the "
        "300 test scenes, in brackets the seeds' range. Goal: issue #25's, 0.10 steps on "
        "paper and a tenth of bayes's expected steps on the other levels. Q* and V* are "
        "exact on every level (analysis.regret). "
        "Made by python -m analysis.regret_phases from the shipped result records "
        "(docs/results/records, docs/results/seeds/records).",
        "",
    ]
    return "\n".join(lines)


@dataclass
class RegretPhasesArgs:
    """Where each agent's expected regret goes: search, reach and the rest, per level."""

    agents: list[str] = field(default_factory=lambda: list(DEFAULT_AGENTS))
    """Agents to tabulate."""
    levels: list[str] = field(default_factory=lambda: list(LEVELS))
    """Task levels."""
    records: list[Path] = field(default_factory=lambda: [HELDOUT_RECORDS, SEED_RECORDS])
    """Result-record files or folders (default: the held-out and the seeds' records)."""
    out: Path = OUT
    """Folder of the two files."""
    check: bool = False
    """Change nothing; exit 1 if the files are out of date."""
    progress: bool = True
    """Show a progress bar."""


def main(argv: list[str] | None = None) -> int:
    """Write (or ``--check``) the two files of the module doc; returns the exit status."""
    args = parse_args(RegretPhasesArgs, argv, "analysis.regret_phases")
    for level in args.levels:
        get_level(level)  # an unknown one: one line
    episodes = episodes_of(args.levels, args.agents, args.records)
    table = phase_table(episodes, progress=args.progress)
    goals = {
        str(level): regret_goal(str(level), sorted(set(rows["scene_seed"])))
        for level, rows in episodes.groupby("level")
    }
    files = {
        args.out / "regret_phases.csv": table.to_csv(index=False, float_format="%.6g"),
        args.out / "regret_phases.md": markdown(table, goals),
    }
    status = write_generated(files, args.check, "python -m analysis.regret_phases")
    if not args.check:
        print(files[args.out / "regret_phases.md"])
    return status


if __name__ == "__main__":
    run_cli(main)
