"""Provenance of an agent from outside the suite: a hash of all the code it runs that is
neither the standard library nor an installed third-party package (issue #45).

A comparison resumes only under the provenance it started with (``analysis.compare``), so
what this hashes is what a resume can trust. Hashing the agent's own module only was not
enough: editing a helper module that the factory imports, then resuming, mixed old and
new episodes, and so did editing an installed agent without changing its version
(``name==version``). Now:

- ``module:attribute``: the module's file and, transitively, every module it imports
  (at top level or inside functions) whose file lies outside the standard library and
  ``site-packages``, found from the files alone (``ast``, ``importlib.util.find_spec``);
- an installed entry point: the same closure of its module, plus the contents of every
  file its distribution installed (the files ``RECORD`` lists, hashed as they are now, so
  an edit without a new version changes it).

The suite's own packages are left out: the suite's code is hashed on its own
(``policy_code_sha256``).
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import sys
import sysconfig
from collections.abc import Iterable
from importlib.metadata import Distribution
from pathlib import Path

__all__ = ["closure", "distribution_digest", "module_digest"]

SUITE_PACKAGES = ("envs", "aif", "baselines", "analysis")
"""Hashed as the suite's own code, not as an outside agent's."""


def _third_party_roots() -> list[Path]:
    paths = sysconfig.get_paths()
    roots = {paths[k] for k in ("stdlib", "platstdlib", "purelib", "platlib") if k in paths}
    return [Path(p).resolve() for p in roots]


def _outside(path: Path, roots: list[Path]) -> bool:
    return not any(path.is_relative_to(root) for root in roots)


def _imports(tree: ast.AST, package: str) -> Iterable[str]:
    """Every module name an import statement of ``tree`` may load (relative ones resolved
    against ``package``)."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".") if package else []
                parts = parts[: len(parts) - node.level + 1] if node.level > 1 else parts
                base = ".".join([*parts, base] if base else parts)
            if base:
                yield base
                for alias in node.names:  # ``from pkg import module`` loads pkg.module
                    yield f"{base}.{alias.name}"


def closure(module: str) -> list[Path]:
    """The source files of ``module`` and of every module it imports, directly or not,
    that are not the standard library's, an installed package's or the suite's."""
    roots = _third_party_roots()
    seen: dict[str, Path] = {}
    todo = [module]
    while todo:
        name = todo.pop()
        top = name.split(".")[0]
        if name in seen or top in sys.stdlib_module_names or top in SUITE_PACKAGES:
            continue
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError, AttributeError):
            continue  # a name imported from a module, not a module
        if spec is None or not spec.origin or not spec.origin.endswith(".py"):
            continue
        path = Path(spec.origin).resolve()
        if not _outside(path, roots):
            continue
        seen[name] = path
        package = name if spec.submodule_search_locations else name.rpartition(".")[0]
        parts = name.split(".")
        todo.extend(".".join(parts[:k]) for k in range(1, len(parts)))  # their __init__ runs
        try:
            tree = ast.parse(path.read_bytes(), filename=str(path))
        except SyntaxError:
            continue  # the import itself will say so
        todo.extend(_imports(tree, package))
    return sorted(set(seen.values()))


def _digest(files: Iterable[Path]) -> tuple[str, int]:
    sha, count = hashlib.sha256(), 0
    for path in sorted(files):
        sha.update(str(path).encode() + b"\0")
        sha.update(path.read_bytes() if path.is_file() else b"<missing>")
        sha.update(b"\0")
        count += 1
    return sha.hexdigest()[:16], count


def module_digest(module: str) -> str:
    """``sha256:<hex> (<n> files)`` over ``closure(module)``."""
    digest, count = _digest(closure(module))
    return f"sha256:{digest} ({count} files)"


def distribution_digest(dist: Distribution, module: str) -> str:
    """``name==version sha256:<hex>`` over the files ``dist`` installed, as they are now,
    and ``closure(module)`` (an editable install's source)."""
    installed = [Path(str(dist.locate_file(f))).resolve() for f in dist.files or []]
    installed = [p for p in installed if p.suffix != ".pyc"]
    digest, count = _digest([*installed, *closure(module)])
    return f"{dist.name}=={dist.version} sha256:{digest} ({count} files)"
