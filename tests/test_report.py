"""The HTML report (``make report``) in a real browser, and result records on merge.

Records come from a real comparison on rendered views; headless Chromium (installed by
scripts/setup.sh from Debian's packages) loads the page: no console message, not blank,
and the numbers it shows are the comparison's own summary.
"""

from __future__ import annotations

import dataclasses
import html
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from analysis.compare import CompareArgs, compare
from analysis.records import RecordError, merge, read_record, write_record
from analysis.report import main as report_main

SCENES = "10000-10003"
AGENTS = ["grid", "heuristic", "bayes"]


@pytest.fixture(scope="module")
def compared(small_bank, tmp_path_factory) -> Path:
    _, bank = small_bank
    out = tmp_path_factory.mktemp("cmp")
    compare(
        CompareArgs(
            out=out, scene_seeds=SCENES, agents=AGENTS, backend="bank", bank=bank, figures=False
        ),
        [],
    )
    return out


class Cells(HTMLParser):
    """Every summary-table cell with ``data-col``, keyed by (level, agent, column)."""

    def __init__(self) -> None:
        super().__init__()
        self.level = self.agent = self.col = None
        self.cells: dict[tuple[str, str, str], str] = {}

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table" and "data-level" in a:
            self.level = a["data-level"]
        elif tag == "tr" and "data-agent" in a:
            self.agent = a["data-agent"]
        elif tag == "td" and "data-col" in a:
            self.col = a["data-col"]

    def handle_data(self, data):
        if self.col is not None:
            self.cells[(self.level, self.agent, self.col)] = data.strip()

    def handle_endtag(self, tag):
        if tag == "td":
            self.col = None


@pytest.mark.skipif(shutil.which("chromium") is None, reason="scripts/setup.sh installs chromium")
def test_the_report_in_headless_chromium(compared, small_bank, tmp_path) -> None:
    page = tmp_path / "report" / "index.html"
    _, bank = small_bank
    report_main(
        [
            "--records",
            str(compared / "records"),
            "--scene",
            "10001",
            "--banks",
            str(bank),
            "--out",
            str(page),
        ]
    )
    browser = [
        "chromium",
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--enable-logging=stderr",
        "--v=0",
        f"--user-data-dir={tmp_path / 'profile'}",
    ]
    url = page.resolve().as_uri()
    dom = subprocess.run([*browser, "--dump-dom", url], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert "CONSOLE" not in dom.stderr, [
        line for line in dom.stderr.splitlines() if "CONSOLE" in line
    ]
    shot = tmp_path / "shot.png"
    subprocess.run(
        [*browser, "--window-size=1200,1600", f"--screenshot={shot}", url],
        capture_output=True,
        timeout=120,
        check=True,
    )
    pixels = np.asarray(Image.open(shot).convert("L"))
    assert (pixels < 200).mean() > 0.02  # text, tables and figures: not a blank page
    cells = Cells()
    cells.feed(dom.stdout)
    summary = pd.read_csv(compared / "summary.csv").set_index("agent")
    for agent in AGENTS:
        row = summary.loc[agent]
        assert cells.cells[("paper", agent, "n")] == str(int(row.n))
        assert cells.cells[("paper", agent, "mean_steps")] == f"{row.mean_steps:.2f}"
        assert cells.cells[("paper", agent, "ci")] == f"[{row.ci_low:.2f}, {row.ci_high:.2f}]"
        assert cells.cells[("paper", agent, "expected_regret")] == f"{row.expected_regret:.2f}"
    # one trajectory per agent on the chosen scene, with the views it saw
    assert len(re.findall(r'<figure class="trajectory"', dom.stdout)) == len(AGENTS)
    assert "Scene 10001" in dom.stdout and 'alt="view from pose' in dom.stdout


def test_merge_refuses_other_fingerprints_and_conflicts(compared, tmp_path) -> None:
    files = sorted((compared / "records").glob("*.json"))
    episodes, records = merge(files)
    assert set(episodes["agent"]) == set(AGENTS) and len(episodes) == 4 * len(AGENTS)
    grid = read_record(compared / "records" / "paper__grid.json")
    assert (
        grid.episodes["steps"]
        == pd.read_csv(compared / "episodes.csv")
        .query("agent == 'grid'")
        .sort_values("scene_seed")["steps"]
        .tolist()
    )
    other = tmp_path / "other"
    write_record(dataclasses.replace(grid, level_fingerprint="0" * 16), other)
    with pytest.raises(RecordError, match="fingerprint 0000000000000000, this suite's is"):
        merge([*files, *other.glob("*.json")])
    lying = tmp_path / "lying"
    steps = [s + 1 for s in grid.episodes["steps"]]
    write_record(dataclasses.replace(grid, episodes={**grid.episodes, "steps": steps}), lying)
    with pytest.raises(RecordError, match="other steps than in"):
        merge([*files, *lying.glob("*.json")])
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps({"schema": 99}))
    with pytest.raises(RecordError, match="record schema 99"):
        read_record(broken)


