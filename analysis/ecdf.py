"""The steps-to-goal ECDF figure of a comparison (and of the report's sections)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from analysis.agents import table_order
from envs.io import atomic_write

__all__ = ["ecdf_figure", "plot_ecdf"]


def ecdf_figure(episodes: pd.DataFrame, caption: str) -> Any:
    """The steps-to-goal ECDF of every agent of ``episodes`` (a matplotlib figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    tab20 = plt.get_cmap("tab20")  # 15+ agents: ten colours would repeat
    colours = [tab20(i) for i in range(20)]
    for i, agent in enumerate(table_order(episodes["agent"])):
        steps = np.sort(episodes[episodes["agent"] == agent]["steps"].to_numpy())
        ax.step(
            steps,
            np.arange(1, len(steps) + 1) / len(steps),
            where="post",
            color=colours[(2 * i) % 20 + (2 * i) // 20 % 2],
            linestyle=("-", "--", ":")[i % 3],
            label=f"{str(agent).replace('$', chr(92) + '$')} (mean {steps.mean():.2f})",  # no mathtext
        )
    ax.set_xscale("log")
    ax.set_xlabel("steps to goal (log scale; failures at the step limit)")
    ax.set_ylabel("fraction of scenes")
    ax.set_title(caption, fontsize=8)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_ecdf(episodes: pd.DataFrame, path: Path, caption: str) -> None:
    import matplotlib.pyplot as plt

    fig = ecdf_figure(episodes, caption)
    atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=110))
    plt.close(fig)
