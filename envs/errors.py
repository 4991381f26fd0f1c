"""The suite's one error for what a user can fix: bad input, a damaged or foreign file, a
busy folder, a run that cannot go on. ``envs.runs.run_cli`` prints it, and nothing else, as
one line and exits 2; any other exception (a ``ValueError`` from numpy, an ``OSError``, a
torch error) is a bug or a machine's fault and keeps its traceback. Each subclass here is
also the built-in exception its case used to raise, so ``except ValueError`` still holds.
"""

from __future__ import annotations

__all__ = ["AgentContractError", "MissingFileError", "TrainingDivergedError", "UserError"]


class UserError(ValueError):
    """Something the user can fix, said in one line that names what is allowed."""


class TrainingDivergedError(UserError, RuntimeError):
    """The loss or the weights became NaN or infinite: training stops, nothing is saved
    (``aif.train`` and PPO's ``FiniteTrainingCallback``)."""


class AgentContractError(UserError, TypeError):
    """An agent broke ``envs.policy.Policy``'s contract: its factory returned no policy, or
    ``act`` returned something other than an integer pose index. One line, exit 2: an
    outside agent's author can fix it (a failure *inside* the agent keeps its traceback)."""


class MissingFileError(UserError, FileNotFoundError):
    """A file or folder the user named (or a command needs from an earlier one) is not there."""
