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
    with pytest.raises(RecordError, match=r"episode of scene 10000: steps \d+ but \d+ poses"):
        merge([*files, *lying.glob("*.json")])
    # a valid episode, but not the one the other record of the same run holds
    other_run = tmp_path / "other_run"
    straight = {
        **grid.episodes,
        "steps": [1] * 4,
        "success": [True] * 4,
        "poses": [str(g) for g in grid.episodes["goal_index"]],
    }
    write_record(dataclasses.replace(grid, episodes=straight), other_run)
    with pytest.raises(RecordError, match="other steps or success than in"):
        merge([*files, *other_run.glob("*.json")])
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
    shown = re.sub(r"<!--.*?-->", "", text, flags=re.S)  # matplotlib comments each source
    assert "mathdefault" not in shown  # the log axis' tick labels are drawn, not raw mathtext


def test_agent_names_never_share_a_record_file_or_make_a_folder(compared, tmp_path) -> None:
    """Issue #45: ``mod_x:f`` and ``mod:x_f`` wrote one file (one record lost); ``team/agent``
    wrote into a folder of its own. Now each name has its own file in the folder, and a
    sweep's shard files are named the same way."""
    from analysis.sweep_shards import Shard

    grid = read_record(compared / "records" / "paper__grid.json")
    names = ["mod_x:f", "mod:x_f", "mod_x_f", "team/agent", "../up", "grid"]
    paths = [write_record(dataclasses.replace(grid, agent=n), tmp_path) for n in names]
    assert len(set(paths)) == len(names) and all(p.parent == tmp_path for p in paths)
    assert paths[-1].name == "paper__grid.json"  # the suite's names keep their files
    assert {read_record(p).agent for p in paths} == set(names)
    keys = [Shard("paper", n, 0, (1, 2)).key for n in names]
    assert len(set(keys)) == len(names) and not any("/" in k for k in keys)
    assert all(k.count("__") == 4 for k in keys)  # the separator never occurs inside a part


def _grid_json(compared: Path) -> dict:
    return json.loads((compared / "records" / "paper__grid.json").read_text())


def _set(data: dict, field: str, index: int, value: object) -> dict:
    data["episodes"][field][index] = value
    return data


HOSTILE = {
    "steps NaN": (lambda d: _set(d, "steps", 0, float("nan")), "field episodes.steps.0"),
    "steps inf": (lambda d: _set(d, "steps", 0, float("inf")), "field episodes.steps.0"),
    "steps -5": (lambda d: _set(d, "steps", 0, -5), "field episodes.steps.0"),
    "steps 1000": (lambda d: _set(d, "steps", 0, 1000), "steps 1000"),
    "steps 1 on a longer trajectory": (lambda d: _set(d, "steps", 1, 1), "steps 1 but"),
    "success as a string": (lambda d: _set(d, "success", 0, "False"), "field episodes.success.0"),
    "success False at the goal": (
        lambda d: _set(d, "success", 0, False),
        "success False disagrees",
    ),
    "pose 30 on paper": (lambda d: _set(d, "poses", 0, "3 30"), "pose 30"),
    "a negative pose": (lambda d: _set(d, "poses", 0, "-1"), "field episodes.poses.0"),
    "goal 99": (lambda d: _set(d, "goal_index", 0, 99), "goal_index 99"),
    "another scene's goal": (
        lambda d: _set(d, "goal_index", 0, (d["episodes"]["goal_index"][0] + 1) % 25),
        "is not scene",
    ),
    "a seed that is a bool": (lambda d: {**d, "policy_seed": True}, "field policy_seed"),
    "a negative scene": (lambda d: _set(d, "scene_seed", 0, -1), "field episodes.scene_seed.0"),
    "a scene twice": (lambda d: _set(d, "scene_seed", 1, d["episodes"]["scene_seed"][0]), "twice"),
    "an extra field": (lambda d: {**d, "episodes": {**d["episodes"], "x": [1] * 4}}, "field"),
    "an infinite travel": (lambda d: _set(d, "travel_m", 0, float("inf")), "travel_m"),
    "not UTF-8": (None, "not a result record"),
    "the suite's name in capitals": (lambda d: {**d, "agent": "GRID"}, "looks like the suite's"),
    "the suite's name with a space": (lambda d: {**d, "agent": "grid "}, "looks like the suite's"),
    "a reserved label": (lambda d: {**d, "agent": "grid [own checkpoint]"}, "looks like"),
    "the suite's name, another source": (
        lambda d: {**d, "source": "mypkg==1.0"},
        "needs a name of its own",
    ),
}
"""Issue #45's hostile records: each refused in one line naming the file and the field."""


