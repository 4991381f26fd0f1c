"""The suite's one error for what a user can fix: bad input, a damaged or foreign file, a
busy folder, a run that cannot go on. ``envs.runs.run_cli`` prints it (and ``ValueError``,
the Python convention for a bad argument, and ``OSError``) as one line and exits 2; any
other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

__all__ = ["AgentContractError", "TrainingDivergedError", "UserError"]


class UserError(ValueError):
    """Something the user can fix, said in one line that names what is allowed."""


class TrainingDivergedError(UserError, RuntimeError):
    """The loss or the weights became NaN or infinite: training stops, nothing is saved
    (``aif.train`` and PPO's ``FiniteTrainingCallback``)."""


class AgentContractError(UserError, TypeError):
    """An agent broke ``envs.policy.Policy``'s contract: its factory returned no policy, or
    ``act`` returned something other than an integer pose index. One line, exit 2: an
    outside agent's author can fix it (a failure *inside* the agent keeps its traceback)."""
