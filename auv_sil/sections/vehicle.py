"""The `vehicle` section: which vehicle model, its rudder servo and propeller."""

from dataclasses import dataclass
from typing import Literal

from auv_sil.sections.validation import require


@dataclass(frozen=True)
class VehicleConfig:
    """REMUS 100-class AUV in the horizontal plane (surge, sway, yaw).

    The models and the rudder sign convention are documented in `vehicle_sim.dynamics`.
    """

    model: Literal["fossen", "prestero", "nomoto"] = "fossen"
    """fossen: Fossen's remus100 (default, ~20 m turning radius at 15 deg rudder); prestero:
    Prestero 2001 (~6 m, unstable in yaw on a straight run); nomoto: 1st-order yaw (U / (K delta))."""
    rudder_limit_deg: float = 20.0
    """Mechanical rudder limit, +-deg (Fossen's MATLAB remus100: 20 deg)."""
    rudder_time_constant_s: float = 0.1
    """First-order servo lag (Fossen: 0.1 s)."""
    rudder_rate_limit_deg_s: float = 40.0
    """Servo slew-rate limit, deg/s."""
    cruise_speed: float = 1.5
    """Speed through the water, m/s, that the propeller holds on a straight run."""
    propeller_cruise_rpm: float = 1500.0
    """Shaft speed that gives cruise_speed on a straight run (Prestero: 1500 rpm ~ 1.55 m/s).
    Used only when the shaft is driven (firmware in the loop: the throttle servo); the thrust
    then goes as n|n| (Prestero's X_prop = 1.57e-4 n|n|), scaled so this rpm gives the model's
    cruise thrust. Otherwise the propeller holds the cruise thrust constant."""
    propeller_max_rpm: float = 2000.0
    """Shaft speed at full throttle, rpm (ahead; the same astern)."""
    propeller_time_constant_s: float = 1.0
    """First-order shaft lag, s (Fossen's remus100: 1 s)."""
    nomoto_gain: float = 0.3
    """Nomoto K, 1/s: steady yaw rate per rad of rudder at cruise speed (nomoto model only).
    Fossen's model gives 0.38 at 5 deg, 0.28 at 15 deg rudder (1.5 m/s)."""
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
        require(self.propeller_cruise_rpm > 0, "propeller_cruise_rpm", "must be > 0")
        require(self.propeller_max_rpm >= self.propeller_cruise_rpm, "propeller_max_rpm",
                "must be >= propeller_cruise_rpm")
        require(self.propeller_time_constant_s >= 0, "propeller_time_constant_s", "must be >= 0")
        require(self.nomoto_gain > 0, "nomoto_gain", "must be > 0")
        require(self.nomoto_time_constant_s > 0, "nomoto_time_constant_s", "must be > 0")
        require(0 < self.integration_step_s <= 0.02, "integration_step_s", f"must be in (0, 0.02] s, got {self.integration_step_s}")
        require(self.depth_m >= 0, "depth_m", "must be >= 0")
