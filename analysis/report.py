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

import argparse
import base64
import html
import io
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from analysis.agents import table_order
from analysis.records import RecordError, ResultRecord, merge
from analysis.regret import Limit
from analysis.stats import EQUIVALENCE_MARGIN_STEPS, paired_against, summarise
from envs.config import SearchConfig
from envs.io import atomic_write_text
from envs.levels import LEVELS, bank_path, get_level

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


def summary_table(level: str, summary: pd.DataFrame, paired: pd.DataFrame) -> str:
    """The level's table as HTML; every number sits in a cell with ``data-col``."""
    pair = paired.set_index("agent") if len(paired) else pd.DataFrame()
    head = (
        "<tr><th>agent</th><th>n</th><th>mean steps</th><th>95% CI</th><th>success</th>"
        "<th>regret</th><th>expected regret</th><th>vs aif</th><th>p (Holm)</th>"
        f"<th>TOST p (±{EQUIVALENCE_MARGIN_STEPS:g})</th></tr>"
    )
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
            ("tost_p", "" if p is None else f"{p.tost_p:.2g}"),
        ]
        tds = "".join(f'<td data-col="{c}">{html.escape(v)}</td>' for c, v in cells)
        rows.append(
            f'<tr data-agent="{html.escape(r.agent)}"><td>{html.escape(r.agent)}</td>{tds}</tr>'
        )
    caption = (
        "Steps-to-goal per scene, failures at the step limit; 95% CI: bootstrap of the mean; "
        "against aif: Wilcoxon signed-rank, Holm-corrected over this table; TOST within "
        f"±{EQUIVALENCE_MARGIN_STEPS:g} steps; regret: minus bayes's expected steps; expected "
        "regret: summed decision gaps Q*(b, a) - V*(b) under bayes (analysis.regret)."
    )
    return (
        f'<table class="summary" data-level="{level}"><thead>{head}</thead>'
        f"<tbody>{''.join(rows)}</tbody><caption>{html.escape(caption)}</caption></table>"
    )


def ecdf_svg(episodes: pd.DataFrame, caption: str) -> str:
    """The ECDF figure as inline SVG."""
    import logging

    import matplotlib.pyplot as plt

    from analysis.compare import ecdf_figure

    logging.getLogger("matplotlib.font_manager").setLevel(logging.ERROR)
    fig = ecdf_figure(episodes, caption)
    buffer = io.StringIO()
    with plt.rc_context({"svg.fonttype": "none"}):  # text as text: the browser's font
        fig.savefig(buffer, format="svg")
    plt.close(fig)
    text = buffer.getvalue()
    return text[text.index("<svg") :]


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
    return "".join(parts)


def trajectories(
    level: str, episodes: pd.DataFrame, scene: int, banks: list[Path] | None = None
) -> str:
    """Each agent's trajectory on ``scene``, with its views where a bank of the level has
    it: one of ``banks``, else the level's test, validation or dev bank."""
    from envs.view_bank import ViewBank

    config = get_level(level).config
    mine = episodes[(episodes["level"] == level) & (episodes["scene_seed"] == scene)]
    if mine.empty:
        return f"<p>No agent ran scene {scene} on this level.</p>"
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
        views = ""
        if bank is not None:
            index = bank.index_of(scene)
            views = "".join(
                f'<img alt="view from pose {p}" src="data:image/png;base64,{_png(bank.images[index, p])}">'
                for p in poses[:12]
            )
        figures.append(
            f'<figure class="trajectory" data-agent="{html.escape(agent)}">'
            f"{trajectory_svg(config, poses, int(row.goal_index))}"
            f"<figcaption><b>{html.escape(agent)}</b>: {len(poses)} steps "
            f"({'found' if row.success else 'not found'}); poses {' '.join(map(str, poses[:20]))}"
            f"</figcaption><div class='views'>{views}</div></figure>"
        )
    note = "" if bank is not None else " (no view bank of this scene here: poses only)"
    return (
        f"<h3>Scene {scene}: where each agent looked{note}</h3>"
        "<p>Numbered dots: the poses visited, in order; red ring: the goal; lower row: the "
        "high poses.</p>"
        f'<div class="trajectories">{"".join(figures)}</div>'
    )


