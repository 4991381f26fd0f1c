"""The view bank: every (scene, pose) view rendered once, and an env that replays it.

The scene is static, so the image at a pose depends only on (scene, pose). One
compressed ``.npz`` holds, for a list of scene seeds, all grid views, the poses,
cube positions, goal indices, targets, the preferred images and a JSON manifest
(task version, configuration, seeds, checksum). This is the paper's dataset (25
(image, viewpoint) pairs per scene); it feeds model training and PPO training at
memory speed.

Command line::

    python -m envs.view_bank --split train --out data/banks/train.npz
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from envs.config import COLOURS, TASK_VERSION, SearchConfig, colour_index
from envs.errors import MissingFileError, UserError
from envs.io import atomic_write, sha256_bytes
from envs.levels import bank_path, resolve_config
from envs.runs import check_format, exclusive_folder, parse_args, run_cli
from envs.scene import camera_poses, goal_indices, validate_action, validate_scene_seeds
from envs.splits import parse_seeds, target_for
from envs.views import observation_space
from envs.wrappers import episode_over

BANK_FORMAT = 2
"""2: the checksum covers every array that decides an outcome (1 covered the images only)."""
CHECKSUMMED_ARRAYS = (
    "seeds",
    "images",
    "poses",
    "cube_xyz",
    "distractor_xyz",
    "goal_index",
    "targets",
    "preferred",
)


class ViewBankError(UserError):
    """A view bank that is damaged or was made for another configuration."""


class SceneNotInBankError(UserError, KeyError):
    """A scene seed the bank does not hold (a ``KeyError`` too: a lookup that missed)."""


@dataclass
class ViewBank:
    """All grid views of a list of scenes, in memory."""

    config: SearchConfig
    seeds: np.ndarray
    """(S,) scene seeds."""
    images: np.ndarray
    """(S, N, H, W, 3) uint8 view of scene s from pose n."""
    poses: np.ndarray
    """(N, 7) camera pose of each grid index."""
    cube_xyz: np.ndarray
    """(S, 3, 3) cube centres, metres."""
    goal_index: np.ndarray
    """(S, 3) goal pose per colour."""
    targets: np.ndarray
    """(S,) the scene's fixed target colour (``envs.splits.target_for``)."""
    preferred: np.ndarray
    """(3, H, W, 3) uint8 preferred observation per colour."""
    distractor_xyz: np.ndarray
    """(S, K, 3) distractor centres, metres (K = 0 on the paper task)."""

    def index_of(self, seed: int) -> int:
        hits = np.flatnonzero(self.seeds == seed)
        if len(hits) == 0:
            lo, hi = int(self.seeds.min()), int(self.seeds.max())
            raise SceneNotInBankError(
                f"scene seed {seed} is not in this view bank ({len(self.seeds)} scenes, {lo}..{hi})"
            )
        return int(hits[0])

    def checksum(self) -> str:
        """SHA-256 over every array (dtype, shape and bytes): images, goals, targets, poses."""
        chunks: list[bytes] = []
        for name in CHECKSUMMED_ARRAYS:
            array = np.ascontiguousarray(getattr(self, name))
            chunks += [f"{name}:{array.dtype.str}:{array.shape}".encode(), array.tobytes()]
        return sha256_bytes(*chunks)

    def manifest(self) -> dict[str, Any]:
        return dict(
            format=BANK_FORMAT,
            task_version=TASK_VERSION,
            config=self.config.to_dict(),
            fingerprint=self.config.fingerprint(),
            resolution=[self.config.image_size, self.config.image_size],
            grid=[self.config.grid_rows, self.config.grid_cols],
            camera=dict(fov_rad=self.config.fov_rad, height_m=self.config.height_m),
            seeds=self.seeds.tolist(),
            checksum=self.checksum(),
        )

    def save(self, path: str | Path) -> Path:
        manifest = json.dumps(self.manifest())

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:
                np.savez_compressed(
                    fh,
                    manifest=np.frombuffer(manifest.encode(), dtype=np.uint8),
                    seeds=self.seeds,
                    images=self.images,
                    poses=self.poses,
                    cube_xyz=self.cube_xyz,
                    goal_index=self.goal_index,
                    targets=self.targets,
                    preferred=self.preferred,
                    distractor_xyz=self.distractor_xyz,
                )

        return atomic_write(path, write)

    @staticmethod
    def read_config(path: str | Path) -> SearchConfig:
        """The task configuration a bank was rendered with (reads its manifest only)."""
        try:
            with np.load(path, allow_pickle=False) as data:
                manifest = json.loads(data["manifest"].tobytes().decode())
            return SearchConfig.from_dict(manifest["config"])
        except Exception as exc:
            raise ViewBankError(f"view bank {path} is damaged or not a view bank: {exc}") from exc

    @staticmethod
    def read_seeds(path: str | Path) -> list[int]:
        """The scene seeds a bank holds (reads that array only; ``load`` verifies them)."""
        try:
            with np.load(path, allow_pickle=False) as data:
                return [int(s) for s in data["seeds"]]
        except Exception as exc:
            raise ViewBankError(f"view bank {path} is damaged or not a view bank: {exc}") from exc

    @classmethod
    def load(cls, path: str | Path, expect: SearchConfig | None = None) -> ViewBank:
        """Load and verify a bank; refuse it if damaged or made for another config."""
        path = Path(path)
        if not path.exists():
            raise MissingFileError(
                f"no view bank at {path}; render one with `python -m envs.view_bank`"
            )
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            manifest = json.loads(arrays.pop("manifest").tobytes().decode())
        except Exception as exc:  # zip, npy or JSON damage all mean the same to a user
            raise ViewBankError(f"view bank {path} is damaged or not a view bank: {exc}") from exc
        what = f"view bank {path}"
        check_format(manifest.get("format"), BANK_FORMAT, what, "re-render it", ViewBankError)
        task_version = manifest.get("task_version")
        check_format(task_version, TASK_VERSION, f"{what} (task)", "re-render it", ViewBankError)
        config = SearchConfig.from_dict(manifest["config"])
        if expect is not None:
            expect.require_same(config, what, "render one for it", ViewBankError)
        missing = sorted(set(CHECKSUMMED_ARRAYS) - set(arrays))
        if missing or set(arrays) - set(CHECKSUMMED_ARRAYS):
            raise ViewBankError(f"view bank {path} is damaged: it has arrays {sorted(arrays)}")
        bank = cls(config=config, **arrays)
        if bank.checksum() != manifest["checksum"]:
            raise ViewBankError(f"view bank {path} is damaged: checksum mismatch")
        problem = bank.inconsistency()
        if problem:
            raise ViewBankError(f"view bank {path} does not fit its configuration: {problem}")
        return bank

    def inconsistency(self) -> str | None:
        """What in the arrays disagrees with ``config`` (None: nothing).

        The checksum only shows that the arrays are those the manifest names; whoever
        recomputes it could store float or NaN images, another resolution, fewer poses
        or moved goals. Each array is checked against what rendering the config gives:
        dtype, shape, value range, the config's camera poses, goals that are the low
        pose nearest each cube, the scenes' fixed targets, and seeds each once.
        """
        c = self.config
        n, size, s = c.num_poses, c.image_size, len(self.seeds)
        expected: dict[str, tuple[tuple[int, ...], str]] = dict(
            seeds=((s,), "i"),
            images=((s, n, size, size, 3), "u1"),
            poses=((n, 7), "f"),
            cube_xyz=((s, len(COLOURS), 3), "f"),
            distractor_xyz=((s, len(c.distractors), 3), "f"),
            goal_index=((s, len(COLOURS)), "i"),
            targets=((s,), "i"),
            preferred=((len(COLOURS), size, size, 3), "u1"),
        )
        for name, (shape, kind) in expected.items():
            array = getattr(self, name)
            dtype_ok = array.dtype.kind == kind if len(kind) == 1 else array.dtype.str[1:] == kind
            if not dtype_ok or array.shape != shape:
                return f"{name} is {array.dtype} {array.shape}, expected {kind} {shape}"
            if kind == "f" and not np.isfinite(array).all():
                return f"{name} holds non-finite values"
        if s == 0:
            return "it holds no scene"
        if len(np.unique(self.seeds)) != s or (self.seeds < 0).any():
            return "its scene seeds are not distinct non-negative integers"
        if not np.allclose(self.poses, camera_poses(c), atol=1e-5):
            return "its camera poses are not the configuration's"
        goals = np.stack([goal_indices(xyz[:, :2], c) for xyz in self.cube_xyz])
        if not np.array_equal(self.goal_index, goals):
            return "its goal poses are not the low poses nearest the cubes"
        if not np.array_equal(self.targets, [target_for(int(seed)) for seed in self.seeds]):
            return "its targets are not the scenes' fixed target colours"
        return None


