"""Baselines: grid search, random, oracle, colour heuristic and Stable-Baselines3 PPO."""

from baselines.search import ColourHeuristic, GridSearch, Oracle, RandomSearch, privileged_goal

__all__ = ["ColourHeuristic", "GridSearch", "Oracle", "RandomSearch", "privileged_goal"]
