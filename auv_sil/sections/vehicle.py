"""The `vehicle` section: which vehicle model, its rudder servo and propeller."""

from dataclasses import dataclass
from typing import Literal

from auv_sil.config import require


@dataclass(frozen=True)
class VehicleConfig:
    """REMUS 100-class AUV in the horizontal plane (surge, sway, yaw).

    Sign convention (all models): a positive rudder angle turns the vehicle to starboard, i.e.
    makes the heading (from north, clockwise) increase. Prestero's published coefficients turn
    to port for a positive angle; vehicle_sim flips his rudder sign so all models agree.
    """

    model: Literal["fossen", "prestero", "nomoto"] = "fossen"
    """fossen: Fossen's remus100 (default); prestero: Prestero 2001; nomoto: 1st-order yaw."""
    rudder_limit_deg: float = 20.0
    """Mechanical rudder limit, +-deg (Fossen's MATLAB remus100: 20 deg)."""
    rudder_time_constant_s: float = 0.1
    """First-order servo lag (Fossen: 0.1 s)."""
    rudder_rate_limit_deg_s: float = 40.0
    """Servo slew-rate limit, deg/s."""
    cruise_speed: float = 1.5
    """Surge speed, m/s, that the propeller holds on a straight run."""
    nomoto_gain: float = 0.3
    """Nomoto K, 1/s: steady yaw rate per rad of rudder at cruise speed (nomoto model only)."""
    nomoto_time_constant_s: float = 0.7
    """Nomoto T, s (nomoto model only)."""
    integration_step_s: float = 0.01
    """Fixed internal integration step, s (independent of the control period)."""
    depth_m: float = 2.0
    """Constant operating depth, m (the model is planar)."""

    def __post_init__(self) -> None:
        require(0 < self.rudder_limit_deg <= 45, "rudder_limit_deg", f"must be in (0, 45], got {self.rudder_limit_deg}")
        require(self.rudder_time_constant_s >= 0, "rudder_time_constant_s", "must be >= 0")
        require(self.rudder_rate_limit_deg_s > 0, "rudder_rate_limit_deg_s", "must be > 0")
        require(0 < self.cruise_speed <= 3.0, "cruise_speed", f"must be in (0, 3] m/s, got {self.cruise_speed}")
        require(self.nomoto_gain > 0, "nomoto_gain", "must be > 0")
        require(self.nomoto_time_constant_s > 0, "nomoto_time_constant_s", "must be > 0")
        require(0 < self.integration_step_s <= 0.02, "integration_step_s", f"must be in (0, 0.02] s, got {self.integration_step_s}")
        require(self.depth_m >= 0, "depth_m", "must be >= 0")
