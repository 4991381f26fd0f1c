"""Run folders and provenance, written once for every command of the suite.

A training or evaluation run keeps, beside its results, the configuration it ran
with (``config.json``) and the exact command line (``command.txt``), as CleanRL and
rl-baselines3-zoo do. Run folders are named ``<task>__<agent>__<seed>__<unix time>``.
This module also owns the other bookkeeping that several commands share: dataclass
configurations to and from JSON, file checksums, a lock so that two processes never
write one output folder at once, and the command-line error handling (one line,
traceback behind ``--debug``).
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import shlex
import subprocess
import sys
import threading
import time
import types
import typing
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, TypeVar

from envs.errors import MissingFileError, UserError
from envs.io import atomic_write_json, atomic_write_text, sha256_bytes

T = TypeVar("T")

RUN_FOLDER_SEPARATOR = "__"


def run_name(task: str, agent: str, seed: int, unix_time: int | None = None) -> str:
    """``<task>__<agent>__<seed>__<unix time>``, CleanRL's run-folder convention."""
    stamp = int(time.time()) if unix_time is None else int(unix_time)
    return RUN_FOLDER_SEPARATOR.join([task, agent, str(int(seed)), str(stamp)])


def new_run_dir(root: str | Path, task: str, agent: str, seed: int) -> Path:
    """Create a fresh run folder under ``root`` (never reuses an existing one)."""
    root = Path(root)
    stamp = int(time.time())
    while True:
        path = root / run_name(task, agent, seed, stamp)
        try:
            path.mkdir(parents=True, exist_ok=False)
            return path
        except FileExistsError:
            stamp += 1  # two runs started within one second: the later one takes the next second


def command_line(module: str, argv: Sequence[str] | None) -> str:
    """The command that reproduces a run: ``python -m <module> <argv...>``.

    ``argv`` is what the command's ``main`` was given; ``None`` means the real
    process arguments. A ``main(argv)`` called from Python (e.g. a test) records its
    own arguments, never pytest's.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    return shlex.join([Path(sys.executable).name, "-m", module, *args])


def to_json(config: Any) -> dict[str, Any]:
    """A dataclass as JSON-ready data (paths as strings, tuples as lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config), default=str))


