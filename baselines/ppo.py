"""The Stable-Baselines3 PPO baseline: a memory observation, training, and a ``Policy``.

PPO sees the task through ``SearchMemory``, which turns the raw per-step
observation into what the active-inference agent keeps in its belief: every view
seen so far, where it was seen, and which colour to find. Training replays the
``train`` view bank (memory speed), evaluates on ``dev`` scenes only, and writes a
run folder; ``PPOPolicy`` runs a saved model through the common ``envs.policy``
interface on the live task or on any view bank.

Command line (``tyro``; every option has ``--help``)::

    python -m baselines.ppo train                      # default config: 1 M steps, ~7 min on 1 thread
    python -m baselines.ppo train --seed 1 --total-timesteps 200000
    python -m baselines.ppo eval --checkpoint baselines/checkpoints/ppo_default.zip

A training run writes ``runs/PandaActiveSearch-v1__ppo__<seed>__<unix time>/``
with ``config.json``, ``command.txt``, ``eval.csv`` (dev evaluations),
``train_log.csv`` (one row per rollout), ``learning_curve.png``, TensorBoard
logs under ``tb/``, and ``model.zip`` with ``model.json`` beside it (what
``load_ppo`` reads).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Annotated, Any, NamedTuple, SupportsFloat

import gymnasium as gym
import numpy as np
import torch
import tyro
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn
from tqdm import tqdm

from envs.active_search import ENV_ID
from envs.config import COLOURS, SearchConfig
from envs.io import atomic_write_json, atomic_write_text
from envs.policy import EpisodeResult, run_episode
from envs.scene import validate_action
from envs.splits import TRAINING_SPLITS, parse_seeds, refuse_split
from envs.view_bank import ViewBank, ViewBankSearchEnv

CHECKPOINT_FORMAT = 1
"""Bumped when the memory observation or the JSON beside a checkpoint changes meaning."""

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "ppo_default.zip"


# --------------------------------------------------------------------------- memory


def downsample(image: np.ndarray, cell_px: int) -> np.ndarray:
    """Block-mean an (H, H, 3) uint8 view to (cell_px, cell_px, 3) uint8.

    Integer arithmetic with round-half-up, so the same view always gives the
    same bytes (no float rounding differences between platforms).
    """
    size = image.shape[0]
    if image.shape != (size, size, 3) or size % cell_px:
        raise ValueError(
            f"view of shape {image.shape} cannot be block-averaged to {cell_px} px: "
            f"need a square RGB image whose side is a multiple of {cell_px}"
        )
    k = size // cell_px
    # two one-axis sums on a contiguous array: ~3x faster than one sum over (1, 3)
    rows = image.astype(np.uint16).reshape(cell_px, k, size * 3).sum(axis=1)
    blocks = rows.reshape(cell_px, cell_px, k, 3).sum(axis=2)
    return ((blocks + (k * k) // 2) // (k * k)).astype(np.uint8)


class MemoryCanvas:
    """Everything seen so far, where it was seen, and what to look for.

    - ``canvas``: (3, rows * cell_px, cols * cell_px) uint8, channels first; the
      latest view from pose ``i`` block-averaged to ``cell_px`` and pasted at pose
      ``i``'s grid cell (row ``i // cols``, column ``i % cols``). ``envs.scene.grid_xy``
      lays the grid out so that image-up is world +x in both the grid and each
      view, so spatial relations inside a view and between cells agree.
    - ``visited``: (N,) float32, 1 where a view was taken.
    - ``target``: (3,) float32 one-hot colour.

    Why this representation: a memory-less PPO policy sees one image and must
    infer the whole history from it, which is impossible here (the optimum
    depends on which cells were already ruled out). The active-inference agent
    keeps a belief built from all (view, viewpoint) pairs and the preferred
    observation; this canvas is that information, lossless in *where* and
    colour, lossy only in resolution: at the default 8 px per view a cube
    (0.05 m, ~14 px of a 64 px view; 0.04 m cubes, ~10 px, still >= 40 %) covers at
    least ~70 % of one canvas pixel against the grey table, and its position
    inside the view is kept to ~0.03 m, finer than the 0.1 m grid spacing. A fixed-size image keeps the policy a plain CNN
    (no recurrent PPO), and the one-hot target carries what the preferred image
    carries (it is fully determined by the colour).
    """

    def __init__(self, config: SearchConfig, cell_px: int = 8) -> None:
        if cell_px < 4 or config.image_size % cell_px:
            raise ValueError(
                f"cell_px must be >= 4 and divide image_size {config.image_size}, got {cell_px}"
            )
        self.config = config
        self.cell_px = cell_px
        self.num_poses = config.num_poses
        self._canvas = np.zeros(
            (3, config.grid_rows * cell_px, config.grid_cols * cell_px), dtype=np.uint8
        )
        self._visited = np.zeros(self.num_poses, dtype=np.float32)
        self._target = np.zeros(len(COLOURS), dtype=np.float32)

    @property
    def space(self) -> gym.spaces.Dict:
        """The observation space of ``observation()`` (what PPO's policy is built for)."""
        return gym.spaces.Dict(
            canvas=gym.spaces.Box(0, 255, self._canvas.shape, dtype=np.uint8),
            visited=gym.spaces.Box(0.0, 1.0, (self.num_poses,), dtype=np.float32),
            target=gym.spaces.Box(0.0, 1.0, (len(COLOURS),), dtype=np.float32),
        )

    def reset(self, target: int) -> None:
        """Forget everything; remember which colour to find."""
        if not 0 <= int(target) < len(COLOURS):
            raise ValueError(f"target must be a colour index 0..{len(COLOURS) - 1}, got {target}")
        self._canvas.fill(0)
        self._visited.fill(0.0)
        self._target.fill(0.0)
        self._target[int(target)] = 1.0

    def update(self, obs: dict[str, Any]) -> None:
        """Add the view of a task observation (the reset observation adds nothing)."""
        index = int(obs["pose_index"])
        if index == self.num_poses:  # "no view yet": the all-zero reset image
            return
        if not 0 <= index < self.num_poses:
            raise ValueError(f"pose_index {index} is outside 0..{self.num_poses}")
        px = self.cell_px
        r, c = divmod(index, self.config.grid_cols)
        small = downsample(np.asarray(obs["image"]), px)
        self._canvas[:, r * px : (r + 1) * px, c * px : (c + 1) * px] = small.transpose(2, 0, 1)
        self._visited[index] = 1.0

    def observation(self) -> dict[str, np.ndarray]:
        """A copy of the memory, as a ``space`` sample."""
        return dict(
            canvas=self._canvas.copy(), visited=self._visited.copy(), target=self._target.copy()
        )


class SearchMemory(gym.Wrapper):
    """Gives any env with the task's spaces (live or view bank) the ``MemoryCanvas`` observation.

    The memory is a function of the raw observations only, so the same scene and
    action history give the same observation on the live task and on a view bank.
    """

    def __init__(self, env: gym.Env, cell_px: int = 8) -> None:
        super().__init__(env)
        base: Any = env.unwrapped
        self.memory = MemoryCanvas(base.search_config, cell_px)
        self.observation_space = self.memory.space

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.memory.reset(int(obs["target"]))
        self.memory.update(obs)
        return self.memory.observation(), info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.memory.update(obs)
        return self.memory.observation(), float(reward), terminated, truncated, info


class ScaleReward(gym.RewardWrapper):
    """Multiplies the reward by a constant, for training only.

    Returns of -1 per step reach -50; SB3 clips the joint gradient norm, so an
    unscaled value loss in the hundreds crowds out the policy gradient. Scaling
    changes no optimum: the best policy still minimises steps.
    """

    def __init__(self, env: gym.Env, scale: float) -> None:
        super().__init__(env)
        self.scale = scale

    def reward(self, reward: SupportsFloat) -> float:
        return float(reward) * self.scale


class RandomSceneTarget(gym.Wrapper):
    """Each reset draws a scene from a list and a target colour, from a seeded generator.

    ``ViewBankSearchEnv.reset(seed=s)`` means "scene seed s", but SB3 seeds every
    vectorised env with ``seed + rank``; this wrapper turns that seed into the seed
    of its own generator instead, and passes the drawn scene and colour as options.
    Every bank scene holds all three cubes, so any colour is a valid episode.
    """

    def __init__(self, env: ViewBankSearchEnv, scene_indices: Sequence[int]) -> None:
        super().__init__(env)
        if len(scene_indices) == 0:
            raise ValueError("RandomSceneTarget needs at least one scene")
        self.scene_indices = np.asarray(scene_indices, dtype=np.int64)
        self._rng = np.random.default_rng(0)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        scene = int(self.scene_indices[self._rng.integers(len(self.scene_indices))])
        target = int(self._rng.integers(len(COLOURS)))
        # the seed also seeds the bank env's np_random (unused there once a scene is given)
        return self.env.reset(
            seed=seed, options={**(options or {}), "scene_index": scene, "target": target}
        )


# --------------------------------------------------------------------------- network


class GridMemoryExtractor(BaseFeaturesExtractor):
    """A small CNN that encodes each canvas cell, then mixes neighbouring cells.

    Two strided convolutions whose strides multiply to ``cell_px`` reduce each
    cell's view to one feature vector on the grid (the same weights for every
    cell, so a cube is recognised alike from any pose). The visited mask and the
    target colour join as extra grid channels, and two 3 x 3 convolutions let a
    cube seen near a view's edge point at the neighbouring cell (one view covers
    about 3 x 3 cells). The output is one ``channels``-vector per grid cell,
    flattened channel-major, for ``GridActorCriticPolicy``'s per-cell logits.
    About 23 k parameters (74 k with both heads) and 0.5 M multiply-adds per
    observation at 8 px cells, so PPO's update costs ~60 us per sample and epoch
    on one CPU thread; a 16 px canvas through the same design cost ~110 us for the
    cell encoder alone, and SB3's NatureCNN (~7 M multiply-adds) far more.
    """

    def __init__(
        self, observation_space: gym.spaces.Dict, cell_px: int = 8, channels: int = 32
    ) -> None:
        canvas_shape = tuple(observation_space["canvas"].shape or ())
        n_poses = int(np.prod(observation_space["visited"].shape or ()))
        n_colours = int(np.prod(observation_space["target"].shape or ()))
        super().__init__(observation_space, channels * n_poses)
        if len(canvas_shape) != 3 or canvas_shape[1] % cell_px or canvas_shape[2] % cell_px:
            raise ValueError(f"canvas shape {canvas_shape} is not a grid of {cell_px} px cells")
        self.rows, self.cols = canvas_shape[1] // cell_px, canvas_shape[2] // cell_px
        if self.rows * self.cols != n_poses:
            raise ValueError(f"canvas grid {self.rows}x{self.cols} does not match {n_poses} poses")
        self.channels = channels
        first = 4 if cell_px % 4 == 0 else 2  # MemoryCanvas guarantees cell_px >= 4
        second = cell_px // first
        self.cells = nn.Sequential(
            nn.Conv2d(3, channels // 2, kernel_size=first, stride=first),
            nn.ReLU(),
            nn.Conv2d(channels // 2, channels, kernel_size=second, stride=second),
            nn.ReLU(),
        )
        self.grid = nn.Sequential(
            nn.Conv2d(channels + 1 + n_colours, channels, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv2d(channels, channels, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Flatten(),
        )

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        cells = self.cells(observations["canvas"])  # SB3 already scaled uint8 to [0, 1]
        batch = cells.shape[0]
        visited = observations["visited"].reshape(batch, 1, self.rows, self.cols)
        target = observations["target"][:, :, None, None].expand(-1, -1, self.rows, self.cols)
        return self.grid(torch.cat([cells, visited, target], dim=1))


class CellLogits(nn.Module):
    """One logit per grid cell from that cell's feature vector (a 1 x 1 convolution)."""

    def __init__(self, channels: int, rows: int, cols: int) -> None:
        super().__init__()
        self.channels, self.rows, self.cols = channels, rows, cols
        self.score = nn.Conv2d(channels, 1, kernel_size=1)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        grid = latent.reshape(-1, self.channels, self.rows, self.cols)
        return self.score(grid).flatten(1)


class GridActorCriticPolicy(MultiInputActorCriticPolicy):
    """SB3's actor-critic with the action head replaced by per-cell logits.

    Pose ``i``'s logit depends on the features of cell ``i`` (which already see
    their 5 x 5-cell neighbourhood), not on a dense layer over the whole grid, so
    "the cube is in the top of this view, look one cell up" is learnt once for
    every cell. Measured (4 cm cubes, same settings otherwise): with this head
    the dev mean reached ~4 steps by 300 k env steps; with SB3's dense MLP head
    the policy was still near uniform (entropy 3.11 of ln 25 = 3.22, dev mean
    ~39 steps) at 400 k. The value head is SB3's MLP.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", GridMemoryExtractor)
        kwargs.setdefault("net_arch", dict(pi=[], vf=[64]))
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        extractor = self.features_extractor
        if not isinstance(extractor, GridMemoryExtractor) or self.mlp_extractor.policy_net:
            raise ValueError(
                "GridActorCriticPolicy needs GridMemoryExtractor features and net_arch pi=[]"
            )
        self.action_net = CellLogits(extractor.channels, extractor.rows, extractor.cols)
        if self.ortho_init:  # SB3's small output gain: a near-uniform policy at start
            self.action_net.apply(partial(self.init_weights, gain=0.01))
        # rebuilt because the optimizer was created over the replaced head
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )


# --------------------------------------------------------------------------- policy


class PPOCheckpointError(ValueError):
    """A PPO checkpoint that is missing, damaged, or made for another configuration."""


class PPOPolicy:
    """A trained SB3 PPO model as an ``envs.policy.Policy`` (deterministic actions).

    It keeps its own ``MemoryCanvas``, built from the raw observations given to
    ``act``, so it runs on the unwrapped live task or view bank exactly as the
    hand-written baselines do.
    """

    name = "ppo"

    def __init__(self, model: PPO, config: SearchConfig, cell_px: int = 8) -> None:
        self.model = model
        self.config = config
        self.memory = MemoryCanvas(config, cell_px)
        if model.observation_space != self.memory.space:
            raise PPOCheckpointError(
                f"the model was built for observations {model.observation_space}, but "
                f"this task configuration gives {self.memory.space}"
            )
        self._target = 0

    def reset(self, target: int, preferred: np.ndarray, seed: int = 0) -> None:
        """Start an episode; ``preferred`` is implied by ``target``, ``seed`` unused (greedy)."""
        self._target = int(target)
        self.memory.reset(self._target)

    def act(self, obs: dict[str, np.ndarray]) -> int:
        if int(obs["target"]) != self._target:
            raise ValueError(
                f"observation asks for colour {int(obs['target'])} but reset() was given "
                f"{self._target}: call reset() at the start of every episode"
            )
        self.memory.update(obs)
        action, _ = self.model.predict(self.memory.observation(), deterministic=True)
        # Discrete(N) makes an off-grid action impossible; still, never hand the env
        # anything but a valid int (validate_action raises a clear error otherwise).
        return validate_action(np.asarray(action), self.config.num_poses)


def load_ppo(
    path: str | Path = DEFAULT_CHECKPOINT, expect: SearchConfig | None = None
) -> PPOPolicy:
    """Load ``<name>.zip`` and the ``<name>.json`` beside it into a ``PPOPolicy``.

    With ``expect``, refuse a checkpoint trained for another task configuration
    (the memory's shape alone cannot tell, e.g., 4 cm from 5 cm cubes). SB3's
    loader unpickles the saved policy class and its keyword arguments
    (cloudpickle), so load only checkpoints you trust.
    """
    path = Path(path)
    meta_path = path.with_suffix(".json")
    if not path.is_file():
        raise FileNotFoundError(
            f"no PPO checkpoint at {path}; train one with `python -m baselines.ppo train`"
        )
    if not meta_path.is_file():
        raise FileNotFoundError(f"PPO checkpoint {path} has no {meta_path.name} beside it")
    try:
        meta = json.loads(meta_path.read_text())
        config = SearchConfig.from_dict(meta["search_config"])
        cell_px = int(meta["cell_px"])
        fmt = meta["format"]
    except Exception as exc:  # bad JSON, missing keys, bad config: one message for the user
        raise PPOCheckpointError(f"{meta_path} is damaged or not a PPO checkpoint: {exc}") from exc
    if fmt != CHECKPOINT_FORMAT:
        raise PPOCheckpointError(
            f"{meta_path} has checkpoint format {fmt}; this code reads {CHECKPOINT_FORMAT}"
        )
    if meta.get("fingerprint") != config.fingerprint():
        raise PPOCheckpointError(
            f"{meta_path}: configuration fingerprint {meta.get('fingerprint')} does not match "
            f"its configuration ({config.fingerprint()}); the task version changed: retrain"
        )
    if expect is not None and config != expect:
        raise PPOCheckpointError(
            f"PPO checkpoint {path} was trained for another task configuration: "
            + "; ".join(expect.differences(config))
            + ": retrain with `python -m baselines.ppo train`"
        )
    try:
        model = PPO.load(path, device="cpu", print_system_info=False)
    except Exception as exc:  # zip, pickle or tensor damage all mean the same to a user
        raise PPOCheckpointError(f"PPO checkpoint {path} is damaged or unreadable: {exc}") from exc
    return PPOPolicy(model, config, cell_px)


# --------------------------------------------------------------------------- evaluation


class EvalSummary(NamedTuple):
    """Steps-to-goal of one policy over a list of scenes (their fixed targets)."""

    mean_steps: float
    median_steps: float
    success_rate: float
    mean_decision_ms: float
    steps: list[int]

    def as_dict(self) -> dict[str, Any]:
        return self._asdict()


def policy_seed_for(scene_seed: int) -> int:
    """A policy RNG seed for a scene, independent of the scene's own RNG stream.

    ``envs.scene.sample_scene`` draws the cube cells from ``default_rng(scene_seed)``;
    a random searcher seeded with the scene seed itself would replay that stream
    and find the cubes far too soon (7.2 instead of ~12 mean steps on dev).
    """
    return int(np.random.SeedSequence([int(scene_seed), 0x5EED]).generate_state(1)[0])


def evaluate(policy: Any, bank: ViewBank, seeds: Sequence[int]) -> EvalSummary:
    """Run ``policy`` once on each scene of ``bank`` with the scene's fixed target.

    Truncated episodes count as ``max_steps`` (they did not find the cube).
    """
    env = ViewBankSearchEnv(bank)
    results: list[EpisodeResult] = [
        run_episode(env, policy, int(s), target=None, policy_seed=policy_seed_for(int(s)))
        for s in seeds
    ]
    steps = [r.steps for r in results]
    return EvalSummary(
        mean_steps=float(np.mean(steps)),
        median_steps=float(np.median(steps)),
        success_rate=float(np.mean([r.success for r in results])),
        mean_decision_ms=float(np.mean([r.decision_s for r in results]) * 1000),
        steps=steps,
    )


def check_eval_seeds(seeds: Sequence[int]) -> None:
    """Refuse evaluation scenes from the train split or the held-out validation split."""
    for split in TRAINING_SPLITS:
        refuse_split(list(seeds), split, "PPO evaluation")
    refuse_split(list(seeds), "validation", "PPO evaluation (validation is for the final table)")


# --------------------------------------------------------------------------- training


@dataclass
class TrainConfig:
    """Train PPO on the train view bank, evaluating on dev scenes along the way."""

    seed: int = 0
    """Seed of PPO (torch, action sampling) and of each env's scene/target draws (seed + rank)."""
    total_timesteps: int = 1_000_000
    """Environment steps to train for, over all vectorised envs."""
    n_envs: int = 32
    """Vectorised view-bank envs (DummyVecEnv, one process)."""
    n_steps: int = 64
    """Steps per env per rollout; a rollout holds n_envs * n_steps transitions."""
    batch_size: int = 512
    """Minibatch size of each PPO gradient step."""
    n_epochs: int = 4
    """Passes over each rollout."""
    learning_rate: float = 3e-4
    """Adam learning rate (constant)."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO clipping of the probability ratio."""
    ent_coef: float = 0.01
    """Entropy bonus coefficient (keeps exploring cells early in training)."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    reward_scale: float = 0.1
    """Training reward = task reward (-1 per step) times this (keeps the value loss near 1)."""
    max_grad_norm: float = 0.5
    """Gradient norm clipping."""
    cell_px: int = 8
    """Side of each view in the memory canvas, pixels (must divide the 64 px image; >= 4)."""
    channels: int = 32
    """Feature channels per grid cell in the CNN."""
    value_hidden: int = 64
    """Hidden units of the value head's MLP."""
    eval_freq: int = 50_000
    """Environment steps between dev evaluations (also evaluated at start and end)."""
    eval_scenes: str = "dev"
    """Scenes of the dev bank to evaluate on: 'dev', a range 'a-b' or a list 'a,b,c'."""
    train_scenes: str = "train"
    """Scenes of the train bank to train on: 'train', a range 'a-b' or a list 'a,b,c'."""
    train_bank: Path = Path("data/banks/train.npz")
    """View bank of the training scenes."""
    dev_bank: Path = Path("data/banks/dev.npz")
    """View bank of the evaluation scenes."""
    output_dir: Path = Path("runs")
    """Parent folder of the run folder <task>__ppo__<seed>__<unix time>."""
    torch_threads: int = 1
    """torch.set_num_threads for training (the small CNN gains little from more)."""
    progress_bar: bool = True
    """Show a tqdm progress bar."""


@dataclass
class EvalConfig:
    """Evaluate a saved PPO checkpoint on dev scenes, next to RandomSearch."""

    checkpoint: Path = DEFAULT_CHECKPOINT
    """The model .zip (with its .json beside it)."""
    bank: Path = Path("data/banks/dev.npz")
    """View bank holding the scenes."""
    scenes: str = "dev"
    """Scenes to evaluate: 'dev', a range 'a-b' or a list 'a,b,c' (never train or validation)."""


class TrainResult(NamedTuple):
    run_dir: Path
    model_path: Path
    model: PPO
    summary: dict[str, Any]


class _Progress(BaseCallback):
    """tqdm progress bar (SB3's own needs ``rich``, which this project does not ship)."""

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = total
        self.bar: tqdm | None = None

    def _on_training_start(self) -> None:
        # a bar redrawn twice a second floods a nohup log; every 10 s is enough there
        interval = 0.5 if sys.stderr.isatty() else 10.0
        self.bar = tqdm(total=self.total, unit="step", desc="ppo", mininterval=interval)

    def _on_step(self) -> bool:
        assert self.bar is not None
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


class _Clock(BaseCallback):
    """Wall time of training, with time spent in dev evaluation kept apart."""

    def __init__(self) -> None:
        super().__init__()
        self.start_s = time.perf_counter()
        self.eval_s = 0.0

    def _on_training_start(self) -> None:
        self.start_s = time.perf_counter()

    def _on_step(self) -> bool:
        return True

    def wall_s(self) -> float:
        return time.perf_counter() - self.start_s

    def train_s(self) -> float:
        """Wall time minus evaluation: what env steps per second are measured over."""
        return self.wall_s() - self.eval_s


class _DevEval(BaseCallback):
    """Evaluates the current model on the dev scenes every ``eval_freq`` env steps."""

    def __init__(
        self,
        bank: ViewBank,
        seeds: list[int],
        cell_px: int,
        eval_freq: int,
        csv_path: Path,
        clock: _Clock,
    ) -> None:
        super().__init__()
        self.bank, self.seeds, self.cell_px = bank, seeds, cell_px
        self.eval_freq = eval_freq
        self.csv_path = csv_path
        self.clock = clock
        self.last_eval_step = -1
        self.last: EvalSummary | None = None
        self.history: list[dict[str, Any]] = []

    def run_eval(self) -> EvalSummary:
        t0 = time.perf_counter()
        assert isinstance(self.model, PPO)
        policy = PPOPolicy(self.model, self.bank.config, self.cell_px)
        summary = evaluate(policy, self.bank, self.seeds)
        self.clock.eval_s += time.perf_counter() - t0
        self.last_eval_step = self.num_timesteps
        self.last = summary
        row = dict(
            timesteps=self.num_timesteps,
            wall_s=round(self.clock.wall_s(), 2),
            mean_steps=summary.mean_steps,
            median_steps=summary.median_steps,
            success_rate=summary.success_rate,
            mean_decision_ms=round(summary.mean_decision_ms, 4),
        )
        self.history.append(row)
        _write_csv(self.csv_path, self.history)
        self.logger.record("eval/dev_mean_steps", summary.mean_steps)
        self.logger.record("eval/dev_success_rate", summary.success_rate)
        return summary

    def _on_training_start(self) -> None:
        self.run_eval()

    def _on_step(self) -> bool:
        if self.num_timesteps - self.last_eval_step >= self.eval_freq:
            self.run_eval()
        return True


class _TrainLog(BaseCallback):
    """One CSV row per rollout: throughput, training episode lengths, latest PPO losses.

    SB3 logs an update's losses after the rollout that follows it is collected,
    so each row's ``train_*`` values belong to the update before that rollout.
    """

    LOSSES = (
        "entropy_loss",
        "policy_gradient_loss",
        "value_loss",
        "approx_kl",
        "clip_fraction",
        "explained_variance",
    )

    def __init__(self, csv_path: Path, clock: _Clock) -> None:
        super().__init__()
        self.csv_path = csv_path
        self.clock = clock
        self.rows: list[dict[str, Any]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        episodes = list(self.model.ep_info_buffer or [])
        values = self.logger.name_to_value
        train_s = self.clock.train_s()
        row: dict[str, Any] = dict(
            timesteps=self.num_timesteps,
            wall_s=round(self.clock.wall_s(), 2),
            env_steps_per_s=round(self.num_timesteps / max(train_s, 1e-9), 1),
            ep_len_mean=float(np.mean([e["l"] for e in episodes])) if episodes else float("nan"),
            ep_rew_mean=float(np.mean([e["r"] for e in episodes])) if episodes else float("nan"),
        )
        for name in self.LOSSES:
            row[f"train_{name}"] = values.get(f"train/{name}", float("nan"))
        self.rows.append(row)
        _write_csv(self.csv_path, self.rows)


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    buffer: list[str] = []

    class _Sink:
        def write(self, text: str) -> None:
            buffer.append(text)

    writer = csv.DictWriter(_Sink(), fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, "".join(buffer))


def plot_learning_curve(
    eval_rows: list[dict[str, Any]],
    train_rows: list[dict[str, Any]],
    references: dict[str, float],
    out: Path,
    title: str,
) -> Path:
    """Dev mean steps-to-goal and training episode length against env steps, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    ax = axes[0]
    ax.plot(
        [r["timesteps"] for r in eval_rows],
        [r["mean_steps"] for r in eval_rows],
        "o-",
        label="PPO (deterministic)",
    )
    for (name, value), style in zip(references.items(), ("--", ":", "-."), strict=False):
        ax.axhline(value, color="grey", linestyle=style, label=f"{name} ({value:.2f})")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("dev mean steps to goal")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    ax.set_title("dev scenes (fixed targets)")
    ax = axes[1]
    ax.plot([r["timesteps"] for r in train_rows], [r["ep_len_mean"] for r in train_rows])
    ax.set_xlabel("environment steps")
    ax.set_ylabel("training episode length (last 100)")
    ax.set_ylim(bottom=0)
    ax.set_title("train scenes (random targets, sampled actions)")
    fig.suptitle(title, fontsize=9)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _explicit_command(config: TrainConfig) -> str:
    """The training command with every option spelled out (reproduces the run exactly)."""
    args = ["python", "-m", "baselines.ppo", "train"]
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        flag = "--" + field.name.replace("_", "-")
        if isinstance(value, bool):
            args.append(flag if value else "--no-" + field.name.replace("_", "-"))
        else:
            args += [flag, str(value)]
    return shlex.join(args)


def policy_kwargs(config: TrainConfig) -> dict[str, Any]:
    """Network settings of ``GridActorCriticPolicy`` for a training config."""
    return dict(
        features_extractor_class=GridMemoryExtractor,
        features_extractor_kwargs=dict(cell_px=config.cell_px, channels=config.channels),
        net_arch=dict(pi=[], vf=[config.value_hidden]),
    )


def build_ppo(config: TrainConfig, venv: Any, seed: int, tensorboard_log: str | None = None) -> PPO:
    """The SB3 PPO model of ``config`` on ``venv`` (shared by training and the benchmark)."""
    return PPO(
        GridActorCriticPolicy,
        venv,
        learning_rate=config.learning_rate,
        n_steps=config.n_steps,
        batch_size=config.batch_size,
        n_epochs=config.n_epochs,
        gamma=config.gamma,
        gae_lambda=config.gae_lambda,
        clip_range=config.clip_range,
        ent_coef=config.ent_coef,
        vf_coef=config.vf_coef,
        max_grad_norm=config.max_grad_norm,
        policy_kwargs=policy_kwargs(config),
        tensorboard_log=tensorboard_log,
        seed=seed,
        device="cpu",
        verbose=0,
    )


def train(config: TrainConfig, argv: Sequence[str] | None = None) -> TrainResult:
    """Train PPO per ``config``; write and return the run folder and the model."""
    torch.set_num_threads(config.torch_threads)
    eval_seeds = parse_seeds(config.eval_scenes)
    check_eval_seeds(eval_seeds)
    train_seeds = parse_seeds(config.train_scenes)
    refuse_split(train_seeds, "validation", "PPO training")
    overlap = sorted(set(train_seeds) & set(eval_seeds))
    if overlap:
        raise ValueError(
            f"{len(overlap)} scene(s) are both training and evaluation scenes (first: {overlap[:5]})"
        )
    train_bank = ViewBank.load(config.train_bank)
    dev_bank = ViewBank.load(config.dev_bank, expect=train_bank.config)
    train_indices = [train_bank.index_of(s) for s in train_seeds]
    for s in eval_seeds:
        dev_bank.index_of(s)  # fail now, not at the first evaluation
    search_config = train_bank.config

    stamp = int(time.time())
    run_dir = Path(config.output_dir) / f"{ENV_ID}__ppo__{config.seed}__{stamp}"
    run_dir.mkdir(parents=True, exist_ok=False)
    invoked = (
        shlex.join(["python", "-m", "baselines.ppo", *argv])
        if argv is not None
        else "(called from Python: baselines.ppo.train)"
    )
    atomic_write_text(
        run_dir / "command.txt",
        f"{invoked}\n# the same run with every option explicit:\n{_explicit_command(config)}\n",
    )
    config_dict = json.loads(json.dumps(dataclasses.asdict(config), default=str))
    atomic_write_json(
        run_dir / "config.json",
        dict(train=config_dict, search_config=search_config.to_dict(), task=ENV_ID),
    )

    def make_env(rank: int) -> Any:
        def thunk() -> gym.Env:
            env: gym.Env = ViewBankSearchEnv(train_bank)
            env = RandomSceneTarget(env, train_indices)  # type: ignore[arg-type]
            env = SearchMemory(env, config.cell_px)
            env = Monitor(env)  # inside the scaling: episode returns logged in task units
            return ScaleReward(env, config.reward_scale)

        return thunk

    venv = DummyVecEnv([make_env(rank) for rank in range(config.n_envs)])
    model = build_ppo(config, venv, seed=config.seed, tensorboard_log=str(run_dir / "tb"))

    clock = _Clock()
    dev_eval = _DevEval(
        dev_bank, eval_seeds, config.cell_px, config.eval_freq, run_dir / "eval.csv", clock
    )
    train_log = _TrainLog(run_dir / "train_log.csv", clock)
    callbacks: list[BaseCallback] = [clock, dev_eval, train_log]
    if config.progress_bar:
        callbacks.append(_Progress(config.total_timesteps))
    model.learn(config.total_timesteps, callback=CallbackList(callbacks), tb_log_name="ppo")
    train_s, wall_s = clock.train_s(), clock.wall_s()
    if dev_eval.last is None or dev_eval.last_eval_step != model.num_timesteps:
        dev_eval.run_eval()
    assert dev_eval.last is not None
    final = dev_eval.last
    venv.close()

    from baselines.search import ColourHeuristic, GridSearch, RandomSearch

    random_ref = evaluate(RandomSearch(search_config), dev_bank, eval_seeds)
    grid_ref = evaluate(GridSearch(search_config), dev_bank, eval_seeds)
    heuristic_ref = evaluate(ColourHeuristic(search_config), dev_bank, eval_seeds)
    summary: dict[str, Any] = dict(
        format=CHECKPOINT_FORMAT,
        task=ENV_ID,
        algorithm="ppo (stable-baselines3)",
        search_config=search_config.to_dict(),
        fingerprint=search_config.fingerprint(),
        cell_px=config.cell_px,
        train_config=config_dict,
        command=invoked,
        timesteps=int(model.num_timesteps),
        training_wall_s=round(wall_s, 1),
        eval_wall_s=round(clock.eval_s, 1),
        env_steps_per_s=round(model.num_timesteps / train_s, 1),
        torch_threads=config.torch_threads,
        train_bank_checksum=train_bank.checksum(),
        dev_eval=dict(
            scenes=eval_seeds,
            ppo=final.as_dict(),
            random=random_ref.as_dict(),
            grid=grid_ref.as_dict(),
            heuristic=heuristic_ref.as_dict(),
        ),
    )
    model_path = run_dir / "model.zip"
    model.save(model_path)
    atomic_write_json(model_path.with_suffix(".json"), summary)
    plot_learning_curve(
        dev_eval.history,
        train_log.rows,
        {
            "random": random_ref.mean_steps,
            "grid": grid_ref.mean_steps,
            "colour heuristic": heuristic_ref.mean_steps,
        },
        run_dir / "learning_curve.png",
        title=f"PPO on {ENV_ID}, seed {config.seed}: dev mean steps "
        f"{final.mean_steps:.2f} (random {random_ref.mean_steps:.2f})",
    )
    return TrainResult(run_dir, model_path, model, summary)


def evaluate_checkpoint(config: EvalConfig) -> dict[str, Any]:
    """Mean steps-to-goal of a checkpoint and of RandomSearch on the same scenes."""
    from baselines.search import RandomSearch

    seeds = parse_seeds(config.scenes)
    check_eval_seeds(seeds)
    bank = ViewBank.load(config.bank)
    policy = load_ppo(config.checkpoint, expect=bank.config)
    return dict(
        ppo=evaluate(policy, bank, seeds).as_dict(),
        random=evaluate(RandomSearch(policy.config), bank, seeds).as_dict(),
    )


def main(argv: Sequence[str] | None = None) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    command = tyro.cli(
        Annotated[TrainConfig, tyro.conf.subcommand("train")]  # type: ignore[arg-type]
        | Annotated[EvalConfig, tyro.conf.subcommand("eval")],
        args=args,
    )
    if isinstance(command, TrainConfig):
        result = train(command, argv=args)
        s = result.summary
        print(
            f"run folder {result.run_dir}\n"
            f"{s['timesteps']} steps in {s['training_wall_s']} s "
            f"({s['env_steps_per_s']} env steps/s excluding {s['eval_wall_s']} s of evaluation)\n"
            f"dev mean steps to goal: ppo {s['dev_eval']['ppo']['mean_steps']:.2f} "
            f"(success {s['dev_eval']['ppo']['success_rate']:.2f}), "
            f"random {s['dev_eval']['random']['mean_steps']:.2f}, "
            f"grid {s['dev_eval']['grid']['mean_steps']:.2f}, "
            f"colour heuristic {s['dev_eval']['heuristic']['mean_steps']:.2f}"
        )
    else:
        torch.set_num_threads(1)
        out = evaluate_checkpoint(command)
        for name, res in out.items():
            print(
                f"{name}: mean steps {res['mean_steps']:.2f}, median {res['median_steps']:.1f}, "
                f"success {res['success_rate']:.2f} over {len(res['steps'])} scenes"
            )


if __name__ == "__main__":
    main()
