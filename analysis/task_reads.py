"""What an agent reads of the task's configuration: recorded while it is built and acts.

The agent table's "told" column lists, after ``config:``, the facts of the task each agent
is built from (``AgentSpec.reads``). They are declared beside the agent, and this module
records them: ``recording_reads`` hooks every read of a ``SearchConfig`` field or property
and every call of the task's derived facts in ``envs.scene`` (``footprints``,
``camera_poses``, ``pose_xy`` ...), wherever a module imported them, and names the
``TaskFact`` each one is. ``tests/test_task_reads.py`` builds every agent on real renders,
runs it, and fails when what it read and what its spec declares differ.

Reads inside a derived fact are that fact (``footprints`` reads the grid, the heights and
the field of view to compute the footprints; the agent reads the footprints). Comparing or
hashing a configuration (``==``, ``fingerprint``: a checkpoint checks it was made for this
task) reads no fact. Fields that are not facts an agent could be built from are not
recorded: the image size (each view has it) and the scene generator's settings (placement,
jitter, table colour), which no agent reads.
"""

from __future__ import annotations

import importlib
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import wraps
from pathlib import Path
from typing import Any

from analysis.agent_spec import TaskFact
from envs.config import SearchConfig

__all__ = ["FIELD_FACTS", "FUNCTION_FACTS", "recording_reads"]

FIELD_FACTS: dict[str, TaskFact | None] = {
    "grid_rows": TaskFact.GRID,
    "grid_cols": TaskFact.GRID,
    "spacing_m": TaskFact.GRID,
    "workspace_center_xy": TaskFact.GRID,
    "num_cells": TaskFact.GRID,
    "height_m": TaskFact.POSE_HEIGHTS,
    "high_height_m": TaskFact.POSE_HEIGHTS,
    "fov_rad": TaskFact.FOV,
    "cube_half_size_m": TaskFact.CUBE_SIZE,
    "high_grid": TaskFact.HIGH_POSES,
    "high_spacing_m": TaskFact.HIGH_POSES,
    "high_view_px": TaskFact.HIGH_POSES,
    "is_high": TaskFact.HIGH_POSES,
    "num_poses": TaskFact.POSE_COUNT,
    "distractors": TaskFact.LOOKALIKES,
    "num_objects": TaskFact.LOOKALIKES,
    "max_steps": TaskFact.STEP_LIMIT,
    "image_size": None,
    "placement": None,
    "cell_jitter_m": None,
    "table_rgb": None,
}
"""Each field and property of ``SearchConfig``, and the fact it is (None: not a fact)."""

FUNCTION_FACTS: dict[str, TaskFact | None] = {
    "envs.scene.grid_xy": TaskFact.GRID,
    "envs.scene.goal_indices": TaskFact.GRID,
    "envs.scene.high_grid_xy": TaskFact.HIGH_POSES,
    "envs.scene.pose_xy": TaskFact.POSE_POSITIONS,
    "envs.scene.pose_heights_m": TaskFact.POSE_HEIGHTS,
    "envs.scene.view_reach_m": TaskFact.FOV,
    "envs.scene.footprints": TaskFact.FOOTPRINTS,
    "envs.scene.camera_poses": TaskFact.VIEWPOINTS,
    "envs.scene.object_colours": TaskFact.LOOKALIKES,
    "envs.scene.object_shapes": TaskFact.LOOKALIKE_SHAPES,
    "envs.scene.object_half_height_m": TaskFact.CUBE_SIZE,
    "envs.scene.sample_scene": None,  # the scene itself: ``Told.SCENE``, tested on its own
    "envs.scene.validate_action": None,
    "baselines.ideal_observer.lookalike_shapes": TaskFact.LOOKALIKE_SHAPES,
}
"""Each function that derives a fact of the task from its configuration, and that fact."""

_QUIET = (
    "__eq__",
    "__hash__",
    "__repr__",
    "__post_init__",
    "fingerprint",
    "differences",
    "require_same",
    "to_dict",
)
"""Methods that check, compare, hash or print a configuration: no fact is read through them."""


class _Recorder(threading.local):
    def __init__(self) -> None:
        self.found: set[TaskFact] | None = None
        self.depth = 0


_STATE = _Recorder()


def _note(fact: TaskFact | None) -> None:
    if _STATE.found is not None and _STATE.depth == 0 and fact is not None:
        _STATE.found.add(fact)


@contextmanager
def _quiet() -> Iterator[None]:
    _STATE.depth += 1
    try:
        yield
    finally:
        _STATE.depth -= 1


def _quietly(function: Callable[..., Any], fact: TaskFact | None) -> Callable[..., Any]:
    """``function``, noting ``fact`` and reading nothing else while it runs."""

    @wraps(function)
    def call(*args: Any, **kwargs: Any) -> Any:
        _note(fact)
        with _quiet():
            return function(*args, **kwargs)

    return call