def from_json(cls: type[T], data: dict[str, Any]) -> T:
    """Rebuild dataclass ``cls`` from ``to_json`` output, with nested dataclasses, paths
    and (nested) tuples restored from the field types; unknown fields are refused by name.
    The suite's one dataclass-from-dict path (``SearchConfig.from_dict`` and
    ``ModelConfig.from_dict`` are this)."""
    if not isinstance(data, dict):
        raise UserError(f"{cls.__name__} must be a JSON object, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise UserError(f"unknown {cls.__name__} fields: {unknown}")
    hints = typing.get_type_hints(cls)
    return cls(**{name: _restore(hints[name], value) for name, value in data.items()})


def _restore(hint: Any, value: Any) -> Any:
    if value is None:
        return None
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        return _restore(options[0], value) if len(options) == 1 else value
    if dataclasses.is_dataclass(hint) and isinstance(value, dict):
        from_dict = getattr(hint, "from_dict", None)
        return from_dict(value) if from_dict else from_json(hint, value)  # type: ignore[arg-type]
    if hint is Path or hint == Path:
        return Path(value)
    if origin is tuple or hint is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:  # tuple[X, ...]
            return tuple(_restore(args[0], v) for v in value)
        if args:  # tuple[A, B, C]
            if len(args) != len(value):
                raise UserError(f"expected {len(args)} values for {hint}, got {value!r}")
            return tuple(_restore(a, v) for a, v in zip(args, value, strict=True))
        return tuple(value)
    return value


CONFIG_NAME = "config.json"
CONFIG_CHECKSUM_NAME = "config_sha256.json"
"""Beside ``config.json``: the SHA-256 of the whole config and of each of its fields, written
with it, so that a resumption can refuse an edited config and name what was edited."""


class RunConfigChangedError(UserError):
    """A run folder's ``config.json`` no longer matches the checksums it was written with."""


def config_fields(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A JSON config's leaves by dotted name (``model.latent_dim``); lists are leaves."""
    fields: dict[str, Any] = {}
    for name, value in config.items():
        if isinstance(value, dict) and value:
            fields.update(config_fields(value, f"{prefix}{name}."))
        else:
            fields[f"{prefix}{name}"] = value
    return fields


def config_checksums(config: dict[str, Any]) -> dict[str, Any]:
    """SHA-256 of the whole JSON config and of each field (``config_fields``)."""
    return dict(
        config_sha256=json_sha256(config, 64),
        fields_sha256={name: json_sha256(v, 64) for name, v in config_fields(config).items()},
    )


def write_run_files(
    run_dir: Path, config: dict[str, Any], module: str, argv: Sequence[str] | None
) -> str:
    """Write ``config.json`` (with its checksums) and ``command.txt`` into ``run_dir``;
    returns the command."""
    command = command_line(module, argv)
    # the checksums first: a kill between the two writes leaves no config to resume from,
    # never a config without its checksums
    atomic_write_json(run_dir / CONFIG_CHECKSUM_NAME, config_checksums(config))
    atomic_write_json(run_dir / CONFIG_NAME, config)
    atomic_write_text(run_dir / "command.txt", command + "\n")
    return command


def read_run_config(run_dir: Path) -> dict[str, Any]:
    """A run folder's ``config.json``, refused unless it matches the checksums written with it.

    A resumed run must continue with the settings its checkpoint was trained with: an
    edited learning rate, seed or batch size would otherwise be applied mid-run and
    recorded as the run's config. The refusal names the fields that differ.
    """
    path = run_dir / CONFIG_NAME
    if not path.is_file():
        raise MissingFileError(f"{run_dir} is not a run folder (no {CONFIG_NAME})")
    try:
        config = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise RunConfigChangedError(f"{path} is damaged: {exc}") from None
    sums_path = run_dir / CONFIG_CHECKSUM_NAME
    try:
        recorded = json.loads(sums_path.read_text())
        recorded_whole, recorded_fields = recorded["config_sha256"], recorded["fields_sha256"]
    except (OSError, ValueError, KeyError, TypeError):
        raise RunConfigChangedError(
            f"{run_dir} has no readable {CONFIG_CHECKSUM_NAME} (the checksums of its "
            f"{CONFIG_NAME}), so an edited config cannot be told apart: start a new run"
        ) from None
    if not isinstance(config, dict) or not isinstance(recorded_fields, dict):
        raise RunConfigChangedError(f"{path} or {sums_path} is not a JSON object")
    found = config_checksums(config)
    if found["config_sha256"] == recorded_whole:
        return config
    names = set(recorded_fields) | set(found["fields_sha256"])
    changed = sorted(n for n in names if recorded_fields.get(n) != found["fields_sha256"].get(n))
    raise RunConfigChangedError(
        f"{path} was changed after the run started (changed fields: "
        f"{', '.join(changed) or 'none named; its checksums were edited'}): a resumed run "
        f"keeps the config it was started with; undo the edit, or start a new run"
    )


def append_command(run_dir: Path, note: str, module: str, argv: Sequence[str] | None) -> None:
    """Record a later command on an existing run (e.g. a resumption) in ``command.txt``."""
    with open(run_dir / "command.txt", "a") as fh:
        fh.write(f"# {note}:\n{command_line(module, argv)}\n")


def file_sha256(path: str | Path, length: int = 16) -> str:
    """Hex SHA-256 of a file's bytes, cut to ``length`` characters."""
    return sha256_bytes(Path(path).read_bytes())[:length]


def json_sha256(data: Any, length: int = 16) -> str:
    """Hex SHA-256 of JSON data in canonical form (sorted keys), cut to ``length``."""
    return sha256_bytes(json.dumps(data, sort_keys=True).encode())[:length]


def check_format(
    found: Any, expected: int, what: str, remedy: str, error: type[Exception] = UserError
) -> None:
    """Refuse a file whose format number is not the one this code reads."""
    if found != expected:
        raise error(f"{what} has format {found}; this code reads {expected}: {remedy}")


class FolderBusyError(UserError, RuntimeError):
    """Another process is writing the same output folder."""


@contextmanager
def exclusive_folder(folder: str | Path, what: str = "output folder") -> Iterator[Path]:
    """Hold an exclusive lock on ``folder`` (``.lock`` inside it) while writing it.

    A second writer is refused at once with a clear message instead of silently
    overwriting the first one's results. The lock is the kernel's (``flock``), so a
    killed process never leaves a stale lock behind.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise UserError(f"{what} {folder} is a file, not a folder: name another")
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process"
            raise FolderBusyError(
                f"{what} {folder} is being written by {holder}; wait for it, or use another folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"process {os.getpid()}\n".encode(), 0)
        yield folder
    finally:
        os.close(fd)


def parse_args(spec: Any, argv: Sequence[str] | None, module: str, default: Any = None) -> Any:
    """``tyro.cli(spec)`` on ``argv``, its defaults from ``default`` (a preset) when given.

    ``--help`` prints tyro's help and exits 0. A bad option or value, which tyro reports in a
    panel and exits 2 on, is a ``UserError`` instead: the panel's text in one line, which
    ``run_cli`` prints as ``error: ...`` (the one convention of every command).
    """
    import contextlib
    import io

    import tyro

    preset = {} if default is None else {"default": default}  # a None default warns
    shown = io.StringIO()
    try:
        with contextlib.redirect_stdout(shown), contextlib.redirect_stderr(shown):
            return tyro.cli(
                spec,
                args=None if argv is None else list(argv),
                prog=f"python -m {module}",
                **preset,
            )
    except SystemExit as exc:
        if exc.code in (0, None):  # --help
            sys.stdout.write(shown.getvalue())
            raise
        raise UserError(panel_line(shown.getvalue())) from None


_PANEL_EDGES = "│╭╮╰╯─┃┏┓┗┛━ |+"


def panel_line(text: str) -> str:
    """A tyro error panel's text as one line: its frame, title, rules, the option's help
    and the help pointer dropped."""
    kept = []
    for line in text.splitlines():
        line = line.strip(_PANEL_EDGES)
        if line.startswith(("Argument helptext", "For full helptext")):
            break
        if line and set(line) - set(_PANEL_EDGES + "-="):
            kept.append(" ".join(line.split()))
    kept = kept[1:] if len(kept) > 1 else kept  # the panel's title ("Value error")
    return " ".join(kept) or "bad command line (see --help)"


WORKER_THREADS = "compare"
"""The name prefix of ``analysis.compare``'s worker threads (``--workers``)."""

EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C: 128 + SIGINT, what shells report for a process it stopped."""


def run_cli(main: Callable[[list[str]], Any], argv: Sequence[str] | None = None) -> None:
    """Run a command's ``main(argv)``; a user error prints one line and exits 2, Ctrl-C
    (SIGINT) one line and exits 130 (128 + SIGINT, the shell's convention).

    ``--debug`` anywhere on the command line (removed before ``main`` sees it) shows
    the full traceback instead.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    args = [a for a in args if a != "--debug"]
    try:
        status = main(args)
    except KeyboardInterrupt:
        if debug:
            raise
        # every command saves as it goes (episodes, shards, bank chunks, checkpoints); the
        # leading newline ends a progress bar's line (and the terminal's ^C) first
        print(
            "\ninterrupted: finished work is kept; rerun the command to resume "
            "(training: --resume RUN)",
            file=sys.stderr,
        )
        if any(t.is_alive() and t.name.startswith(WORKER_THREADS) for t in threading.enumerate()):
            # a worker thread still in an agent's decision (one that may never return):
            # exiting normally would join it forever, so end the process here, every
            # finished row already on disk (writes are atomic, made by this thread)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(EXIT_INTERRUPTED)
        raise SystemExit(EXIT_INTERRUPTED) from None
    except UserError as exc:  # anything else (a numpy, torch or OS error) is a bug: its traceback
        if debug:
            raise
        print(f"error: {exc} (rerun with --debug for the traceback)", file=sys.stderr)
        raise SystemExit(2) from None
    if isinstance(status, int) and not isinstance(status, bool) and status:
        raise SystemExit(status)  # a command's own status (``--check``: out of date)


def suite_version() -> str:
    """This distribution's installed version (``unknown`` when it is not installed)."""
    try:
        return version("yolo-active-search")
    except PackageNotFoundError:
        return "unknown"


def git_commit(root: Path | None = None) -> str:
    """The checkout's commit, with ``+dirty`` when tracked files differ from it."""
    root = root or Path(__file__).resolve().parent.parent

    def git(*args: str) -> str:
        done = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=False)
        return done.stdout.strip()

    head = git("rev-parse", "HEAD")
    if not head:
        return "unknown"
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return head[:12] + ("+dirty" if dirty else "")


def source_closure(
    roots: Sequence[str], packages: Sequence[str], root: Path | None = None
) -> list[Path]:
    """The source files of the modules ``roots`` and of every module of ``packages`` they
    import, directly or not: every import statement counts, also those inside functions
    (the agent registry imports each agent's module when it builds it), and a module's
    package ``__init__`` too. Resolved from the files alone (nothing is imported): what
    provenance hashes as "the code that decides an episode", derived, not kept by hand."""
    import ast

    base = root or Path(__file__).resolve().parent.parent

    def origin(name: str) -> Path | None:
        path = base.joinpath(*name.split("."))
        for candidate in (path.with_suffix(".py"), path / "__init__.py"):
            if candidate.is_file():
                return candidate
        return None  # a name imported from a module, not a module

    def inside(name: str) -> bool:
        return name.split(".")[0] in packages

    seen: dict[str, Path] = {}
    todo = [r for r in roots if inside(r)]
    while todo:
        name = todo.pop()
        if name in seen or (path := origin(name)) is None:
            continue
        seen[name] = path
        parts = name.split(".")
        todo.extend(".".join(parts[:k]) for k in range(1, len(parts)))  # their __init__ runs
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                todo.extend(a.name for a in node.names if inside(a.name))
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: from .x import y
                    anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                    target = f"{anchor}.{node.module}" if node.module else anchor
                else:
                    target = node.module or ""
                if inside(target):
                    todo.append(target)
                    todo.extend(f"{target}.{a.name}" for a in node.names)  # submodules
    return sorted(set(seen.values()))
