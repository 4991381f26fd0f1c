"""The paper's Fig. 3 / Fig. 4: imagined views and free-energy terms over the grid, per step.

    python -m analysis.figures --scene-seed 10003 --agent aif-explore --out results/fig3
    python -m analysis.figures --scene-seed 10003 --agent aif --out results/fig4

For each step: the imagined observation of every candidate pose laid out as the
grid (top), and heat maps over the grid of the epistemic value (and, when goal
seeking, the instrumental value and G) (bottom). Green hatching marks the
observed poses, red hatching the goal pose, a black frame the chosen pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

from envs.errors import UserError

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from aif.agent import ActiveInferenceAgent, DecisionTerms  # noqa: E402
from aif.model_figure import mosaic  # noqa: E402
from analysis.agents import AGENTS, BuildOptions, build_policy  # noqa: E402
from envs.config import COLOURS, SearchConfig  # noqa: E402
from envs.runs import parse_args, run_cli  # noqa: E402


def _mark(ax: Any, index: int, cols: int, **style: Any) -> None:
    r, c = divmod(index, cols)
    ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, **style))


def plot_step(
    terms: DecisionTerms,
    config: SearchConfig,
    visited: list[int],
    goal: int | None,
    title: str,
    path: Path,
    goal_seeking: bool,
) -> Path:
    """Write one step's figure to ``path`` (PNG)."""
    rows, cols = config.grid_rows, config.grid_cols
    panels = [("epistemic value (nats)", terms.epistemic, "Blues")]
    if goal_seeking:
        panels += [
            ("instrumental value log P(o)", terms.instrumental, "Reds"),
            ("G (lower is chosen)", terms.free_energy, "viridis_r"),
        ]
    fig, axes = plt.subplots(1, 1 + len(panels), figsize=(3.3 * (1 + len(panels)), 3.6))
    axes[0].imshow(mosaic(terms.imagined, rows, cols))
    axes[0].set_title("imagined observations")
    axes[0].axis("off")
    for ax, (name, values, cmap) in zip(axes[1:], panels, strict=True):
        image = ax.imshow(values.reshape(rows, cols), cmap=cmap)
        fig.colorbar(image, ax=ax, fraction=0.046)
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        for v in visited:
            _mark(ax, v, cols, hatch="//", edgecolor="green", linewidth=1.5)
        if goal is not None and goal_seeking:
            _mark(ax, goal, cols, hatch="\\\\", edgecolor="red", linewidth=1.5)
        _mark(ax, terms.action, cols, edgecolor="black", linewidth=2.5)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def run_figures(
    agent: ActiveInferenceAgent,
    env: Any,
    scene_seed: int,
    out: Path,
    max_steps: int = 6,
    target: int | None = None,
) -> list[Path]:
    """Run the agent on one scene and write one figure per step (plus the final view)."""
    options = {} if target is None else {"target": target}
    obs, info = env.reset(seed=scene_seed, options=options)
    agent.reset(int(obs["target"]), obs["preferred"], seed=0)
    goal_seeking = agent.config.mode != "explore"
    paths = []
    for step in range(1, max_steps + 1):
        action = agent.act(obs)
        assert agent.last is not None
        title = (
            f"{agent.name}, scene {scene_seed}, target {COLOURS[int(obs['target'])]}: step {step}, "
            f"chooses pose {action}"
        )
        paths.append(
            plot_step(
                agent.last,
                agent.search_config,
                list(agent.visited),
                info["goal_index"],
                title,
                out / f"step_{step:02d}.png",
                goal_seeking,
            )
        )
        obs, _, terminated, truncated, info = env.step(action)
        if (terminated and goal_seeking) or truncated:
            break
        if terminated:
            # the explorer goes on past the goal, where the task refuses a step: the same
            # scene afresh shows every pose's view as before (the scene is static; the
            # agent keeps its own memory)
            env.reset(seed=scene_seed, options=options)
    return paths


@dataclass
class FigureArgs:
    """Write the per-step Fig. 3 (explore) or Fig. 4 (goal seeking) reproduction."""

    out: Path = Path("results/fig4")
    """Folder for step_XX.png."""
    scene_seed: int = 10_003
    """Scene to show (a dev scene by default)."""
    agent: str = "aif"
    """Which active-inference agent of ``analysis.agents.AGENTS``: aif-explore for Fig. 3,
    the others for Fig. 4."""
    model: Path | None = None
    """Generative model checkpoint stem (default: the agent's own)."""
    steps: int = 6
    """Most steps to draw."""
    samples: int = 32
    """Belief samples per candidate (more makes smoother figures)."""
    backend: str = "live"
    """live (ManiSkill rendering) or bank (a view bank at --bank)."""
    bank: Path = Path("data/banks/dev.npz")
    """View bank for --backend bank."""
    search: SearchConfig = field(default_factory=SearchConfig)
    """Task configuration."""


def main(argv: list[str] | None = None) -> None:
    args = parse_args(FigureArgs, argv, "analysis.figures")
    aif_agents = [name for name, spec in AGENTS.items() if spec.aif is not None]
    if args.agent not in aif_agents:
        raise UserError(f"--agent must be an active-inference agent, one of {aif_agents}")
    options = BuildOptions(model=args.model, num_samples=args.samples)
    agent = build_policy(args.agent, None, args.search, options)
    assert isinstance(agent, ActiveInferenceAgent)
    if args.backend == "bank":
        from envs.view_bank import ViewBank, ViewBankSearchEnv

        env: Any = ViewBankSearchEnv(ViewBank.load(args.bank, expect=args.search))
    else:
        import gymnasium as gym

        import envs  # noqa: F401

        env = gym.make("PandaActiveSearch-v1", search_config=args.search)
    paths = run_figures(agent, env, args.scene_seed, args.out, args.steps)
    print("\n".join(str(p) for p in paths))


if __name__ == "__main__":
    run_cli(main)