def render_bank(
    seeds: list[int],
    config: SearchConfig,
    out: str | Path,
    chunk_size: int = 10,
    progress: bool = True,
) -> ViewBank:
    """Render all grid views of ``seeds`` into ``out``; resumes from finished chunks.

    Chunks are written atomically into ``<out>.parts/`` as they finish, so a killed
    run continues where it stopped; the final file is assembled atomically and
    the chunks removed. A second process rendering the same ``out`` is refused.
    """
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        # refused before the chunk folder exists, so a refusal leaves nothing behind
        raise UserError(
            f"--chunk-size must be a positive integer (scenes per resumable chunk), "
            f"got {chunk_size!r}"
        )
    out = Path(out)
    parts = out.with_name(out.name + ".parts")
    with exclusive_folder(parts, "view bank chunk folder"):
        return _render_chunks(seeds, config, out, parts, chunk_size, progress)


def _render_chunks(
    seeds: list[int], config: SearchConfig, out: Path, parts: Path, chunk_size: int, progress: bool
) -> ViewBank:
    from envs import make_env

    chunks = [seeds[i : i + chunk_size] for i in range(0, len(seeds), chunk_size)]
    env = None
    bar = tqdm(total=len(seeds), desc=f"rendering {out.name}", unit="scene", disable=not progress)
    loaded: list[ViewBank] = []
    for k, chunk in enumerate(chunks):
        part = parts / f"chunk_{k:05d}.npz"
        if part.exists():
            try:
                bank = ViewBank.load(part, expect=config)
                if bank.seeds.tolist() == chunk:
                    loaded.append(bank)
                    bar.update(len(chunk))
                    continue
            except ViewBankError:
                pass  # a stale or torn chunk is simply rendered again
        if env is None:
            env = make_env(search_config=config)
        loaded.append(_render_chunk(env, chunk, config, bar))
        loaded[-1].save(part)
    bar.close()
    if env is not None:
        env.close()
    bank = ViewBank(
        config=config,
        seeds=np.concatenate([b.seeds for b in loaded]),
        images=np.concatenate([b.images for b in loaded]),
        poses=loaded[0].poses,
        cube_xyz=np.concatenate([b.cube_xyz for b in loaded]),
        goal_index=np.concatenate([b.goal_index for b in loaded]),
        targets=np.concatenate([b.targets for b in loaded]),
        preferred=loaded[0].preferred,
        distractor_xyz=np.concatenate([b.distractor_xyz for b in loaded]),
    )
    bank.save(out)
    shutil.rmtree(parts, ignore_errors=True)
    return bank