@pytest.mark.parametrize("case", list(HOSTILE))
def test_a_hostile_record_is_refused_naming_its_field(compared, tmp_path, case) -> None:
    change, message = HOSTILE[case]
    path = tmp_path / "paper__grid.json"
    if change is None:
        path.write_bytes(b'{"schema": 1, "agent": "\xff"}')
    else:
        path.write_text(json.dumps(change(_grid_json(compared))))
    with pytest.raises(RecordError) as refused:
        merge([path])
    text = str(refused.value)
    assert message in text and str(path) in text and "\n" not in text, text


def test_the_report_recomputes_regret_and_relabels_a_borrowed_name(
    compared, tmp_path, capsys
) -> None:
    """An expected regret of 0 in a record is shown as the one its poses give; a record
    named like the suite's ``bayes`` but run on other checkpoints is shown as
    ``bayes [own checkpoint]``; records under a symlinked folder are read."""
    data = _grid_json(compared)
    truth = sum(data["episodes"]["expected_regret"]) / len(data["episodes"]["expected_regret"])
    assert truth > 1  # grid is far from the limit: a 0 would show
    data["episodes"]["expected_regret"] = [0.0] * 4
    real = tmp_path / "elsewhere" / "records"
    real.mkdir(parents=True)
    (real / "paper__grid.json").write_text(json.dumps(data))
    borrowed = json.loads((compared / "records" / "paper__bayes.json").read_text())
    borrowed["checkpoint_sha256"] = {"zip": "0123456789abcdef"}
    (real / "paper__bayes.json").write_text(json.dumps(borrowed))
    (tmp_path / "given").mkdir()
    (tmp_path / "given" / "records").symlink_to(real, target_is_directory=True)
    page = tmp_path / "index.html"
    report_main(["--records", str(tmp_path / "given"), "--out", str(page)])
    assert "shown as bayes [own checkpoint]" in capsys.readouterr().out
    cells = Cells()
    cells.feed(page.read_text())
    assert cells.cells[("paper", "grid", "expected_regret")] == f"{truth:.2f}"
    assert ("paper", "bayes [own checkpoint]", "n") in cells.cells
    assert ("paper", "bayes", "n") not in cells.cells


def test_a_built_in_name_on_a_checkpoint_this_checkout_lacks_is_relabelled(
    compared, tmp_path
) -> None:
    """A record of ``aif`` at a training seed that is not shipped here is shown as
    ``aif [own checkpoint]`` (it crashed the report with a FileNotFoundError), and one
    with overridden settings on the shipped checkpoint as ``[own settings]``."""
    from analysis.agents import get_agent
    from analysis.records import claimed_name

    grid = read_record(compared / "records" / "paper__grid.json")
    borrowed = dataclasses.replace(grid, agent="aif", training_seed=9, checkpoint_sha256={})
    shown = claimed_name(borrowed, tmp_path / "r.json")
    assert shown.agent == "aif [own checkpoint]"
    assert get_agent(shown.agent).name == "aif"  # later tools still know what it is
    bayes = read_record(compared / "records" / "paper__bayes.json")
    tuned = dataclasses.replace(bayes, overrides={"num_samples": "32"})
    assert claimed_name(tuned, tmp_path / "r.json").agent == "bayes [own settings]"
    assert claimed_name(bayes, tmp_path / "r.json").agent == "bayes"
