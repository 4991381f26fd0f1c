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
    """The standard library's and every site-packages folder (the environment's, the base
    interpreter's and the user's)."""
    import site

    paths = sysconfig.get_paths()
    roots = {paths[k] for k in ("stdlib", "platstdlib", "purelib", "platlib") if k in paths}
    roots.update(site.getsitepackages())
    roots.add(site.getusersitepackages())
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


def closure(module: str) -> dict[str, Path]:
    """The source files of ``module`` and of every module it imports, directly or not,
    that are not the standard library's, an installed package's or the suite's, by module
    name."""
    roots = _third_party_roots()
    seen: dict[str, Path] = {}
    rejected: set[str] = set()  # not outside code (or not a module): neither its submodules
    todo = [module]
    while todo:
        name = todo.pop()
        top = name.split(".")[0]
        if name in seen or name in rejected or top in sys.stdlib_module_names:
            continue
        if top in SUITE_PACKAGES or top in rejected:
            continue
        if name != top and top not in seen:
            todo += [name, top]  # decide on its top-level package first
            continue
        try:  # a submodule's find_spec imports its package: outside code the agent runs anyway
            spec = importlib.util.find_spec(name)
        except Exception:  # noqa: BLE001  a name imported from a module, or a broken one
            spec = None
        if spec is None or not spec.origin or not spec.origin.endswith(".py"):
            rejected.add(name)
            continue
        path = Path(spec.origin).resolve()
        if not _outside(path, roots):
            rejected.add(name)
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
    return seen


def _digest(files: Iterable[tuple[str, Path]]) -> tuple[str, int]:
    """A hash of each (label, file): the label (a module name or a path inside its
    distribution, the same in every checkout) and the file's bytes."""
    sha, count = hashlib.sha256(), 0
    for label, path in sorted(files):
        sha.update(label.encode() + b"\0")
        sha.update(path.read_bytes() if path.is_file() else b"<missing>")
        sha.update(b"\0")
        count += 1
    return sha.hexdigest()[:16], count


def module_digest(module: str) -> str:
    """``sha256:<hex> (<n> files)`` over ``closure(module)``."""
    digest, count = _digest(closure(module).items())
    return f"sha256:{digest} ({count} files)"


def distribution_digest(dist: Distribution, module: str) -> str:
    """``name==version sha256:<hex>`` over the files ``dist`` installed, as they are now,
    and ``closure(module)`` (an editable install's source)."""
    installed = [
        (f"{dist.name}/{f}", Path(str(dist.locate_file(f))).resolve())
        for f in dist.files or []
        if not str(f).endswith(".pyc")
    ]
    digest, count = _digest([*installed, *closure(module).items()])
    return f"{dist.name}=={dist.version} sha256:{digest} ({count} files)"
