"""``analysis.compare``'s options: one dataclass, the command line through tyro."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from envs.config import SearchConfig

__all__ = ["CompareArgs"]


@dataclass
class CompareArgs:
    """Run agents on held-out scenes and tabulate steps-to-goal."""

    level: str = "paper"
    """Task level (``envs.levels.LEVELS``: paper, lookalike, large, zoom)."""
    out: Path | None = None
    """Output folder (episodes.csv, summary.csv, table.md, figures); default
    ``results/validation`` on the paper level, ``results/<level>/<split>`` on the others."""
    scene_seeds: str = "validation"
    """Scenes: a split name (validation, dev), a range 'a-b' or a list 'a,b,c'; never train."""
    agents: list[str] | None = None
    """Agents to run, by name (default: every agent that runs on the level)."""
    backend: str = "live"
    """live: ManiSkill rendering; bank: a pre-rendered view bank (--bank)."""
    bank: Path | None = None
    """View bank for --backend bank (default ``envs.levels.bank_path``; where that is
    missing, a rendered bank of the split that holds the scenes, else rendered)."""
    policy_seed: int = 0
    """Seed of the agents' own randomness: an episode's seed is
    ``envs.policy.episode_seed(scene_seed, policy_seed)``, whatever the scene list."""
    model: Path | None = None
    """Generative model checkpoint stem for every aif agent (default: each agent's shipped
    model, ``analysis.agents.AGENTS``)."""
    ppo: Path | None = None
    """PPO checkpoint zip (default: the shipped baselines/checkpoints/ppo_default.zip)."""
    zoo_model: Path | None = None
    """rl-baselines3-zoo model for ``--agents zoo`` (PPO or RecurrentPPO, trained with
    baselines/zoo/ppo.yml or ppo_lstm.yml)."""
    num_samples: int | None = None
    """Override the active-inference agents' belief samples per candidate."""
    workers: int | None = None
    """Worker threads, each with its own env and one torch thread, that share the episodes
    one at a time (1: everything in this thread, at the process's thread count). Default:
    the command starts one per core free when it starts (``envs.threads.free_cores``:
    beside a busy process on this 2-core machine, one, on the free core); a
    ``compare(args)`` call from Python runs in its own thread."""
    figures: bool = True
    """Also write the ECDF figure."""
    search: SearchConfig = field(default_factory=SearchConfig)
    """Task configuration on the paper level (explicit flags; not with another --level)."""
