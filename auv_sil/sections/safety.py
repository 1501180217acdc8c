"""The `safety` section: limits the bridge enforces before anything reaches a vehicle."""

from dataclasses import dataclass

from auv_sil.sections.validation import require


@dataclass(frozen=True)
class SafetyConfig:
    """Nothing the learner asks can bypass these."""

    max_rudder_deg: float = 20.0
    """Largest rudder angle sent, deg."""
    max_rudder_rate_deg_s: float = 200.0
    """Largest change of the commanded angle per second, deg/s."""
    geofence_cross_track_m: float = 60.0
    """Leaving this distance from the path stops control and hands the vehicle back."""
    geofence_radius_m: float = 2000.0
    """Leaving this distance from the origin does the same."""

    stall_timeout_s: float = 10.0
    """Real time: a vehicle under thrust slower than 0.2 m/s over ground for this long (vehicle
    time) is reported as not moving, with the likely cause, and the command ends."""
    allow_unsafe_failsafe: bool = False
    """Drive a real vehicle whose parameters say it would keep moving when the learner dies
    (e.g. ArduRover with RC_OVERRIDE_TIME=-1 and FS_GCS_ENABLE=0). Off: refuse, saying which
    parameter to set."""

    def __post_init__(self) -> None:
        require(self.stall_timeout_s > 0, "stall_timeout_s", "must be > 0")
        require(0 < self.max_rudder_deg <= 45, "max_rudder_deg", f"must be in (0, 45], got {self.max_rudder_deg}")
        require(self.max_rudder_rate_deg_s > 0, "max_rudder_rate_deg_s", "must be > 0")
        require(self.geofence_cross_track_m > 0, "geofence_cross_track_m", "must be > 0")
        require(self.geofence_radius_m > 0, "geofence_radius_m", "must be > 0")
