"""PPO's ``TrainConfig`` and ``train()``: the SB3 model, its training envs, the run folder.

Training replays the ``train`` view bank (memory speed) through ``RandomSceneTarget``
(random scene and colour per episode), ``SearchMemory`` and ``ScaleReward``,
evaluates on ``dev`` scenes along the way, and writes a run folder
``<output_dir>/PandaActiveSearch-v1__ppo__<seed>__<unix time>/`` (``envs.runs``)
with ``config.json``, ``command.txt``, ``eval.csv``, ``train_log.csv``,
``learning_curve.png``, TensorBoard logs under ``tb/``, and ``model.zip`` with
``model.json`` beside it (what ``load_ppo`` reads).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple, SupportsFloat

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from baselines.ppo.callbacks import (
    DevEvalCallback,
    FiniteTrainingCallback,
    ProgressBar,
    TrainClock,
    TrainingDivergedError,
    TrainLogCallback,
    check_finite_training,
)
from baselines.ppo.config import TrainConfig
from baselines.ppo.evaluation import EvalSummary, check_eval_seeds, evaluate_on_bank
from baselines.ppo.memory import SearchMemory
from baselines.ppo.policy import CHECKPOINT_FORMAT
from baselines.ppo.variants import TaskViewObservation, get_variant
from envs.config import COLOURS, SearchConfig
from envs.errors import UserError
from envs.io import atomic_write_json
from envs.levels import task_id
from envs.runs import command_line, new_run_dir, to_json, write_run_files
from envs.splits import HELD_OUT_SPLITS, parse_seeds, refuse_splits
from envs.view_bank import ViewBank, ViewBankSearchEnv

__all__ = [
    "CLI_MODULE",
    "RandomSceneTarget",
    "ScaleReward",
    "TrainConfig",
    "TrainResult",
    "build_ppo",
    "plot_learning_curve",
    "train",
]

CLI_MODULE = "baselines.ppo"
"""``python -m`` module of the command line, as recorded in ``command.txt``."""


class TrainResult(NamedTuple):
    run_dir: Path
    model_path: Path
    model: Any
    summary: dict[str, Any]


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
            raise UserError("RandomSceneTarget needs at least one scene")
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


def build_ppo(config: TrainConfig, venv: Any, seed: int, tensorboard_log: str | None = None) -> Any:
    """The model of ``config`` (PPO, MaskablePPO or RecurrentPPO) on ``venv`` (shared by
    training and the benchmark)."""
    variant = get_variant(config.algorithm)
    return variant.algorithm(
        variant.policy_class,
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
        policy_kwargs=variant.policy_kwargs(config),
        tensorboard_log=tensorboard_log,
        seed=seed,
        device="cpu",
        verbose=0,
    )


def explicit_argv(config: TrainConfig) -> list[str]:
    """``train`` and every option of ``config`` spelled out (reproduces the run exactly)."""
    args = ["train"]
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        flag = field.name.replace("_", "-")
        if isinstance(value, bool):
            args.append(f"--{flag}" if value else f"--no-{flag}")
        else:
            args += [f"--{flag}", str(value)]
    return args


class _Scenes(NamedTuple):
    train_bank: ViewBank
    dev_bank: ViewBank
    train_indices: list[int]
    eval_seeds: list[int]


def _load_scenes(config: TrainConfig) -> _Scenes:
    """The two banks and scene lists of ``config``, refused now if any scene is not allowed."""
    eval_seeds = parse_seeds(config.eval_scenes)
    check_eval_seeds(eval_seeds)
    train_seeds = parse_seeds(config.train_scenes)
    refuse_splits(train_seeds, (*HELD_OUT_SPLITS, "select"), "PPO training")
    overlap = sorted(set(train_seeds) & set(eval_seeds))
    if overlap:
        raise UserError(
            f"{len(overlap)} scene(s) are both training and evaluation scenes (first: {overlap[:5]})"
        )
    train_bank = ViewBank.load(config.train_bank)
    dev_bank = ViewBank.load(config.dev_bank, expect=train_bank.config)
    train_indices = [train_bank.index_of(s) for s in train_seeds]
    for s in eval_seeds:
        dev_bank.index_of(s)  # fail now, not at the first evaluation
    return _Scenes(train_bank, dev_bank, train_indices, eval_seeds)


def _start_run(
    config: TrainConfig, search_config: SearchConfig, argv: Sequence[str] | None
) -> tuple[Path, str]:
    """Create the run folder with ``config.json`` and ``command.txt``; returns it and the command.

    ``argv`` is what the command line's ``main`` got; a ``train()`` called from Python
    records the explicit command instead (never the calling process's arguments).
    """
    task = task_id(search_config)
    run_dir = new_run_dir(config.output_dir, task, config.algorithm, config.seed)
    explicit = explicit_argv(config)
    command = write_run_files(
        run_dir,
        dict(train=to_json(config), search_config=search_config.to_dict(), task=task),
        CLI_MODULE,
        explicit if argv is None else list(argv),
    )
    if argv is not None:
        with open(run_dir / "command.txt", "a") as fh:
            fh.write("# the same run with every option explicit:\n")
            fh.write(command_line(CLI_MODULE, explicit) + "\n")
    return run_dir, command


def training_envs(config: TrainConfig, bank: ViewBank, indices: list[int]) -> DummyVecEnv:
    """The vectorised training envs of ``config`` (its variant's observation; used by the
    throughput benchmark too)."""
    observe = TaskViewObservation if get_variant(config.algorithm).recurrent else SearchMemory

    def make_env() -> gym.Env:
        env: gym.Env = RandomSceneTarget(ViewBankSearchEnv(bank), indices)
        env = observe(env, config.cell_px)
        env = Monitor(env)  # inside the scaling: episode returns logged in task units
        return ScaleReward(env, config.reward_scale)

    return DummyVecEnv([make_env for _ in range(config.n_envs)])


class _Learned(NamedTuple):
    clock: TrainClock
    dev_eval: DevEvalCallback
    train_log: TrainLogCallback
    train_s: float
    """Wall time of ``learn`` less the dev evaluations in it."""
    wall_s: float
    """Wall time of ``learn``."""


def _learn(config: TrainConfig, model: Any, scenes: _Scenes, run_dir: Path) -> _Learned:
    """``model.learn`` with the clock, dev evaluation and training log; evaluates at the end."""
    clock = TrainClock()
    dev_eval = DevEvalCallback(
        scenes.dev_bank,
        scenes.eval_seeds,
        config.cell_px,
        config.algorithm,
        config.eval_freq,
        run_dir / "eval.csv",
        clock,
    )
    train_log = TrainLogCallback(run_dir / "train_log.csv", clock)
    callbacks: list[BaseCallback] = [FiniteTrainingCallback(), clock, dev_eval, train_log]
    if config.progress_bar:
        callbacks.append(ProgressBar(config.total_timesteps))
    try:
        model.learn(
            config.total_timesteps, callback=CallbackList(callbacks), tb_log_name=config.algorithm
        )
    except ValueError as exc:
        # a diverged policy fails inside SB3 once its logits overflow to NaN (torch's
        # distributions refuse them), with a message that does not say why: say it
        check_finite_training(model)
        if "found invalid values" in str(exc):
            raise TrainingDivergedError(
                f"PPO training diverged after {model.num_timesteps} env steps (the policy's "
                "action logits became NaN or infinite): lower --learning-rate or "
                "--max-grad-norm; no model was saved"
            ) from exc
        raise
    train_s, wall_s = clock.train_s(), clock.wall_s()
    check_finite_training(model)  # the last update is followed by no rollout that checks it
    if dev_eval.last is None or dev_eval.last_eval_step != model.num_timesteps:
        dev_eval.evaluate_now()
    return _Learned(clock, dev_eval, train_log, train_s, wall_s)


def _references(scenes: _Scenes) -> dict[str, EvalSummary]:
    """The hand-written baselines on the same dev scenes, for the summary and the plot."""
    from baselines.search import ColourHeuristic, GridSearch, RandomSearch

    config = scenes.dev_bank.config
    return {
        name: evaluate_on_bank(policy, scenes.dev_bank, scenes.eval_seeds)
        for name, policy in (
            ("random", RandomSearch(config)),
            ("grid", GridSearch(config)),
            ("heuristic", ColourHeuristic(config)),
        )
    }


def _summary(
    config: TrainConfig,
    model: Any,
    scenes: _Scenes,
    learned: _Learned,
    final: EvalSummary,
    references: dict[str, EvalSummary],
    command: str,
) -> dict[str, Any]:
    """What ``model.json`` holds beside the model (``load_ppo`` reads its first keys)."""
    search_config = scenes.train_bank.config
    return dict(
        format=CHECKPOINT_FORMAT,
        task=task_id(search_config),
        algorithm=f"{config.algorithm} ({get_variant(config.algorithm).library})",
        agent=config.algorithm,
        search_config=search_config.to_dict(),
        fingerprint=search_config.fingerprint(),
        cell_px=config.cell_px,
        train_config=to_json(config),
        command=command,
        timesteps=int(model.num_timesteps),
        training_wall_s=round(learned.wall_s, 1),
        eval_wall_s=round(learned.clock.eval_s, 1),
        env_steps_per_s=round(model.num_timesteps / learned.train_s, 1),
        torch_threads=config.torch_threads,
        train_bank_checksum=scenes.train_bank.checksum(),
        dev_eval=dict(
            scenes=scenes.eval_seeds,
            ppo=final.as_dict(),
            **{name: ref.as_dict() for name, ref in references.items()},
        ),
    )


def train(config: TrainConfig, argv: Sequence[str] | None = None) -> TrainResult:
    """Train PPO per ``config``; write and return the run folder and the model.

    ``argv``: the command line's arguments (``train ...``), recorded in ``command.txt``.
    """
    config.check()
    get_variant(config.algorithm)  # an unknown algorithm is refused before any file
    torch.set_num_threads(config.torch_threads)
    scenes = _load_scenes(config)
    run_dir, command = _start_run(config, scenes.train_bank.config, argv)
    venv = training_envs(config, scenes.train_bank, scenes.train_indices)
    model = build_ppo(config, venv, seed=config.seed, tensorboard_log=str(run_dir / "tb"))
    learned = _learn(config, model, scenes, run_dir)
    venv.close()
    final = learned.dev_eval.last
    assert final is not None
    references = _references(scenes)
    summary = _summary(config, model, scenes, learned, final, references, command)
    model_path = run_dir / "model.zip"
    model.save(model_path)
    atomic_write_json(model_path.with_suffix(".json"), summary)
    plot_learning_curve(
        learned.dev_eval.history,
        learned.train_log.rows,
        {
            "random": references["random"].mean_steps,
            "grid": references["grid"].mean_steps,
            "colour heuristic": references["heuristic"].mean_steps,
        },
        run_dir / "learning_curve.png",
        title=f"{config.algorithm} on {task_id(scenes.train_bank.config)}, seed {config.seed}: dev mean steps "
        f"{final.mean_steps:.2f} (random {references['random'].mean_steps:.2f})",
    )
    return TrainResult(run_dir, model_path, model, summary)