_HOOKED = threading.Lock()
"""The hooks are the process's: one recording at a time."""

SUITE_PACKAGES = ("envs", "aif", "baselines", "analysis")


def _clear_suite_caches() -> None:
    """Empty the module-level caches of the suite (``functools.cache``): a value cached
    before the block (``planners_by_target``'s planners) is computed, and read, again."""
    for name, module in list(sys.modules.items()):
        if name.split(".")[0] not in SUITE_PACKAGES or module is None:
            continue
        for value in list(vars(module).values()):
            clear = getattr(value, "cache_clear", None)
            if callable(clear) and getattr(value, "__module__", None) == name:
                clear()


@contextmanager
def recording_reads() -> Iterator[set[TaskFact]]:
    """A set that fills with the facts read of any ``SearchConfig`` while the block runs
    (``with recording_reads() as facts: ...``), starting from empty suite caches; every
    hook is removed after, whatever happens. One recording at a time in the process."""
    if not _HOOKED.acquire(blocking=False):
        raise RuntimeError("recording_reads runs once at a time (it hooks the process)")
    original_getattribute = SearchConfig.__getattribute__
    saved_methods = {n: SearchConfig.__dict__[n] for n in _QUIET if n in SearchConfig.__dict__}
    wrapped_methods = {
        name: SearchConfig.__dict__[name] for name in ("is_high",) if name in SearchConfig.__dict__
    }

    def getattribute(self: SearchConfig, name: str) -> Any:
        if not name.startswith("_") and name in FIELD_FACTS:
            fact = FIELD_FACTS[name]
            if name in wrapped_methods:
                _note(fact)
                with _quiet():
                    bound = original_getattribute(self, name)
                return _quietly(bound, None)
            _note(fact)
            with _quiet():  # a property's own reads are the property
                return original_getattribute(self, name)
        return original_getattribute(self, name)

    replaced: list[tuple[Any, str, Any]] = []
    found: set[TaskFact] = set()
    try:
        functions = {}
        for dotted in FUNCTION_FACTS:
            module_name, _, name = dotted.rpartition(".")
            functions[dotted] = getattr(importlib.import_module(module_name), name)
        for module in list(sys.modules.values()):
            namespace = getattr(module, "__dict__", None)
            if not isinstance(namespace, dict):
                continue
            for attribute, value in list(namespace.items()):
                for name, function in functions.items():
                    if value is function:
                        replaced.append((module, attribute, value))
                        setattr(module, attribute, _quietly(function, FUNCTION_FACTS[name]))
        setattr(SearchConfig, "__getattribute__", getattribute)  # noqa: B010 (a dunder hook)
        for name, method in saved_methods.items():
            setattr(SearchConfig, name, _quietly(method, None))
        _clear_suite_caches()
        _STATE.found, _STATE.depth = found, 0
        yield found
    finally:
        _STATE.found = None
        setattr(SearchConfig, "__getattribute__", original_getattribute)  # noqa: B010
        for name, method in saved_methods.items():
            setattr(SearchConfig, name, method)
        for module, attribute, value in replaced:
            setattr(module, attribute, value)
        _HOOKED.release()


@contextmanager
def recording_code() -> Iterator[set[str]]:
    """A set that fills with the suite's modules whose code runs in this thread while the
    block runs (``sys.setprofile``): which modules' ``TUNED_ON_DEV`` constants an agent's
    choices rest on (``tuned_on_dev``)."""
    roots = {str(Path(importlib.import_module(p).__file__ or "").parent) for p in SUITE_PACKAGES}
    found: set[str] = set()
    seen: dict[str, str | None] = {}

    def profile(frame: Any, event: str, arg: Any) -> None:
        if event != "call":
            return
        filename = frame.f_code.co_filename
        if filename not in seen:
            seen[filename] = (
                frame.f_globals.get("__name__")
                if any(filename.startswith(root) for root in roots)
                else None
            )
        module = seen[filename]
        if module is not None:
            found.add(module)

    previous = sys.getprofile()
    sys.setprofile(profile)
    try:
        yield found
    finally:
        sys.setprofile(previous)


def tuned_on_dev(modules: set[str]) -> dict[str, str]:
    """``module.NAME`` -> how it was chosen, for every ``TUNED_ON_DEV`` entry of ``modules``."""
    out = {}
    for name in sorted(modules):
        module = sys.modules.get(name)
        for constant, how in getattr(module, "TUNED_ON_DEV", {}).items():
            out[f"{name}.{constant}"] = how
    return out


paused = _quiet
"""``with paused(): ...``: what runs inside is not the agent's (the environment's step)."""
