"""What the vehicle is doing, in words a trainer reads at a glance (pure functions of statuses).

Signs, as on the wire: d > 0 = the vehicle is to the right (starboard side) of the path, looking
along it; course error = wrap(c_d - c) > 0 = the desired course lies to starboard of the course;
rudder > 0 = to starboard (the bow swings right). So the rudder turns the vehicle toward the
desired course when it has the course error's sign. Trends are slopes over the last `TREND_S`
of vehicle time, so the noise of one 0.1 s step does not flip them; the rudder, which changes
every step while the agent explores, is also summed up over that second.
"""

from __future__ import annotations

import math
from typing import Sequence

from ground_station.status import Status

TREND_S = 1.0
"""Vehicle time the trends look back over."""
ON_PATH_M = 0.5
"""Closer than this counts as on the path."""
ON_COURSE_DEG = 3.0
"""A course error this small counts as on course (about the heading noise; the simulated
trainer's trainer.course_deadband_deg)."""
AMIDSHIPS_DEG = 1.0
"""A rudder this small counts as amidships (neutral)."""
STEADY_M_S = 0.05
STEADY_DEG_S = 2.0
"""Slopes below these are "steady" (|d| in m/s, |course error| in deg/s)."""


def slope(points: Sequence[tuple[float, float]]) -> float | None:
    """Least-squares slope of (t, y) points; None with fewer than 3 or no time spread."""
    if len(points) < 3:
        return None
    mean_t = sum(t for t, _ in points) / len(points)
    mean_y = sum(y for _, y in points) / len(points)
    spread = sum((t - mean_t) ** 2 for t, _ in points)
    if spread <= 0:
        return None
    return sum((t - mean_t) * (y - mean_y) for t, y in points) / spread


def window(recent: Sequence[Status]) -> list[Status]:
    """The statuses of the last TREND_S of vehicle time (the newest last)."""
    if not recent:
        return []
    newest = recent[-1].time_s
    return [s for s in recent if newest - s.time_s <= TREND_S + 1e-6]


def side(d: float) -> str:
    if abs(d) < ON_PATH_M:
        return "on the path"
    return f"{'right' if d > 0 else 'left'} of the path by {abs(d):.1f} m"


def distance_words(recent: Sequence[Status]) -> str:
    """'left of the path by 4.2 m, closing at 0.6 m/s'."""
    latest = recent[-1]
    if latest.d is None:
        return "distance to the path unknown"
    rate = slope([(s.time_s, abs(s.d)) for s in window(recent) if s.d is not None])
    if rate is None:
        trend = ""
    elif rate < -STEADY_M_S:
        trend = f", closing at {-rate:.1f} m/s"
    elif rate > STEADY_M_S:
        trend = f", drifting away at {rate:.1f} m/s"
    else:
        trend = ", holding its distance"
    return side(latest.d) + trend


def _to_side(what: str, angle: float, small_deg: float, small: str) -> str:
    """'rudder 10 deg to starboard' (angle > 0) or '... to port', or `small` below small_deg."""
    deg = math.degrees(angle)
    if abs(deg) < small_deg:
        return small
    return f"{what} {abs(deg):.0f} deg to {'starboard' if deg > 0 else 'port'}"


def course_words(recent: Sequence[Status]) -> str:
    """'desired course 12 deg to starboard, error shrinking'."""
    error = recent[-1].heading_error
    if error is None:
        return "course error unknown"
    where = _to_side("desired course", error, ON_COURSE_DEG, "on the desired course")
    rate = slope([(s.time_s, abs(math.degrees(s.heading_error))) for s in window(recent)
                  if s.heading_error is not None])
    if rate is None:
        return where
    if rate < -STEADY_DEG_S:
        return f"{where}, error shrinking"
    if rate > STEADY_DEG_S:
        return f"{where}, error growing"
    return f"{where}, error steady"


def toward(rudder: float, error: float) -> bool | None:
    """Does this rudder turn the course toward the desired one? None: amidships, or on course."""
    if abs(math.degrees(rudder)) < AMIDSHIPS_DEG or abs(math.degrees(error)) < ON_COURSE_DEG:
        return None
    return (rudder > 0) == (error > 0)


def rudder_words(recent: Sequence[Status]) -> str:
    """'rudder 10 deg to starboard: turning toward the desired course'."""
    latest = recent[-1]
    rudder, error = latest.rudder, latest.heading_error
    if rudder is None:
        return "rudder unknown"
    rudder_deg = math.degrees(rudder)
    where = _to_side("rudder", rudder, AMIDSHIPS_DEG, "rudder amidships")
    if error is None:
        return where
    verdict = toward(rudder, error)
    if verdict is None:
        return f"{where}: going straight" if abs(rudder_deg) < AMIDSHIPS_DEG else f"{where}: on course, a small turn"
    return f"{where}: turning {'toward' if verdict else 'away from'} the desired course"


def rudder_summary(recent: Sequence[Status]) -> str:
    """'last 1 s: 7 of 10 steps turned toward the desired course' (the rudder flickers while exploring)."""
    verdicts = [toward(s.rudder, s.heading_error) for s in window(recent)
                if s.rudder is not None and s.heading_error is not None]
    if not verdicts:
        return ""
    good = sum(1 for v in verdicts if v)
    bad = sum(1 for v in verdicts if v is False)
    return (f"last {TREND_S:g} s: {good} of {len(verdicts)} steps toward the desired course, "
            f"{bad} away")


def describe(recent: Sequence[Status]) -> list[str]:
    """The vehicle in words: distance, course, rudder, and the rudder over the last second."""
    if not recent:
        return ["waiting for the learner's first step"]
    return [distance_words(recent), course_words(recent), rudder_words(recent), rudder_summary(recent)]
