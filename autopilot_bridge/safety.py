"""Safety limits the bridge applies before anything is sent to a vehicle."""

from __future__ import annotations

import math

from auv_sil.sections.safety import SafetyConfig


class SafetyGuard:
    """Clamps rudder angle and rate; reports geofence breaches (cross-track, radius)."""

    def __init__(self, cfg: SafetyConfig):
        self.cfg = cfg
        self.max_angle_rad = math.radians(cfg.max_rudder_deg)
        self.max_rate_rad_s = math.radians(cfg.max_rudder_rate_deg_s)
        self.last_angle_rad = 0.0
        self.clamped = 0

    def limit(self, angle_rad: float, dt: float) -> float:
        """The angle actually sent: finite, within +-max, and within the rate limit from the last."""
        if not math.isfinite(angle_rad):
            angle_rad = 0.0
            self.clamped += 1
        limited = max(-self.max_angle_rad, min(self.max_angle_rad, angle_rad))
        max_change = self.max_rate_rad_s * max(dt, 0.0)
        limited = max(self.last_angle_rad - max_change, min(self.last_angle_rad + max_change, limited))
        if limited != angle_rad:
            self.clamped += 1
        self.last_angle_rad = limited
        return limited

    def reset(self) -> None:
        self.last_angle_rad = 0.0

    def breach(self, cross_track_m: float, north: float, east: float) -> str | None:
        """Why control must stop now, or None."""
        if not (math.isfinite(cross_track_m) and math.isfinite(north) and math.isfinite(east)):
            return "non-finite estimate"
        if abs(cross_track_m) > self.cfg.geofence_cross_track_m:
            return f"geofence: {abs(cross_track_m):.1f} m from the path (> {self.cfg.geofence_cross_track_m:g})"
        if math.hypot(north, east) > self.cfg.geofence_radius_m:
            return f"geofence: {math.hypot(north, east):.0f} m from the origin (> {self.cfg.geofence_radius_m:g})"
        return None
