"""GECO (Rezende & Viola 2018, "Taming VAEs"): a Lagrange multiplier on a reconstruction constraint.

Minimise ``L_lambda = KL[Q(s|o) || N(0, I)] + lambda * C`` with ``C = SSE - tolerance``.
The multiplier follows a multiplicative ascent step on a moving average of the
constraint, ``lambda <- clip(lambda * exp(eta * C_ma / tolerance), lambda_min, lambda_max)``:
it rises while the constraint is violated (C_ma > 0) and falls once it holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class GecoState:
    """The multiplier and the constraint's moving average."""

    lagrange: float
    constraint_ma: float | None = None


def geco_update(
    state: GecoState,
    constraint: float,
    tolerance: float,
    step_size: float,
    lagrange_min: float,
    lagrange_max: float,
    ma_decay: float = 0.99,
) -> GecoState:
    """One GECO step; ``constraint`` = this batch's ``SSE - tolerance``."""
    ma = (
        constraint
        if state.constraint_ma is None
        else ma_decay * state.constraint_ma + (1 - ma_decay) * constraint
    )
    lagrange = state.lagrange * math.exp(step_size * ma / tolerance)
    return GecoState(min(max(lagrange, lagrange_min), lagrange_max), ma)