def _render_chunk(env: gym.Env, seeds: list[int], config: SearchConfig, bar: tqdm) -> ViewBank:
    n, size = config.num_poses, config.image_size
    images = np.zeros((len(seeds), n, size, size, 3), dtype=np.uint8)
    cube_xyz = np.zeros((len(seeds), len(COLOURS), 3))
    distractor_xyz = np.zeros((len(seeds), len(config.distractors), 3))
    goal = np.zeros((len(seeds), len(COLOURS)), dtype=np.int64)
    base: Any = env.unwrapped
    for s, seed in enumerate(seeds):
        env.reset(seed=int(seed))
        spec = base.scene_specs[0]
        cube_xyz[s], goal[s] = spec.cube_xyz, spec.goal_index
        distractor_xyz[s] = spec.distractor_xyz
        for a in range(n):
            # the raw task: the NumPy form refuses steps after the goal, and every pose is
            # rendered here, the goal's and those after it included
            obs, *_ = base.step(np.array([a]))
            images[s, a] = obs["image"][0].cpu().numpy()
        bar.update(1)
    return ViewBank(
        config=config,
        seeds=np.asarray(seeds, dtype=np.int64),
        images=images,
        poses=camera_poses(config),
        cube_xyz=cube_xyz,
        goal_index=goal,
        targets=np.asarray([target_for(s) for s in seeds], dtype=np.int64),
        preferred=base.preferred_images().numpy(),
        distractor_xyz=distractor_xyz,
    )


