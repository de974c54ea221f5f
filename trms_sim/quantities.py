"""Constrained scalar types of the config schemas (pydantic), shared by every registry.

Strict numbers: a TOML bool or a quoted "2.5" is an error, not 1.0 or a string stored as is
(pydantic's lax mode would take both). An int is still a valid float.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import Field

__all__ = ["Finite", "NonNeg", "Pos", "Seed", "SEED_LIMIT", "whole_steps"]

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A finite float."""
NonNeg = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]
"""A finite float >= 0."""
Pos = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]
"""A finite float > 0."""
SEED_LIMIT = 2**63
"""Seeds are 0 <= seed < 2**63: Rerun stores them as signed 64-bit integers."""
Seed = Annotated[int, Field(strict=True, ge=0, lt=SEED_LIMIT)]
"""A run or signal seed, 0 <= seed < 2**63."""


def whole_steps(period_s: float, timestep_s: float) -> int | None:
    """Return how many timesteps make ``period_s`` [s], or None unless a whole number >= 1.

    The one test of "a whole multiple of the physics timestep" for every period a config
    sets (the control period, the env step): to 1e-9 relative, so that 0.003 / 0.001 counts.
    """
    ratio = period_s / timestep_s
    steps = round(ratio) if math.isfinite(ratio) else 0
    if steps < 1 or abs(ratio - steps) > 1e-9 * max(1.0, ratio):
        return None
    return int(steps)
