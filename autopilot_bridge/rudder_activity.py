"""How much a controller works the rudder: the figure reported beside every tracking error.

Computed from the rudder actually commanded at each control step (after the safety clamp and
rate limit, `Bridge.rudder_rad`), so a policy's choice and what the servo was told agree."""

from __future__ import annotations

import math
from typing import Sequence

REVERSAL_DEADBAND_DEG = 0.1
"""Rudder moves smaller than this do not count towards a reversal (rounding, not a servo move)."""


def rudder_activity(rudder_rad: Sequence[float], period_s: float) -> dict[str, float]:
    """Travel (mean |change| per second, deg/s) and reversals (the direction of motion flips,
    per minute) of a rudder series sampled every `period_s` s. Empty or one-sample series: 0."""
    if not period_s > 0:
        raise ValueError(f"period_s must be > 0, got {period_s}")
    deg = [math.degrees(r) for r in rudder_rad]
    changes = [b - a for a, b in zip(deg, deg[1:])]
    if not changes:
        return {"rudder_travel_deg_s": 0.0, "rudder_reversals_per_min": 0.0}
    travel = sum(abs(c) for c in changes) / (len(changes) * period_s)
    reversals, direction = 0, 0
    for change in changes:
        if abs(change) < REVERSAL_DEADBAND_DEG:
            continue
        sign = 1 if change > 0 else -1
        if direction and sign != direction:
            reversals += 1
        direction = sign
    minutes = len(changes) * period_s / 60.0
    return {"rudder_travel_deg_s": round(travel, 4), "rudder_reversals_per_min": round(reversals / minutes, 3)}


def mean_rudder_activity(episodes: Sequence[dict]) -> dict[str, float | None]:
    """The two figures averaged over episodes (rows of fly_episode), for a summary."""
    keys = ("rudder_travel_deg_s", "rudder_reversals_per_min")
    if not episodes:
        return {k: None for k in keys}
    return {k: round(sum(e[k] for e in episodes) / len(episodes), 4) for k in keys}
