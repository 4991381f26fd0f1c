"""``aif-pymdp``'s hand-specified generative model: the discrete POMDP over the target's cell
(and the look-alike's, where that fits), its detection likelihood ``A`` from the footprints,
and the pymdp ``Agent`` made from it. ``baselines.pymdp_search``'s module doc describes the
model in full; this module builds it, ``PymdpSearch`` there acts with it.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")  # before jax is imported: pymdp runs on the CPU

from dataclasses import dataclass  # noqa: E402
from itertools import combinations  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from pymdp.agent import Agent  # noqa: E402

from envs.config import COLOURS, SearchConfig  # noqa: E402
from envs.errors import UserError  # noqa: E402
from envs.scene import footprints, grid_xy, pose_xy  # noqa: E402

__all__ = [
    "MAX_A_ENTRIES",
    "MAX_TRACKED_STATES",
    "SearchModel",
    "build_model",
    "centre_cells",
    "make_agent",
    "same_colour_lookalikes",
]


MAX_A_ENTRIES = 40_000_000
"""Refuse a joint model whose detection tensor would exceed this many entries."""
MAX_TRACKED_STATES = 1_000
"""Largest placement factor kept when ``track_lookalikes`` is automatic: ``lookalike``'s 600
states cost ~40 ms a decision here, ``large``'s 2352 ~0.85 s (over the 0.25 s budget)."""


@dataclass(frozen=True)
class SearchModel:
    """The generative model's tensors (numpy, no batch axis) and its bookkeeping."""

    A: list[np.ndarray]
    """``[A_detection (O, S, P + 1), A_goal (2, S, P + 1)]``, and with high poses
    ``A_cube (1 + max slots, S, P + 1)``."""
    B: list[np.ndarray]
    """``[identity (S, S, 1), moves (P + 1, P + 1, P)]``."""
    C: list[np.ndarray]
    D: list[np.ndarray]
    placements: np.ndarray
    """(S, 1 + k) cells of each placement state: the target's, then its look-alikes'
    ((S, 1) when the look-alikes are summed out)."""
    outcomes: tuple[tuple[int, ...], ...]
    """Detection outcome ``o`` is the subset ``outcomes[o]`` of footprint slots."""
    slot_of: np.ndarray
    """(P, N) slot of each cell in each pose's footprint, -1 outside it."""
    same_colour: int
    """k: look-alikes of the target's colour in the scene."""
    error_rate: float

    @property
    def num_poses(self) -> int:
        return int(self.slot_of.shape[0])

    @property
    def start(self) -> int:
        """Index of the dummy start pose state."""
        return self.num_poses

    def outcome_index(self, cells: list[int] | tuple[int, ...], pose: int) -> int:
        """Detection outcome of seeing the target's colour on ``cells`` from ``pose``."""
        slots = tuple(sorted(int(self.slot_of[pose, c]) for c in cells))
        if any(s < 0 for s in slots):
            raise UserError(f"cells {cells} are not all in pose {pose}'s footprint")
        return self.outcomes.index(slots)

    def target_marginal(self, q_placement: np.ndarray) -> np.ndarray:
        """(N,) belief over the target's cell from a belief over placements."""
        n = self.slot_of.shape[1]
        return np.bincount(self.placements[:, 0], weights=q_placement, minlength=n)


def centre_cells(config: SearchConfig) -> np.ndarray:
    """(P,) the cell under each pose's view centre (low pose i: cell i), -1 for high poses."""
    centre = np.full(config.num_poses, -1, dtype=np.int64)
    centre[: config.num_cells] = np.arange(config.num_cells)
    # the low poses and the cells share coordinates: pose i sits above cell i
    assert np.allclose(pose_xy(config)[: config.num_cells], grid_xy(config))
    return centre


def same_colour_lookalikes(config: SearchConfig, target: int) -> int:
    """How many distractors have the target's colour (look-alikes the colour cannot tell)."""
    return sum(colour == COLOURS[target] for _, colour in config.distractors)