def seeds_section(folders: list[Path]) -> str:
    """The across-seed tables of sweep folders (``seeds.csv``), as they are."""
    parts = []
    for folder in folders:
        path = folder / "seeds.csv"
        if not path.exists():
            raise SystemExit(f"{folder} has no seeds.csv: run analysis.sweep there first")
        table = pd.read_csv(path)
        parts.append(
            f"<h3>{html.escape(str(folder))}</h3>"
            + table.to_html(index=False, float_format=lambda v: f"{v:.2f}", classes="seeds")
        )
    return "<h2>Across training seeds</h2>" + "".join(parts) if parts else ""


def records_section(records: list[ResultRecord]) -> str:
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
    return "<h2>Records</h2>" + rows.to_html(index=False, classes="records")


def report_html(
    episodes: pd.DataFrame,
    records: list[ResultRecord],
    scene: int | None,
    sweeps: list[Path],
    banks: list[Path] | None = None,
) -> str:
    """The whole page."""
    sections, nav = [], []
    groups = episodes.groupby(["level", "scenes", "policy_seed", "training_seed"], sort=False)
    order = sorted(groups.groups, key=lambda g: (list(LEVELS).index(g[0]), str(g[1]), g[2], g[3]))
    for level, scene_set, policy_seed, training_seed in order:
        # one table per scene set and seeds: test and validation never pool
        mine = groups.get_group((level, scene_set, policy_seed, training_seed))
        anchor = f"{level}-{scene_set}-{policy_seed}-{training_seed}".replace(" ", "_")
        summary = summarise(mine, paper_level=level == "paper", limit=Limit.of_level(level))
        paired = paired_against(mine, "aif")
        scenes = sorted(set(mine["scene_seed"]))
        chosen = scene if scene is not None else scenes[0]
        caption = f"level {level}, {len(scenes)} scenes ({scenes[0]}-{scenes[-1]})"
        title = (
            f"{level}, {scene_set} scenes, policy seed {policy_seed}, training seed {training_seed}"
        )
        nav.append(f'<a href="#{anchor}">{html.escape(title)}</a>')
        sections.append(
            f'<section id="{anchor}"><h2>{html.escape(title)}</h2>'
            f"<p>{html.escape(get_level(level).summary)}.</p>"
            f"{summary_table(level, summary, paired)}"
            f"<figure>{ecdf_svg(mine, caption)}</figure>"
            f"{trajectories(level, mine, chosen, banks)}</section>"
        )
    return (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">'
        "<title>yolo-active-search: results</title>"
        f"<style>{STYLE}</style></head><body>"
        "<h1>Active visual search: results</h1>"
        f"<p>{len(records)} result records, {len(episodes)} episodes. Levels: "
        f"{' · '.join(nav)}. Made by <code>python -m analysis.report</code> from the records "
        "alone; every number below is recomputed from their episodes.</p>"
        + "".join(sections)
        + seeds_section(sweeps)
        + records_section(records)
        + "</body></html>\n"
    )


def find_records(paths: list[Path]) -> list[Path]:
    """Record files: the files given, and every ``*.json`` under a ``records`` folder."""
    found: list[Path] = []
    for path in paths:
        if path.is_file():
            found.append(path)
        elif path.is_dir():
            found.extend(p for p in sorted(path.rglob("*.json")) if p.parent.name == "records")
        else:
            raise SystemExit(f"{path}: no such file or folder of result records")
    return found


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--records",
        type=Path,
        nargs="+",
        default=None,
        help="record files or folders (default: docs/results/records and results/)",
    )
    parser.add_argument("--scene", type=int, default=None, help="the scene of the trajectories")
    parser.add_argument("--sweeps", type=Path, nargs="*", default=[], help="sweep folders")
    parser.add_argument(
        "--banks", type=Path, nargs="*", default=[], help="view banks to draw the views from"
    )
    parser.add_argument("--out", type=Path, default=REPORT)
    args = parser.parse_args(argv)
    given = args.records or [p for p in DEFAULT_RECORDS if p.exists()]
    try:
        episodes, records = merge(find_records(given))
    except RecordError as exc:
        raise SystemExit(f"error: {exc}") from None
    atomic_write_text(args.out, report_html(episodes, records, args.scene, args.sweeps, args.banks))
    print(f"{len(records)} records -> {args.out}")


if __name__ == "__main__":
    main()
