"""The `envelope` section: when a learned policy may steer (`auv-sil fly`, `learn --eval`)."""

from dataclasses import dataclass

from auv_sil.sections.validation import require


@dataclass(frozen=True)
class EnvelopeConfig:
    """Outside this envelope LOS+PID takes the rudder at once; the policy gets it back after
    `hold_s` of vehicle time inside. Training never uses it (a learner must see its mistakes)."""

    enabled: bool = True
    """fly and learn --eval fly inside the envelope (false: the policy alone, as in training)."""
    corridor_m: float = 20.0
    """|d| above this: LOS+PID steers (the evaluation starts are 5-15 m off the path)."""
    course_error_deg: float = 90.0
    """|c_d - c| above this: LOS+PID steers (heading away from the line of sight)."""
    max_fix_age_s: float = 3.5
    """The newest position fix older than this (vehicle time): stale telemetry (fixes come at
    sensors.position_rate_hz, 1 Hz by default; a real GPS at 1-10 Hz)."""
    max_step_gap_s: float = 1.0
    """Real time: a control step that took longer than this (wall clock) to get its telemetry."""
    require_healthy_estimator: bool = True
    """An autopilot that sends EKF_STATUS_REPORT (ArduPilot) must report attitude, horizontal
    velocity and absolute horizontal position good, and no GPS glitch or constant-position mode."""
    estimator_report_timeout_s: float = 3.0
    """A vehicle that sent EKF_STATUS_REPORT and then stopped for this long (wall clock) counts
    as unhealthy."""
    hold_s: float = 3.0
    """Vehicle time inside the envelope before the policy steers again."""

    def __post_init__(self) -> None:
        require(self.corridor_m > 0, "corridor_m", f"must be > 0, got {self.corridor_m}")
        require(0 < self.course_error_deg <= 180, "course_error_deg", f"must be in (0, 180], got {self.course_error_deg}")
        for key in ("max_fix_age_s", "max_step_gap_s", "estimator_report_timeout_s"):
            require(getattr(self, key) > 0, key, f"must be > 0, got {getattr(self, key)}")
        require(self.hold_s >= 0, "hold_s", f"must be >= 0, got {self.hold_s}")