def build_model(
    config: SearchConfig,
    same_colour: int = 0,
    *,
    track_lookalikes: bool = True,
    error_rate: float = 0.02,
    goal_preference: float = 2.0,
) -> SearchModel:
    """The A, B, C, D of the search (module docstring), as numpy arrays."""
    if not 0 < error_rate < 0.5:
        raise UserError(f"error_rate must lie in (0, 0.5), got {error_rate}")
    n, p = config.num_cells, config.num_poses
    fp = footprints(config)
    slot_of = np.full((p, n), -1, dtype=np.int64)
    for pose in range(p):
        cells = np.flatnonzero(fp[pose])
        slot_of[pose, cells] = np.arange(len(cells))
    max_slots = int(fp.sum(axis=1).max())
    seen = 1 + same_colour  # objects of the target's colour a view can show
    outcomes = tuple(
        subset for size in range(seen + 1) for subset in combinations(range(max_slots), size)
    )
    index = {subset: o for o, subset in enumerate(outcomes)}
    scenes = np.array(
        [
            (t, *rest)
            for t in range(n)
            for rest in combinations([c for c in range(n) if c != t], same_colour)
        ],
        dtype=np.int64,
    ).reshape(-1, seen)
    num_o = len(outcomes)
    if num_o * len(scenes) * (p + 1) > MAX_A_ENTRIES:
        raise UserError(
            f"the detection likelihood would hold {num_o * len(scenes) * (p + 1):,} entries "
            f"({same_colour} look-alikes of the target's colour on {n} cells): too large"
        )
    # true outcome of every (scene, pose): the footprint slots holding the target's colour
    slots = np.where(
        fp[:, scenes].transpose(1, 0, 2), slot_of[:, scenes].transpose(1, 0, 2), -1
    )  # (scenes, P, seen)
    true = np.array(
        [[index[tuple(sorted(s[s >= 0].tolist()))] for s in row] for row in slots]
    )  # (scenes, P)
    wrong = error_rate / (num_o - 1)
    a_det = np.full((num_o, len(scenes), p + 1), wrong, dtype=np.float64)
    np.put_along_axis(a_det[:, :, :p], true[None], 1.0 - error_rate, axis=0)
    a_det[:, :, p] = 0.0
    a_det[index[()], :, p] = 1.0  # from the start pose nothing is in view
    placements: np.ndarray = scenes
    if not track_lookalikes and same_colour > 0:
        # sum the look-alikes out: each target cell's scenes are equally likely
        a_det = a_det.reshape(num_o, n, -1, p + 1).mean(axis=2)
        placements = np.arange(n, dtype=np.int64)[:, None]
    a_cube = _cube_likelihood(config, fp, slot_of, scenes, error_rate)
    if a_cube is not None and not track_lookalikes and same_colour > 0:
        a_cube = a_cube.reshape(a_cube.shape[0], n, -1, p + 1).mean(axis=2)
    states = len(placements)
    centre = centre_cells(config)
    goal = np.zeros((2, states, p + 1))
    at_goal = placements[:, :1] == centre[None, :]  # (S, P)
    goal[1, :, :p] = at_goal
    goal[0, :, :p] = ~at_goal
    goal[0, :, p] = 1.0
    moves = np.zeros((p + 1, p + 1, p))
    moves[np.arange(p), :, np.arange(p)] = 1.0
    extra = [] if a_cube is None else [a_cube.astype(np.float32)]
    return SearchModel(
        A=[a_det.astype(np.float32), goal.astype(np.float32), *extra],
        B=[np.eye(states, dtype=np.float32)[:, :, None], moves.astype(np.float32)],
        C=[np.zeros(num_o, np.float32), np.array([0.0, goal_preference], np.float32)]
        + [np.zeros(a.shape[0], np.float32) for a in extra],
        D=[np.full(states, 1.0 / states, np.float32), np.eye(p + 1, dtype=np.float32)[p]],
        placements=placements,
        outcomes=outcomes,
        slot_of=slot_of,
        same_colour=same_colour,
        error_rate=error_rate,
    )


def _cube_likelihood(
    config: SearchConfig,
    fp: np.ndarray,
    slot_of: np.ndarray,
    scenes: np.ndarray,
    error_rate: float,
) -> np.ndarray | None:
    """``A_cube`` (``o2``) over the joint placements ``scenes`` (target cell first), or None
    without high poses: from a high pose whose footprint holds every same-colour object the
    cube's slot, from any other pose "none" (module docstring)."""
    if config.high_grid == 0:
        return None
    p = config.num_poses
    num_o = 1 + int(fp.sum(axis=1).max())
    a_cube = np.zeros((num_o, len(scenes), p + 1))
    a_cube[0] = 1.0  # "none": low poses and the start show nothing here
    wrong = error_rate / (num_o - 1)
    for pose in range(config.num_cells, p):
        all_in_view = fp[pose, scenes].all(axis=1)  # (scenes,)
        true = np.where(all_in_view, 1 + slot_of[pose, scenes[:, 0]], 0)
        a_cube[:, :, pose] = wrong
        a_cube[true, np.arange(len(scenes)), pose] = 1.0 - error_rate
    return a_cube


def make_agent(model: SearchModel, gamma: float = 16.0, num_iter: int = 3) -> Agent:
    """The pymdp ``Agent`` of a model: one-step policies, deterministic action selection."""
    return Agent(
        A=[jnp.asarray(a) for a in model.A],
        B=[jnp.asarray(b) for b in model.B],
        C=[jnp.asarray(c) for c in model.C],
        D=[jnp.asarray(d) for d in model.D],
        A_dependencies=[[0, 1]] * len(model.A),
        B_dependencies=[[0], [1]],
        control_fac_idx=[1],
        policy_len=1,
        gamma=gamma,
        action_selection="deterministic",
        inference_algo="fpi",
        num_iter=num_iter,
    )
