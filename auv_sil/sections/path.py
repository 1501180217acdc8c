"""The `path` section: which path the vehicle follows (the paper's line and sinusoid, or waypoints).

Coordinates are local NED metres about the configured origin (north, east); directions are
degrees from north, clockwise. `autopilot_bridge.paths.make_path` turns this into a Path.
"""

import math
from dataclasses import dataclass
from typing import Literal

from auv_sil.sections.validation import require


@dataclass(frozen=True)
class PathConfig:
    """Target path. Line and sinusoid share start, direction and length."""

    task: Literal["line", "sinusoid", "waypoints"] = "line"
    """line: the paper's straight line; sinusoid: the paper's sinusoid curve; waypoints: a
    polyline through `waypoints` (or a lawnmower pattern when `waypoints` is empty)."""
    start_north: float = 0.0
    """Start point of the line / sinusoid / lawnmower, m north of the origin."""
    start_east: float = 0.0
    """Start point of the line / sinusoid / lawnmower, m east of the origin."""
    direction_deg: float = 0.0
    """Direction of the line, base direction (x axis of the path frame) of the sinusoid, first
    leg of the lawnmower; deg from north, clockwise."""
    length_m: float = 150.0
    """Line length; for the sinusoid the length along its base direction (not its arc length)."""
    amplitude_m: float = 10.0
    """Sinusoid amplitude A in y = A sin(2 pi x / lambda), m; y is to starboard of the base
    direction (0 gives a straight line)."""
    wavelength_m: float = 100.0
    """Sinusoid wavelength lambda, m."""
    waypoints: tuple[tuple[float, ...], ...] = ()
    """task=waypoints: [[north, east], ...] in m, at least 2 distinct points; empty: lawnmower."""
    lawnmower_legs: int = 4
    """Lawnmower (task=waypoints, no waypoints): number of parallel legs."""
    lawnmower_spacing_m: float = 20.0
    """Lawnmower: distance between neighbouring legs, m."""
    lawnmower_leg_length_m: float = 100.0
    """Lawnmower: length of each leg, m."""
    lawnmower_first_turn: Literal["starboard", "port"] = "starboard"
    """Lawnmower: side to which the pattern steps over after the first leg."""

    def __post_init__(self) -> None:
        for key in ("start_north", "start_east", "direction_deg"):
            require(math.isfinite(getattr(self, key)), key, "must be a finite number")
        for key in ("length_m", "wavelength_m", "lawnmower_spacing_m", "lawnmower_leg_length_m"):
            value = getattr(self, key)
            require(math.isfinite(value) and value > 0, key, f"must be > 0, got {value}")
        require(math.isfinite(self.amplitude_m) and self.amplitude_m >= 0, "amplitude_m",
                f"must be >= 0, got {self.amplitude_m}")
        require(self.lawnmower_legs >= 1, "lawnmower_legs", f"must be >= 1, got {self.lawnmower_legs}")
        self._check_waypoints()

    def _check_waypoints(self) -> None:
        for i, point in enumerate(self.waypoints):
            require(len(point) == 2, "waypoints", f"waypoint {i} must be [north, east], got {list(point)}")
            require(all(math.isfinite(v) for v in point), "waypoints", f"waypoint {i} is not finite")
        if self.waypoints:
            distinct = len(set(self.waypoints))
            require(distinct >= 2, "waypoints",
                    f"need at least 2 distinct [north, east] points, got {distinct}")
