"""The `estimator` section: noise model, gating and lag handling of the navigation EKF.

Measurement noise defaults match the `sensors` section's defaults (the simulator's truth); on a
real vehicle set them from the sensors' data sheets. Process noise is given as the intensity of a
continuous white noise, i.e. the 1-sigma growth of the quantity in one second (unit/sqrt(s)).
"""

from dataclasses import dataclass
from typing import Literal

from auv_sil.sections.validation import require


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of `autopilot_bridge.estimator.NavigationEKF` (see its module docstring)."""

    heading_noise_deg: float = 0.5
    """Heading (AHRS/compass) measurement noise, 1 sigma, deg."""
    yaw_rate_noise_deg_s: float = 0.05
    """Yaw-rate (gyro) measurement noise, 1 sigma, deg/s."""
    position_noise_m: float = 1.0
    """Position fix noise per axis (north, east), 1 sigma, m."""
    velocity_noise_m_s: float = 0.02
    """Over-ground velocity (DVL / GPS) noise per axis, 1 sigma, m/s."""

    position_process_noise_m: float = 0.05
    """Unmodelled position motion (sway, side slip in turns), m/sqrt(s)."""
    heading_process_noise_deg: float = 0.05
    """Unmodelled heading motion on top of the integrated yaw rate, deg/sqrt(s)."""
    yaw_acceleration_noise_deg_s2: float = 10.0
    """Yaw-rate random walk, deg/s per sqrt(s): how fast the rudder can change the turn rate."""
    surge_acceleration_noise_m_s2: float = 0.1
    """Surge-speed random walk, m/s per sqrt(s) (a torpedo holds its speed; turns slow it)."""
    current_process_noise_m_s: float = 0.002
    """Ocean-current random walk per axis, m/s per sqrt(s) (slowly varying current)."""
    current_time_constant_s: float = 0.0
    """Gauss-Markov correlation time of the current, s; 0: a pure random walk (no decay to 0)."""

    gate_probability: float = 0.997
    """Chi-square gate: a measurement whose Mahalanobis distance is beyond this quantile of its
    chi-square distribution (1 or 2 degrees of freedom) is rejected. 1: no gating."""
    reacquire_after: int = 10
    """After this many consecutive gated measurements of one kind, reset the states that kind
    observes to their initial uncertainty and apply the measurement (the filter had lost track,
    e.g. the vehicle was moved). 0: never."""
    max_lag_s: float = 2.0
    """Out-of-order window, s: a measurement up to this much older than the newest one is fused
    at its own timestamp (the filter replays from a snapshot); older ones are rejected as stale."""

    initial_position_std_m: float = 2.0
    """Initial position uncertainty per axis, 1 sigma, m."""
    initial_heading_std_deg: float = 5.0
    """Initial heading uncertainty, 1 sigma, deg."""
    initial_speed_std_m_s: float = 1.0
    """Initial surge-speed uncertainty, 1 sigma, m/s."""
    initial_yaw_rate_std_deg_s: float = 5.0
    """Initial yaw-rate uncertainty, 1 sigma, deg/s."""
    initial_current_std_m_s: float = 0.5
    """Initial ocean-current uncertainty per axis, 1 sigma, m/s."""
    tuning: Literal["auto", "as_configured"] = "auto"
    """auto: on our simulator the keys above as configured; on a real autopilot (ArduPilot, PX4)
    the keys of AUTOPILOT_TUNING replaced by its values, because there the telemetry is the
    autopilot's own filtered estimate and the vehicle may turn and accelerate far faster than a
    REMUS (SITL's motorboat: yaw rates of 200 deg/s); as_configured: the keys above everywhere."""

    def __post_init__(self) -> None:
        for key in ("heading_noise_deg", "yaw_rate_noise_deg_s", "position_noise_m",
                    "velocity_noise_m_s", "initial_position_std_m", "initial_heading_std_deg",
                    "initial_speed_std_m_s", "initial_yaw_rate_std_deg_s",
                    "initial_current_std_m_s"):
            value = getattr(self, key)
            require(0 < value < float("inf"), key, f"must be > 0 and finite, got {value}")
        for key in ("position_process_noise_m", "heading_process_noise_deg",
                    "yaw_acceleration_noise_deg_s2", "surge_acceleration_noise_m_s2",
                    "current_process_noise_m_s", "current_time_constant_s", "max_lag_s"):
            value = getattr(self, key)
            require(0 <= value < float("inf"), key, f"must be >= 0 and finite, got {value}")
        require(0 < self.gate_probability <= 1, "gate_probability",
                f"must be in (0, 1], got {self.gate_probability}")
        require(self.reacquire_after >= 0, "reacquire_after",
                f"must be >= 0, got {self.reacquire_after}")


AUTOPILOT_TUNING = {
    # Fitted on ArduRover motorboat and ArduSub SITL telemetry (README, "On a real ArduPilot
    # vehicle"): with these, < 1 % of headings and fixes were gated, where the REMUS values
    # gated 57 % of the boat's headings and 18 % of its fixes; a fix 20 m off is still rejected.
    "heading_noise_deg": 2.0,  # the autopilot's attitude estimate in waves
    "yaw_rate_noise_deg_s": 2.0,
    "velocity_noise_m_s": 0.3,  # GLOBAL_POSITION_INT velocity, side slip included
    "position_process_noise_m": 0.5,
    "yaw_acceleration_noise_deg_s2": 300.0,  # a boat reverses 100 deg/s turns in a fraction of a second
    "surge_acceleration_noise_m_s2": 2.0,
    "current_process_noise_m_s": 0.05,  # tide and wind drift change with heading
    # a fix the autopilot keeps reporting is its estimate (its own EKF moved, e.g. when it starts
    # using GPS): follow it after 3 gated fixes, not 10 s later
    "reacquire_after": 3,
}
"""Estimator keys for a real autopilot's telemetry (`tuning: auto`)."""
