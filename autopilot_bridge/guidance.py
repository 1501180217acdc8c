"""Line-of-sight guidance: the paper's desired course c_d, optionally with integral LOS.

The paper: from P (the path point "above" the vehicle) go a fixed length L along the tangent to
the target point S = P + L * t_hat; c_d is the course from the vehicle to S. On a straight line
this is exactly Fossen's LOS law chi_d = pi_p - atan(y_e / L). Integral LOS (Fossen's ILOS)
adds kappa * y_int to the cross-track error, which here moves S to port by that many metres, so
chi_d = pi_p - atan((y_e + kappa y_int) / L) on a line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from autopilot_bridge.geometry import course_of
from autopilot_bridge.paths import Path, PathPoint

if TYPE_CHECKING:
    from auv_sil.sections.guidance import GuidanceConfig


def desired_course(path: Path, north: float, east: float, lookahead: float,
                   point: PathPoint | None = None) -> tuple[float, tuple[float, float], PathPoint]:
    """The paper's LOS: (c_d in rad, S as (north, east), P) for a vehicle at (north, east).

    P is `path.paper_point(north, east)` unless `point` gives it (e.g. the nearest point).
    """
    p = point if point is not None else path.paper_point(north, east)
    s_north = p.north + lookahead * math.cos(p.tangent_course)
    s_east = p.east + lookahead * math.sin(p.tangent_course)
    return course_of(s_north - north, s_east - east), (s_north, s_east), p


class IntegralLOS:
    """Fossen's ILOS integrator: y_int_dot = L y_e / (L^2 + (y_e + kappa y_int)^2).

    The rate shrinks as the corrected error grows, which limits wind-up far from the path.
    """

    def __init__(self, lookahead: float, gain: float):
        if not (lookahead > 0 and gain >= 0):
            raise ValueError("ILOS needs lookahead > 0 and gain >= 0")
        self.lookahead, self.gain = float(lookahead), float(gain)
        self.integral = 0.0

    @property
    def correction(self) -> float:
        """kappa * y_int, m: what is added to the cross-track error now."""
        return self.gain * self.integral

    def update(self, cross_track_error: float, dt: float) -> float:
        """Correction (m) to use at this step, then advance the integral by `dt` s (Euler)."""
        correction = self.gain * self.integral
        corrected = cross_track_error + correction
        lk = self.lookahead
        self.integral += max(dt, 0.0) * lk * cross_track_error / (lk * lk + corrected * corrected)
        return correction

    def reset(self) -> None:
        """Forget the integral (new episode, new path)."""
        self.integral = 0.0


@dataclass(frozen=True, slots=True)
class GuidanceOutput:
    """One guidance step."""

    desired_course: float
    """c_d, rad from north clockwise, (-pi, pi]."""
    target: tuple[float, float]
    """The LOS target point S (north, east), m (shifted to port by `integral_correction`)."""
    point: PathPoint
    """P, the reference path point (its signed_distance is the cross-track error d)."""
    integral_correction: float
    """ILOS kappa * y_int, m (0 without integral action)."""


class LosGuidance:
    """LOS guidance from a `guidance` config: paper or nearest P, plain or integral LOS."""

    def __init__(self, lookahead: float, integral: bool = False, integral_gain: float = 0.4,
                 reference_point: str = "paper"):
        if reference_point not in ("paper", "nearest"):
            raise ValueError(f"reference_point must be paper or nearest, got {reference_point!r}")
        self.lookahead = float(lookahead)
        self.nearest = reference_point == "nearest"
        self.ilos = IntegralLOS(lookahead, integral_gain) if integral else None

    @classmethod
    def from_config(cls, cfg: GuidanceConfig) -> LosGuidance:
        """Build from the `guidance` config section."""
        return cls(cfg.lookahead_m, cfg.integral, cfg.integral_gain, cfg.reference_point)

    def update(self, path: Path, north: float, east: float, dt: float = 0.0) -> GuidanceOutput:
        """c_d, S and P for a vehicle at (north, east); `dt` (s) advances the ILOS integral."""
        p = path.nearest_point(north, east) if self.nearest else path.paper_point(north, east)
        if self.ilos is None:
            c_d, target, _ = desired_course(path, north, east, self.lookahead, p)
            return GuidanceOutput(c_d, target, p, 0.0)
        corr = self.ilos.update(p.signed_distance, dt)
        cos_t, sin_t = math.cos(p.tangent_course), math.sin(p.tangent_course)
        s_north = p.north + self.lookahead * cos_t + corr * sin_t
        s_east = p.east + self.lookahead * sin_t - corr * cos_t
        return GuidanceOutput(course_of(s_north - north, s_east - east), (s_north, s_east), p, corr)

    def reset(self) -> None:
        """Reset the ILOS integral (call at every episode start)."""
        if self.ilos is not None:
            self.ilos.reset()


def select_course(course_source: str, heading: float, velocity_north: float,
                  velocity_east: float, min_speed: float = 0.2) -> float:
    """The vehicle's c: course over ground (atan2 of the velocity) or heading, per the config.

    Falls back to the heading below `min_speed` m/s, where the velocity's direction is noise.
    """
    if course_source == "heading":
        return heading
    if velocity_north * velocity_north + velocity_east * velocity_east < min_speed * min_speed:
        return heading
    return course_of(velocity_north, velocity_east)
