"""What the bridge hands the learner and the displays each control step (autopilot_bridge/bridge.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot_bridge.estimator import NavEstimate
from autopilot_bridge.intake import Truth


@dataclass
class Observation:
    """Everything the learner and the displays need about one control step."""

    time_s: float
    state: np.ndarray
    reward: float
    d: float
    """The paper's signed distance to P, m (+ = vehicle to starboard of the path)."""
    cross_track: float
    """Signed distance to the nearest path point (estimated), m."""
    course: float
    desired_course: float
    course_error: float
    """wrap(c_d - c), rad."""
    target: tuple[float, float]
    """The LOS point S (north, east)."""
    point: tuple[float, float]
    """The paper's P (north, east)."""
    estimate: NavEstimate
    truth: Truth | None
    truth_cross_track: float | None
    finished: bool
    breach: str | None
