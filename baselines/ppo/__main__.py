"""``python -m baselines.ppo train|eval`` (see ``baselines.ppo.cli``)."""

from baselines.ppo.cli import main
from envs.runs import run_cli

if __name__ == "__main__":
    run_cli(main)
