"""The `guidance` section: line-of-sight guidance (the paper's desired course c_d)."""

import math
from dataclasses import dataclass
from typing import Literal

from auv_sil.sections.validation import require


@dataclass(frozen=True)
class GuidanceConfig:
    """LOS guidance: c_d points from the vehicle to S = P + L * t_hat (paper; Fossen's LOS)."""

    lookahead_m: float = 10.0
    """The paper's L (Fossen's Delta): distance from P to the target point S along the tangent, m.
    Shorter converges harder and oscillates more; 5-20 m is typical."""
    integral: bool = False
    """Integral LOS (Fossen's ILOS): integrates the cross-track error so the vehicle crabs into a
    steady current instead of settling at an offset. Off reproduces the paper."""
    integral_gain: float = 0.4
    """ILOS gain kappa (the correction is kappa * y_int metres). Linearised about the path the
    damping ratio is sqrt(U / (4 kappa)) for speed U, whatever L: 0.4 is about critically
    damped at 1.5 m/s; smaller is slower and smoother."""
    course_source: Literal["course_over_ground", "heading"] = "course_over_ground"
    """What `c` is compared with c_d. course_over_ground (atan2 of the velocity) is the default
    because LOS laws steer the course: in a current the heading differs from the direction of
    motion by the crab angle, so comparing c_d with the heading leaves a steady cross-track
    offset. heading: use the compass heading (the paper in still water; both agree there)."""
    min_speed_for_course_m_s: float = 0.2
    """Below this speed over ground the course is noise; the heading is used instead."""
    reference_point: Literal["paper", "nearest"] = "paper"
    """P for d and c_d: paper = the path point at the vehicle's along-axis coordinate (the
    paper's definition); nearest = the true nearest point (the same for lines and polylines)."""
    extended_state: bool | None = None
    """Add yaw rate (rad/s) and rudder angle (rad) to the paper's RL state. The paper's {d, c}
    is not Markov for a vehicle with yaw inertia and a rudder servo: the same {d, c} calls for a
    different rudder depending on how fast the vehicle already turns. None: from agent.preset
    (paper: false, improved: true; filled in by the config loader)."""
    pid_kp: float = 1.0
    pid_ki: float = 0.0
    pid_kd: float = 0.6
    """LOS+PID baseline (`auv-sil follow`): rudder = kp*(c_d - c) + ki*integral - kd*yaw_rate (rad, s)."""

    def __post_init__(self) -> None:
        require(math.isfinite(self.lookahead_m) and self.lookahead_m > 0, "lookahead_m",
                f"must be > 0, got {self.lookahead_m}")
        require(math.isfinite(self.integral_gain) and self.integral_gain >= 0, "integral_gain",
                f"must be >= 0, got {self.integral_gain}")
        require(self.min_speed_for_course_m_s >= 0, "min_speed_for_course_m_s", "must be >= 0")