class Elements(HTMLParser):
    """Every tag and attribute name of a page (as the browser built it)."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: set[str] = set()
        self.attributes: set[str] = set()

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        self.attributes.update(name for name, _ in attrs)


PAYLOADS = [
    "\"><script>document.title+='|XSS'</script>",
    "<svg/onload=document.title+='|XSS'>",
    "<img src=x onerror=\"document.title+='|XSS'\">",
]


@pytest.mark.skipif(shutil.which("chromium") is None, reason="scripts/setup.sh installs chromium")
def test_hostile_records_run_nothing_in_headless_chromium(compared, tmp_path) -> None:
    """Issue #45: a record whose scene list, agent name or machine holds markup is shown as
    text. The page renders in headless Chromium with its title unchanged (a script that
    ran would append "|XSS"), no element the payloads would make, a Content-Security-Policy
    that forbids scripts, and a mathtext-looking agent name drawn as text in the ECDF."""
    grid = read_record(compared / "records" / "paper__grid.json")
    hostile = tmp_path / "hostile" / "records"
    for i, payload in enumerate(PAYLOADS):
        record = dataclasses.replace(
            grid, scenes=payload, agent=f"{payload}{i}", machine=payload, source=payload
        )
        path = write_record(record, hostile)
        assert path.parent == hostile  # the name made no folder
    write_record(dataclasses.replace(grid, agent="$\\frac$", scenes="10000-10003 b"), hostile)
    page = tmp_path / "index.html"
    report_main(["--records", str(hostile), "--out", str(page)])
    text = page.read_text()
    assert "Content-Security-Policy" in text and "default-src 'none'" in html.unescape(text)
    assert "<script" not in text and "<svg/onload" not in text and "<img src=x" not in text
    ids = re.findall(r'<section id="([^"]*)"', text)
    links = re.findall(r'<a href="#([^"]*)"', text)
    assert len(set(ids)) == len(PAYLOADS) + 1 and sorted(links) == sorted(ids)
    assert all(re.fullmatch(r"[A-Za-z0-9-]+", i) for i in ids)
    browser = [
        "chromium",
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        f"--user-data-dir={tmp_path / 'profile'}",
    ]
    dom = subprocess.run(
        [*browser, "--dump-dom", page.resolve().as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert dom.returncode == 0, dom.stderr[-2000:]
    title = re.search(r"<title>(.*?)</title>", dom.stdout, re.S)
    assert title is not None and title.group(1) == "yolo-active-search: results"
    elements = Elements()
    elements.feed(dom.stdout)
    assert "script" not in elements.tags
    assert not [a for a in elements.attributes if a.startswith("on")]  # no handler anywhere
    assert "$\\frac$" in dom.stdout  # the name, as text, in the table and the figure


def test_agent_names_never_share_a_record_file_or_make_a_folder(compared, tmp_path) -> None:
    """Issue #45: ``mod_x:f`` and ``mod:x_f`` wrote one file (one record lost); ``team/agent``
    wrote into a folder of its own. Now each name has its own file in the folder, and a
    sweep's shard files are named the same way."""
    from analysis.sweep import Shard

    grid = read_record(compared / "records" / "paper__grid.json")
    names = ["mod_x:f", "mod:x_f", "mod_x_f", "team/agent", "../up", "grid"]
    paths = [write_record(dataclasses.replace(grid, agent=n), tmp_path) for n in names]
    assert len(set(paths)) == len(names) and all(p.parent == tmp_path for p in paths)
    assert paths[-1].name == "paper__grid.json"  # the suite's names keep their files
    assert {read_record(p).agent for p in paths} == set(names)
    keys = [Shard("paper", n, 0, (1, 2)).key for n in names]
    assert len(set(keys)) == len(names) and not any("/" in k for k in keys)
    assert all(k.count("__") == 4 for k in keys)  # the separator never occurs inside a part
