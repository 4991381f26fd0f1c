"""The house has no circles: no module of the four packages imports, directly or through
others, a module that imports it back (function-level imports included)."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.conftest import REPO_ROOT

PACKAGES = ("envs", "aif", "baselines", "analysis")


def module_imports(root: Path = REPO_ROOT) -> dict[str, set[str]]:
    """Each module of ``PACKAGES`` -> the suite's modules it imports, wherever in the file."""
    files = {}
    for package in PACKAGES:
        for path in (root / package).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found |= {f"{node.module}.{a.name}" for a in node.names} | {node.module}
            elif isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
        graph[name] = (found & set(files)) - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_finder_sees_a_circle() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_circles_in_the_four_packages() -> None:
    graph = module_imports()
    assert "baselines.ppo.config" in graph["baselines.ppo.policy"]  # the finder reads imports
    assert cycles(graph) == []


def test_policy_sources_follow_the_imports() -> None:
    """Provenance's "code that decides an episode" is derived from the agent registry's
    imports: every agent's module, the models and the task, and no training loop."""
    from analysis.run_provenance import policy_sources

    root = Path(__file__).resolve().parents[1]
    files = {p.relative_to(root).as_posix() for p in policy_sources()}
    for needed in (
        "analysis/agents.py",
        "analysis/agent_entries.py",
        "analysis/agent_builders.py",
        "aif/agent.py",
        "aif/model.py",
        "aif/efe.py",
        "aif/__init__.py",
        "baselines/bayes.py",
        "baselines/pymdp_search.py",
        "baselines/template.py",
        "baselines/ppo/policy.py",
        "baselines/ppo/variants.py",
        "envs/active_search.py",
        "envs/view_bank.py",
    ):
        assert needed in files, needed
    assert "aif/train.py" not in files and "analysis/compare.py" not in files
    # PPO's training loop, its callbacks and command line: a checkpoint decides the episode
    for training in ("train", "callbacks", "cli", "evaluation"):
        assert f"baselines/ppo/{training}.py" not in files, training


def test_every_module_of_the_four_packages_is_under_500_lines() -> None:
    """One responsibility a module (issue #44): a module that outgrows 500 lines is split."""
    long = {
        path.relative_to(REPO_ROOT).as_posix(): n
        for package in ("envs", "aif", "baselines", "analysis")
        for path in (REPO_ROOT / package).rglob("*.py")
        if (n := len(path.read_text().splitlines())) > 500
    }
    assert not long, long
