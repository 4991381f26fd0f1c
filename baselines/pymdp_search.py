"""``aif-pymdp``: active inference with a hand-specified discrete generative model (pymdp).

The agent is a textbook discrete-state POMDP active-inference agent built with
``inferactively-pymdp`` 1.0.4 (the JAX ``pymdp.agent.Agent``). Nothing is learnt: the
model is written down from the camera's geometry (``envs.scene.footprints``) and the
task's rules, and a fixed detector turns each rendered view into a discrete outcome.

**Hidden states** (two factors; every modality depends on both):

* ``s0``, the *placement*: the target cube's cell, ``config.num_cells`` states, static
  (``B[0]`` is the identity, one dummy control). On a level whose scene holds ``k``
  look-alikes of the target's colour (another shape, same colour: the colour detector
  cannot tell them from the cube off the view's centre) each state is the target's cell
  *and* the set of cells of those look-alikes, ``num_cells * C(num_cells - 1, k)`` states
  (600 on ``lookalike`` and ``zoom``, 2352 on ``large``, all ``k = 1``); with ``track_lookalikes=False``
  the state is the target's cell alone and the look-alikes are summed out of ``A`` (see
  *Approximations*). The target's marginal is ``belief()``.
* ``s1``, the *camera pose*: ``config.num_poses`` poses plus one dummy ``start`` state
  (the home configuration, before any view). It is controlled: ``B[1][s', s, u] = 1``
  iff ``s' = u`` (the arm goes to the chosen pose, from anywhere; ``u`` ranges over the
  ``num_poses`` real poses, so the start is never re-entered).

**Outcomes** (two modalities, three with high poses):

* ``o0``, *detection*: which cells of the current view's footprint show an object of the
  target's colour. Each footprint cell is a *slot* (slot ``j`` of pose ``p`` is the
  ``j``-th cell, in index order, of ``footprints(config)[p]``), and the outcome is a
  subset of at most ``1 + k`` slots: outcome 0 is "not in view" (empty set); on the
  paper level (``k = 0``) outcome ``1 + j`` is "the target was detected at slot ``j``".
  ``A[0][o, s0, p] = 1 - eps`` for the subset ``footprint(p) & cells(s0)`` and
  ``eps / (|o0| - 1)`` for every other outcome, ``eps = error_rate = 0.02``: the detector
  reports a wrong outcome with probability ``eps``, so a missed or phantom detection
  never drives a belief to exactly 0. From ``start`` the outcome is "not in view" with
  probability 1 (uninformative).
* ``o1``, *goal*: whether the target is under the camera's centre (the centre of low pose
  ``i < num_cells`` is cell ``i``, ``envs.scene.grid_xy``; high poses have no goal cell).
  Exact (no error): the environment ends the episode at the goal, so every view the
  agent gets to act on is observed as "not goal". This is the suite's ``aif``
  ``visited_not_goal`` evidence, written into the likelihood.
* ``o2``, *cube from above* (levels with high poses only): which footprint slot holds
  the cube, or "none" (outcome 0). A high view whose footprint holds every object of
  the target's colour shows which is the cube (``baselines.ideal_observer.size_order``:
  the sphere and the cylinder show less colour mass than a cube, the tile more), so
  ``A[2][1 + slot(target), s0, p] = 1 - eps`` there; any other high view, a low view and
  ``start`` give "none" (a low view's shape is the centre cell's, which ``o1`` covers;
  "none" from them has probability 1, so they gain nothing from ``o2``).

**Preferences and priors.** ``C[0] = 0``; ``C[1] = [0, c]`` with ``c = goal_preference``
(nats of log-preference for "target under the centre", default 2). ``D[0]`` is uniform
over placements (the scene sampler puts objects on distinct uniform cells); ``D[1]`` is
the ``start`` state.

**Expected free energy**, as pymdp computes it (``control.compute_neg_efe_policy``):
for a policy ``pi``, per future step ``tau``, with ``Q(s|pi)`` from ``B`` and
``Q(o|pi) = A Q(s|pi)``,

    neg_efe(pi) = sum_tau  [ H[Q(o|pi)] - E_Q(s|pi) H[A] ]   (epistemic: information gain)
                         + [ Q(o|pi) . C ]                    (pragmatic: expected utility)
    G(pi) = -neg_efe(pi) = -(epistemic) - (pragmatic),
    q(pi) = softmax(gamma * neg_efe + ln E) = softmax(-gamma G + ln E).

Both terms are summed over modalities, so the goal modality's (binary) information gain
about the centre cell is added to the detection modality's, which also covers that cell:
a small extra pull towards poses whose centre is likely, inherent to pymdp's sum.

**Perception front-end** (the rendered 64 x 64 image to ``o0``). Levels without
distractors or high poses (the paper level):
``baselines.search.ColourHeuristic.locate`` (target-channel dominance, centroid to world
xy through the pinhole geometry), whose nearest cell is the detection. The other levels:
``baselines.template.TemplateHeuristic._blobs``, which finds each blob of the
target's colour (chromaticity direction taken from the preferred image, so nearby hues
such as orange are rejected) and its cell, through the pinhole geometry of the pose's
own height. Its shape test (cube or look-alike) can judge
only a blob wholly in view, which with these cameras is the centre cell's object alone,
and that cell's outcome is already known from the episode going on (``o1``); so shape
adds nothing here and a blob of the target's colour becomes a colour detection, which
``A`` explains as the target or a look-alike of its colour.

**High views** (``zoom``: 9 poses at 0.37 m, each showing 16 to 25 cells, rendered at
16 x 16 pixels and shown at 64 x 64, so about 3 x 3 real pixels a cell). A high pose's
``o0`` slots are the cells of its (larger) footprint, so its detection outcomes are the
subsets of at most ``1 + k`` of up to 25 slots (326 outcomes on ``zoom``), with the same
``eps``, and it has no goal cell (``o1`` is "not goal" there by construction). Colour
survives the height and so does size, which ``o2`` reads (``ViewReader.cell_sizes``:
each blob's target-colour mass, allowing for its place in view; the centre high view
tells the cube from its look-alike by it in 69 of 70 dev and validation scenes and the
green pair is the hard one, docs/levels.md). On ``zoom``
the one-step EFE picks the centre high pose first: its footprint covers the whole table,
so its expected information gain about the placement is the largest, and after it the
belief sits on the cube's cell. More detected cells than
``1 + k`` (never seen on the dev banks) keep the cube-shaped ones first, then the lowest
cell indices; a detection mapped outside the footprint is dropped. Both are counted
(``self.dropped_detections``).

**Inference** is pymdp's fixed-point iteration (``inference_algo="fpi"``, 3 iterations):
the pose is known exactly, so the mean-field split of ``s0`` and ``s1`` is exact and the
placement posterior is Bayes' rule. The empirical prior of each step is
``Agent.update_empirical_prior`` (``B`` applied to the last posterior and action).

**Planning.** ``planner="efe"`` (default): ``Agent.infer_policies`` over the
``num_poses`` one-step policies (horizon 1). ``planner="si"``: pymdp's sophisticated
inference (``pymdp.planning.si.si_policy_search``), a tree search that conditions on each
imagined outcome (horizon ``si_horizon >= 2``, policies pruned below probability
``1/16`` after a softmax with precision ``si_gamma``, outcomes below ``1/16``). The action
is deterministic: the argmax of ``q(pi)`` (equivalently of ``neg_efe``) over poses not
yet visited (the suite's ``visited_not_goal`` rule: a visited pose was not the goal,
because the episode went on; all poses are allowed again once all have been visited);
ties go to the lowest pose index. ``reset``'s seed is unused: the agent is deterministic.
Each ``Agent`` is built and JIT-compiled once, in ``__init__`` (``compile_s``).

**Budget**: 0.25 s a decision. Measured (docs/results.md, "Peers"): 1-step EFE takes a
few ms a decision on ``paper`` and ``large`` (target cell summed over look-alikes),
~45 ms on ``lookalike`` (600 joint placements) and ~0.1 s on ``zoom`` (600 placements,
326 outcomes); ``large``'s 2352 joint placements
(~0.85 s) and sophisticated inference on ``lookalike`` (~1.1 s) or at horizon 3 on
``paper`` (~0.35 s) do not fit, so ``track_lookalikes`` is automatic
(``MAX_TRACKED_STATES``) and ``planner`` defaults to ``"efe"``. On ``paper`` a horizon of
2 bought nothing measurable (3.00 against 2.95 dev steps).

**Approximations.** The detector is the only source of error the model knows (``eps``).
With ``track_lookalikes=False`` the look-alike's cell is summed out of ``A`` afresh at
every view, so seeing the same look-alike twice counts twice (over-confident in it).
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from math import comb  # noqa: E402
from typing import Any, Literal  # noqa: E402

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from pymdp.agent import Agent  # noqa: E402
from pymdp.planning.si import si_policy_search  # noqa: E402

from baselines.ideal_observer import ViewReader, lookalike_shapes, size_order  # noqa: E402
from baselines.pymdp_model import (  # noqa: E402
    MAX_TRACKED_STATES,
    SearchModel,
    build_model,
    make_agent,
    same_colour_lookalikes,
)
from baselines.search import ColourHeuristic  # noqa: E402
from baselines.template import TemplateHeuristic  # noqa: E402
from envs.config import COLOURS, SearchConfig  # noqa: E402
from envs.errors import UserError  # noqa: E402
from envs.scene import grid_xy  # noqa: E402

Planner = Literal["efe", "si"]


@eqx.filter_jit
def _infer(agent: Agent, obs: list[jax.Array], prior: list[jax.Array]) -> list[jax.Array]:
    """Posterior over (placement, pose) after one observation."""
    qs = agent.infer_states(obs, prior)
    assert isinstance(qs, list)
    return qs


@eqx.filter_jit
def _predict(agent: Agent, action: jax.Array, qs: list[jax.Array]) -> list[jax.Array]:
    """Empirical prior of the next step: ``B`` applied to the posterior and the action."""
    return agent.update_empirical_prior(action, qs)


@eqx.filter_jit
def _plan_efe(agent: Agent, qs: list[jax.Array]) -> tuple[jax.Array, jax.Array]:
    """``(q_pi, neg_efe)`` of the one-step policies."""
    return agent.infer_policies(qs)


SiSearch = Callable[..., tuple[jax.Array, dict[str, Any]]]


@dataclass
class _Slot:
    """One look-alike count's model, its pymdp agent and (``planner="si"``) its tree search."""

    model: SearchModel
    agent: Agent
    search: SiSearch | None
    build_s: float
    compile_s: float = 0.0