class ViewBankSearchEnv(gym.Env):
    """The task replayed from a view bank: same spaces and semantics as the live task.

    Seeding follows gymnasium: ``reset(seed=s)`` seeds the env's RNG; if ``s`` is a
    scene seed of the bank that scene is shown (as on the live task), otherwise a
    bank scene is drawn from the freshly seeded RNG, as on every unseeded ``reset()``.
    ``options={"scene_seed": k}`` shows bank scene ``k`` whatever the seed, and
    ``options={"target": ...}`` overrides the scene's fixed target colour.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, bank: ViewBank) -> None:
        self.bank = bank
        self.config = bank.config
        self.search_config = bank.config
        self.num_poses = self.config.num_poses
        self.observation_space = observation_space(self.config)
        self.action_space = gym.spaces.Discrete(self.num_poses)
        self._scene = 0
        self._target = 0
        self._pose = self.num_poses
        self._steps = 0
        self._ended = False
        """Whether the episode ended (terminated or truncated): a step is refused until reset."""
        self._visited = np.zeros(self.num_poses, dtype=bool)
        self._seed_index = {int(s): i for i, s in enumerate(bank.seeds.tolist())}

    def action_masks(self) -> np.ndarray:
        """(N,) bool: poses not yet visited this episode (MaskablePPO's convention)."""
        mask = ~self._visited
        return mask if mask.any() else np.ones_like(mask)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        options = options or {}
        super().reset(seed=seed)
        if "scene_index" in options:
            index = options["scene_index"]
            if (
                isinstance(index, bool)
                or int(index) != index
                or not 0 <= index < len(self.bank.seeds)
            ):
                raise UserError(
                    f"scene_index {index!r} is outside this bank's 0..{len(self.bank.seeds) - 1}"
                )
            self._scene = int(index)
        elif options.get("scene_seed") is not None:
            (scene_seed,) = validate_scene_seeds(options["scene_seed"])
            self._scene = self.bank.index_of(scene_seed)
        elif seed is not None and int(seed) in self._seed_index:
            self._scene = self._seed_index[int(seed)]
        else:
            self._scene = int(self.np_random.integers(len(self.bank.seeds)))
        target = options.get("target")
        self._target = (
            int(self.bank.targets[self._scene]) if target is None else colour_index(target)
        )
        self._pose = self.num_poses
        self._steps = 0
        self._ended = False
        self._visited[:] = False
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._ended:
            raise episode_over(self._steps)
        self._pose = validate_action(action, self.num_poses)
        self._visited[self._pose] = True
        self._steps += 1
        info = self._info()
        terminated = info["success"]
        truncated = (not terminated) and self._steps >= self.config.max_steps
        self._ended = terminated or truncated
        return self._obs(), -1.0, terminated, truncated, info

    @property
    def goal_index(self) -> int:
        return int(self.bank.goal_index[self._scene, self._target])

    def _obs(self) -> dict[str, np.ndarray]:
        size = self.config.image_size
        if self._pose < self.num_poses:
            image = self.bank.images[self._scene, self._pose]
            pose = self.bank.poses[self._pose].astype(np.float32)
        else:
            image = np.zeros((size, size, 3), dtype=np.uint8)
            pose = np.zeros(7, dtype=np.float32)
        return dict(
            image=image.copy(),
            pose=pose,
            pose_index=np.int64(self._pose),
            target=np.int64(self._target),
            preferred=self.bank.preferred[self._target].copy(),
        )

    def _info(self) -> dict[str, Any]:
        return dict(
            success=self._pose == self.goal_index,
            goal_index=self.goal_index,
            pose_index=self._pose,
            target=self._target,
            cube_xyz=self.bank.cube_xyz[self._scene].copy(),
            steps=self._steps,
            scene_seed=int(self.bank.seeds[self._scene]),
        )


def make_bank_env(bank: str | Path = "data/banks/train.npz") -> ViewBankSearchEnv:
    """``gymnasium.make("PandaActiveSearchBank-v1", bank=PATH)``: the task replayed from a bank.

    The entry point of the bank env's gymnasium id, so SB3 scripts and rl-zoo
    (``--env-kwargs bank:"'data/banks/train.npz'"``) train on it at memory speed.
    """
    return ViewBankSearchEnv(ViewBank.load(bank))


@dataclass
class RenderBankArgs:
    """Render every grid view of a list of scenes into one compressed view bank."""

    out: Path | None = None
    """Output .npz path (written atomically; partial chunks in <out>.parts/ allow resuming);
    default ``data/banks/[<level>/]<split>.npz`` (``envs.levels.bank_path``)."""
    split: str = "train"
    """Scene seeds: a split name (train, dev, validation), a range 'a-b' or a list 'a,b,c'."""
    level: str = "paper"
    """Task level (``envs.levels.LEVELS``) whose configuration the views are rendered with."""
    config: SearchConfig = dataclasses.field(default_factory=SearchConfig)
    """Task configuration on the paper level (explicit flags; not with another --level)."""
    chunk_size: int = 10
    """Scenes per resumable chunk."""


def main(argv: list[str] | None = None) -> None:
    args = parse_args(RenderBankArgs, argv, "envs.view_bank")
    config = resolve_config(args.level, args.config)
    seeds = parse_seeds(args.split)
    out = args.out or bank_path(args.level, args.split)
    bank = render_bank(seeds, config, out, chunk_size=args.chunk_size)
    print(
        f"wrote {out}: {len(bank.seeds)} scenes x {bank.images.shape[1]} views, checksum {bank.checksum()[:12]}",
        file=sys.stderr,
    )


if __name__ == "__main__":
    run_cli(main)
