"""One static HTML page of the results, to look at rather than read: ``make report``.

    python -m analysis.report [--records docs/results/records results/...] [--scene 30000]

merges result records (``analysis.records``; from this checkout's runs and anyone else's)
and writes ``results/report/index.html``, self-contained (no server, no script, no file
beside it): every level's table (the same statistics as ``analysis.compare``'s), its
steps-to-goal ECDF, the across-seed table of any sweep folder given with ``--sweeps``, and,
for one scene, each agent's trajectory: the poses it visited, in order, drawn on the grid,
with the views it saw (from the level's view bank, when it holds the scene). A record made
under another level fingerprint than this suite's is refused (``analysis.records.merge``).
"""

from __future__ import annotations

import base64
import hashlib
import io
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
import pandas as pd
from markupsafe import Markup

from analysis.agents import table_order
from analysis.records import ResultRecord, merge, recompute_expected_regret
from analysis.regret import Limit
from analysis.stats import (
    TOST_CAPTION,
    equivalence_cell,
    equivalence_margin,
    paired_against,
    summarise,
)
from envs.config import SearchConfig
from envs.errors import UserError
from envs.io import atomic_write_text
from envs.levels import LEVELS, bank_path, get_level
from envs.runs import parse_args, run_cli

__all__ = ["REPORT", "report_html"]

REPORT = Path("results/report/index.html")
DEFAULT_RECORDS = [Path("docs/results/records"), Path("results")]

STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 72em; color: #222 }
table { border-collapse: collapse; margin: 0.6em 0 }
th, td { padding: 0.2em 0.6em; border-bottom: 1px solid #ddd; text-align: right }
th:first-child, td:first-child { text-align: left }
caption { caption-side: bottom; text-align: left; font-size: 12px; color: #555; padding-top: 0.4em }
.trajectories { display: flex; flex-wrap: wrap; gap: 1em }
.trajectory { border: 1px solid #ddd; padding: 0.5em; width: 15em }
.views img { width: 40px; height: 40px; margin: 1px; image-rendering: pixelated }
svg text { font: 9px system-ui, sans-serif }
"""


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return ""
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def summary_rows(summary: pd.DataFrame, paired: pd.DataFrame) -> list[dict[str, Any]]:
    """The level's table as rows for the template: each agent, and its cells as
    (``data-col``, text) pairs; the template escapes every one."""
    pair = paired.set_index("agent") if len(paired) else pd.DataFrame()
    rows = []
    for r in summary.itertuples():
        p = pair.loc[r.agent] if r.agent in pair.index else None
        cells = [
            ("n", str(r.n)),
            ("mean_steps", _fmt(r.mean_steps)),
            ("ci", f"[{_fmt(r.ci_low)}, {_fmt(r.ci_high)}]"),
            ("success_rate", f"{r.success_rate:.0%}"),
            ("regret", _fmt(r.regret)),
            ("expected_regret", _fmt(r.expected_regret)),
            ("mean_diff", "" if p is None else f"{p.mean_diff:+.2f}"),
            ("holm_p", "" if p is None else f"{p.holm_p:.2g}"),
            ("tost", "" if p is None else equivalence_cell(p.tost_holm_p, p.tost_power)),
        ]
        rows.append(dict(agent=str(r.agent), cells=cells))
    return rows


def summary_head(paired: pd.DataFrame) -> list[str]:
    """The table's column heads (the TOST's margin is the level's)."""
    within = f" within ±{paired['margin'].iloc[0]:.2f}" if len(paired) else ""
    return [
        "agent",
        "n",
        "mean steps",
        "95% CI",
        "success",
        "regret",
        "expected regret",
        "vs aif",
        "p (Holm)",
        f"TOST{within}: p (Holm), power",
    ]


SUMMARY_CAPTION = (
    "Steps-to-goal per scene, failures at the step limit; 95% CI: bootstrap of the mean; "
    f"against aif: Wilcoxon signed-rank, Holm-corrected over this table. {TOST_CAPTION} "
    "Regret: minus bayes's expected steps; expected regret: summed decision gaps "
    "Q*(b, a) - V*(b) under bayes (analysis.regret)."
)


def anchor(*parts: object) -> str:
    """A fragment id that nothing in a record can break out of: the parts' letters,
    digits and dashes, then a hash of the parts themselves (distinct parts, distinct ids)."""
    text = "-".join(str(p) for p in parts)
    readable = re.sub(r"[^A-Za-z0-9-]+", "-", text).strip("-")[:48]
    digest = hashlib.sha256(repr(parts).encode()).hexdigest()[:10]
    return f"s-{readable}-{digest}"


def ecdf_svg(episodes: pd.DataFrame, caption: str) -> str:
    """The ECDF figure as inline SVG."""
    import logging

    import matplotlib.pyplot as plt

    from analysis.ecdf import ecdf_figure

    logging.getLogger("matplotlib.font_manager").setLevel(logging.ERROR)
    buffer = io.StringIO()
    fig = ecdf_figure(episodes, caption)  # agent names' "$" escaped there: no mathtext
    with plt.rc_context({"svg.fonttype": "none"}):  # text as text: the browser's font
        fig.savefig(buffer, format="svg")
    plt.close(fig)
    text = buffer.getvalue()
    return Markup(text[text.index("<svg") :])  # matplotlib escapes the text it writes


def _png(image: np.ndarray) -> str:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode()


def trajectory_svg(config: SearchConfig, poses: list[int], goal: int) -> str:
    """The grid of low poses (the high ones as a row of squares under it), the poses
    visited in order as numbered dots joined by a line, the goal ringed."""
    rows, cols, cell = config.grid_rows, config.grid_cols, 26
    high = config.num_poses - config.num_cells
    width, height = cols * cell, rows * cell + (cell if high else 0)

    def centre(pose: int) -> tuple[float, float]:
        if pose < config.num_cells:
            r, c = divmod(pose, cols)
            return (c + 0.5) * cell, (r + 0.5) * cell
        return (pose - config.num_cells + 0.5) * cell * cols / max(high, 1), rows * cell + cell / 2

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}">']
    for pose in range(config.num_poses):
        x, y = centre(pose)
        fill = "#eef" if pose >= config.num_cells else "#f4f4f4"
        parts.append(
            f'<rect x="{x - cell / 2 + 1}" y="{y - cell / 2 + 1}" width="{cell - 2}" '
            f'height="{cell - 2}" fill="{fill}" stroke="#ccc"/>'
        )
    gx, gy = centre(goal)
    parts.append(
        f'<circle cx="{gx}" cy="{gy}" r="{cell / 2 - 2}" fill="none" stroke="#c00" stroke-width="2"/>'
    )
    points = " ".join(f"{x},{y}" for x, y in map(centre, poses))
    parts.append(f'<polyline points="{points}" fill="none" stroke="#36c" stroke-width="1.5"/>')
    for step, pose in enumerate(poses[:20], start=1):
        x, y = centre(pose)
        parts.append(f'<circle cx="{x}" cy="{y}" r="7" fill="#36c"/>')
        parts.append(f'<text x="{x}" y="{y + 3}" text-anchor="middle" fill="#fff">{step}</text>')
    parts.append("</svg>")
    return Markup("".join(parts))  # numbers only: nothing from a record but integers


def trajectories(
    level: str, episodes: pd.DataFrame, scene: int, banks: list[Path] | None = None
) -> tuple[list[dict[str, Any]], str]:
    """Each agent's trajectory on ``scene`` for the template, with its views where a bank
    of the level has it (one of ``banks``, else the level's test, validation or dev bank),
    and a note for the heading."""
    from envs.view_bank import ViewBank

    config = get_level(level).config
    mine = episodes[(episodes["level"] == level) & (episodes["scene_seed"] == scene)]
    if mine.empty:
        return [], f" (no agent ran scene {scene} on this level)"
    bank = None
    candidates = [*(banks or []), *(bank_path(level, s) for s in ("test", "validation", "dev"))]
    for path in candidates:
        if not path.exists() or ViewBank.read_config(path).fingerprint() != config.fingerprint():
            continue  # another level's bank
        loaded = ViewBank.load(path, expect=config)
        if scene in set(loaded.seeds.tolist()):
            bank = loaded
            break
    figures = []
    for agent in table_order(mine["agent"]):
        row = mine[mine["agent"] == agent].iloc[0]
        poses = [int(p) for p in str(row.poses).split()]
        views = []
        if bank is not None:
            index = bank.index_of(scene)
            views = [dict(pose=p, data=_png(bank.images[index, p])) for p in poses[:12]]
        figures.append(
            dict(
                agent=str(agent),
                svg=trajectory_svg(config, poses, int(row.goal_index)),
                steps=len(poses),
                success=bool(row.success),
                poses=" ".join(map(str, poses[:20])),
                views=views,
            )
        )
    note = "" if bank is not None else " (no view bank of this scene here: poses only)"
    return figures, note


def seeds_tables(folders: list[Path]) -> list[tuple[str, Markup]]:
    """The across-seed tables of sweep folders (``seeds.csv``), as they are (pandas
    escapes every cell)."""
    parts = []
    for folder in folders:
        path = folder / "seeds.csv"
        if not path.exists():
            raise UserError(f"{folder} has no seeds.csv: run analysis.sweep there first")
        table = pd.read_csv(path)
        html_table = table.to_html(
            index=False, float_format=lambda v: f"{v:.2f}", classes="seeds", escape=True
        )
        parts.append((str(folder), Markup(html_table)))
    return parts


def records_table(records: list[ResultRecord]) -> Markup:
    """One row per record: where it came from (pandas escapes every cell)."""
    rows = pd.DataFrame(
        [
            dict(
                level=r.level,
                agent=r.agent,
                source=r.source,
                scenes=r.scenes,
                episodes=len(r.episodes["scene_seed"]),
                policy_seed=r.policy_seed,
                commit=r.commit,
                machine=r.machine,
                made=r.made,
            )
            for r in records
        ]
    )
    return Markup(rows.to_html(index=False, classes="records", escape=True))


CSP = (
    "default-src 'none'; style-src 'unsafe-inline'; img-src data:; "
    "base-uri 'none'; form-action 'none'"
)
"""The page's Content-Security-Policy: it needs no script, so none may run (inline or not),
and nothing is fetched from anywhere; only its own style and data-URI images load."""

TEMPLATES = jinja2.Environment(
    loader=jinja2.PackageLoader("analysis", "templates"),
    autoescape=True,  # every value from a record is escaped where it is shown
    undefined=jinja2.StrictUndefined,
)


def report_html(
    episodes: pd.DataFrame,
    records: list[ResultRecord],
    scene: int | None,
    sweeps: list[Path],
    banks: list[Path] | None = None,
) -> str:
    """The whole page, rendered by ``analysis/templates/report.html`` with autoescape on."""
    sections = []
    groups = episodes.groupby(["level", "scenes", "policy_seed", "training_seed"], sort=False)
    order = sorted(groups.groups, key=lambda g: (list(LEVELS).index(g[0]), str(g[1]), g[2], g[3]))
    for level, scene_set, policy_seed, training_seed in order:
        # one table per scene set and seeds: test and validation never pool
        mine = groups.get_group((level, scene_set, policy_seed, training_seed))
        limit = Limit.of_level(level)
        summary = summarise(mine, paper_level=get_level(str(level)).paper_figures, limit=limit)
        margin = equivalence_margin(limit, mine["scene_seed"].astype(int).unique())
        paired = paired_against(mine, "aif", margin=margin)
        scenes = sorted(set(mine["scene_seed"]))
        chosen = scene if scene is not None else scenes[0]
        figures, note = trajectories(level, mine, chosen, banks)
        sections.append(
            dict(
                anchor=anchor(level, scene_set, policy_seed, training_seed),
                title=(
                    f"{level}, {scene_set} scenes, policy seed {policy_seed}, "
                    f"training seed {training_seed}"
                ),
                level=level,
                summary=get_level(level).summary,
                head=summary_head(paired),
                rows=summary_rows(summary, paired),
                caption=SUMMARY_CAPTION,
                ecdf=ecdf_svg(
                    mine, f"level {level}, {len(scenes)} scenes ({scenes[0]}-{scenes[-1]})"
                ),
                scene=chosen,
                note=note,
                trajectories=figures,
            )
        )
    page = TEMPLATES.get_template("report.html").render(
        csp=CSP,
        style=Markup(STYLE),
        records=records,
        n_episodes=len(episodes),
        sections=sections,
        seeds=seeds_tables(sweeps),
        records_table=records_table(records),
    )
    return page


def find_records(paths: list[Path]) -> list[Path]:
    """Record files: the files given, and every ``*.json`` under a ``records`` folder,
    following symbolic links (each real folder once)."""
    found: list[Path] = []
    for path in paths:
        if path.is_file():
            found.append(path)
        elif path.is_dir():
            seen: set[str] = set()
            for root, dirs, files in os.walk(path, followlinks=True):
                real = os.path.realpath(root)
                if real in seen:  # a link back up the tree
                    dirs[:] = []
                    continue
                seen.add(real)
                dirs.sort()
                if Path(root).name == "records":
                    found.extend(Path(root) / f for f in sorted(files) if f.endswith(".json"))
        else:
            raise UserError(f"{path}: no such file or folder of result records")
    return found


@dataclass
class ReportArgs:
    """One static HTML page of every result record."""

    records: list[Path] | None = None
    """Record files or folders (default: docs/results/records and results/)."""
    scene: int | None = None
    """The scene of the trajectories."""
    sweeps: list[Path] = field(default_factory=list)
    """Sweep folders."""
    banks: list[Path] = field(default_factory=list)
    """View banks to draw the views from."""
    out: Path = REPORT
    """The page to write."""


def main(argv: list[str] | None = None) -> None:
    args = parse_args(ReportArgs, argv, "analysis.report")
    given = args.records or [p for p in DEFAULT_RECORDS if p.exists()]
    episodes, records = merge(find_records(given))  # a RecordError is a UserError: one line
    episodes = recompute_expected_regret(episodes)  # derived from the poses, never read
    atomic_write_text(args.out, report_html(episodes, records, args.scene, args.sweeps, args.banks))
    print(f"{len(records)} records -> {args.out}")


if __name__ == "__main__":
    run_cli(main)