class PymdpSearch:
    """Active inference with a hand-specified discrete model in pymdp (``Policy``)."""

    name = "aif-pymdp"

    def __init__(
        self,
        config: SearchConfig,
        *,
        planner: Planner = "efe",
        error_rate: float = 0.02,
        goal_preference: float = 2.0,
        track_lookalikes: bool | None = None,
        gamma: float = 16.0,
        si_horizon: int = 2,
        si_gamma: float = 8.0,
        si_max_nodes: int = 1024,
        warm_up: bool = True,
    ) -> None:
        """``track_lookalikes=None`` (auto): keep the look-alikes' cells in the state while
        the placement factor has at most ``MAX_TRACKED_STATES`` states, else sum them out."""
        if planner not in ("efe", "si"):
            raise UserError(f"planner must be 'efe' or 'si', got {planner!r}")
        if planner == "si" and si_horizon < 2:
            raise UserError(f"sophisticated inference needs si_horizon >= 2, got {si_horizon}")
        self.config = config
        self.planner = planner
        self.num_poses = config.num_poses
        self.colour = ColourHeuristic(config)
        self.template = TemplateHeuristic(config)
        self.reader = ViewReader(config) if config.high_grid else None
        # the colour heuristic's geometry is the low poses'; high views go to the template
        self.use_template = bool(config.distractors) or config.high_grid > 0
        self._slots: dict[int, _Slot] = {}
        for k in sorted({same_colour_lookalikes(config, t) for t in range(len(COLOURS))}):
            t0 = time.perf_counter()
            track = track_lookalikes
            if track is None:
                track = config.num_cells * comb(config.num_cells - 1, k) <= MAX_TRACKED_STATES
            model = build_model(
                config,
                k,
                track_lookalikes=track,
                error_rate=error_rate,
                goal_preference=goal_preference,
            )
            agent = make_agent(model, gamma=gamma)
            search = None
            if planner == "si":
                combos = int(np.prod([a.shape[0] for a in model.A]))
                search = si_policy_search(
                    horizon=si_horizon,
                    max_nodes=si_max_nodes,
                    max_branching=max(agent.policies.num_policies, combos),
                    gamma=si_gamma,
                )
            slot = _Slot(model, agent, search, time.perf_counter() - t0)
            if warm_up:
                slot.compile_s = self._warm_up(slot)
            self._slots[k] = slot
        self.decision_s: list[float] = []
        """Wall time of every ``act`` call since construction, seconds."""
        self.dropped_detections = 0
        self.reset(0, np.zeros((config.image_size,) * 2 + (3,), np.uint8))

    def _warm_up(self, slot: _Slot) -> float:
        """Compile every jitted step once (the first calls); returns the seconds it took."""
        t0 = time.perf_counter()
        qs = _infer(slot.agent, self._obs(slot.model, 0, 0), slot.agent.D)
        out: Any = (_plan_efe(slot.agent, qs), _predict(slot.agent, jnp.array([[0, 0]]), qs))
        if slot.search is not None:
            out = (out, slot.search(slot.agent, qs)[0])
        jax.block_until_ready(out)
        return time.perf_counter() - t0

    @property
    def build_s(self) -> float:
        """Seconds spent building the models' tensors and pymdp ``Agent``s."""
        return sum(slot.build_s for slot in self._slots.values())

    @property
    def compile_s(self) -> float:
        """Seconds of the first (compiling) calls of every jitted step, all models."""
        return sum(slot.compile_s for slot in self._slots.values())

    @staticmethod
    def _obs(model: SearchModel, detection: int, goal: int, cube: int = 0) -> list[jax.Array]:
        """One step's outcomes, one per modality of ``model`` (``o2`` only with high poses)."""
        return [jnp.array([o]) for o in (detection, goal, cube)[: len(model.A)]]

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        self.target = int(target)
        self.colour.reset(self.target, preferred)
        self.template.reset(self.target, preferred)
        if self.reader is not None:
            self.reader.reset(self.target, preferred)
        self.slot = self._slots[same_colour_lookalikes(self.config, self.target)]
        self.model = self.slot.model
        self.visited: set[int] = set()
        self.qs: list[jax.Array] | None = None
        self.last_neg_efe: np.ndarray | None = None
        self.last_outcome: int | None = None

    def detect(self, image: np.ndarray, pose: int) -> list[int]:
        """Cells of ``pose``'s footprint where the detector sees the target's colour."""
        fp = self.model.slot_of[pose] >= 0
        if self.use_template:
            blobs = self.template._blobs(image, pose)
            ranked = sorted({(not cube, cell) for cell, _, cube in blobs})
            cells = list(dict.fromkeys(cell for _, cell in ranked))
        else:
            found = self.colour.locate(image, pose)
            xy = grid_xy(self.config)
            cells = [] if found is None else [int(np.argmin(np.linalg.norm(xy - found, axis=1)))]
        kept = [c for c in cells if fp[c]][: 1 + self.model.same_colour]
        self.dropped_detections += len(cells) - len(kept)
        return kept

    def cube_from_above(self, image: np.ndarray, pose: int) -> int:
        """``o2`` of a view: from a high pose showing as many objects of the target's colour
        as the scene holds, 1 + the slot of the one whose size says cube; else 0 ("none")."""
        if self.reader is None or not self.config.is_high(pose):
            return 0
        masses = self.reader.cell_sizes(image, pose)
        if len(masses) != 1 + self.model.same_colour:
            return 0
        shapes = lookalike_shapes(self.config, self.target)
        return 1 + int(self.model.slot_of[pose, size_order(masses, shapes)[0]])

    def observe(self, image: np.ndarray, pose: int) -> np.ndarray:
        """Update the belief with the view from ``pose`` (``num_poses``: the reset view).

        Returns the belief over the target's cell.
        """
        if pose == self.num_poses:  # home configuration: nothing in view yet
            return self.update(0, pose)
        detection = self.model.outcome_index(self.detect(image, pose), pose)
        return self.update(detection, pose, self.cube_from_above(image, pose))

    def update(self, outcome: int, pose: int, cube: int = 0) -> np.ndarray:
        """Bayes (pymdp ``infer_states``) with detection ``outcome`` and cube-from-above
        ``cube`` seen from ``pose``, and "not the goal" (the episode went on). Returns the
        belief over the target's cell."""
        agent = self.slot.agent
        if pose == self.num_poses:  # the episode's first observation: the prior D
            prior = agent.D
        else:
            assert self.qs is not None, "a view before the reset observation"
            prior = _predict(agent, jnp.array([[0, pose]]), self.qs)
        self.last_outcome = outcome
        self.qs = _infer(agent, self._obs(self.model, outcome, 0, cube), prior)
        return self.belief()

    def belief(self) -> np.ndarray:
        """(N,) current belief over the target's cell."""
        assert self.qs is not None
        return self.model.target_marginal(np.asarray(self.qs[0][0, -1], dtype=np.float64))

    def choose(self) -> int:
        """Argmax of q(pi) over poses not yet visited (all, once every pose has been).

        ``efe``: q(pi) = softmax(gamma * neg_efe) with a uniform E, monotone in neg_efe, so
        the rank is taken on neg_efe (q(pi) may underflow). ``si``: the tree root's q(pi),
        ties (pruned policies all sit at ~0) broken by the one-step neg_efe.
        """
        assert self.qs is not None
        agent = self.slot.agent
        _, neg_efe = _plan_efe(agent, self.qs)
        self.last_neg_efe = np.asarray(neg_efe[0], dtype=np.float64)
        primary = self.last_neg_efe
        if self.slot.search is not None:
            q_pi, _ = self.slot.search(agent, self.qs)
            primary = np.asarray(q_pi[0], dtype=np.float64)
        actions = np.asarray(agent.policies.policy_arr[:, 0, 1])
        allowed = np.array([a not in self.visited for a in actions.tolist()])
        if not allowed.any():
            allowed[:] = True
        order = np.lexsort((-self.last_neg_efe, -np.where(allowed, primary, -np.inf)))
        return int(actions[order[0]])

    def act(self, obs: dict[str, np.ndarray]) -> int:
        t0 = time.perf_counter()
        pose = int(obs["pose_index"])
        if not 0 <= pose <= self.num_poses:
            raise UserError(f"observation pose_index {pose} is outside 0..{self.num_poses}")
        if pose < self.num_poses:
            self.visited.add(pose)
        self.observe(np.asarray(obs["image"]), pose)
        action = self.choose()
        self.decision_s.append(time.perf_counter() - t0)
        return action


def build_pymdp_policy(config: SearchConfig, **kwargs: Any) -> PymdpSearch:
    """The ``aif-pymdp`` agent for a task configuration (``PymdpSearch``'s defaults)."""
    return PymdpSearch(config, **kwargs)
