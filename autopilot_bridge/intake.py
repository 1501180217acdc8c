"""Telemetry intake: vehicle messages -> EKF measurements, after plausibility checks.

Garbage never reaches the features: non-finite fields, impossible coordinates and time stamps far
ahead of the vehicle clock are refused and counted here; outliers and late data are the EKF's
job (gating, timestamps). Ground truth (SIM_STATE) is kept apart for evaluation only.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Any

from auv_sil.geodesy import GeodeticOrigin
from autopilot_bridge.estimator import NavigationEKF


@dataclass
class Truth:
    """Ground truth from SIM_STATE (evaluation only; a real vehicle has none)."""

    time_s: float
    north: float
    east: float
    heading: float
    velocity_north: float
    velocity_east: float


class TelemetryIntake:
    """Feeds ATTITUDE and position messages to the EKF; tracks the vehicle clock."""

    def __init__(self, ekf: NavigationEKF, origin: GeodeticOrigin, position_source: str,
                 max_time_skew_s: float):
        self.ekf, self.origin = ekf, origin
        self.position_type = "GLOBAL_POSITION_INT" if position_source == "global_position_int" else "LOCAL_POSITION_NED"
        self.max_time_skew_s = max_time_skew_s
        # Times are seconds since `epoch_ms` (the vehicle time of the last episode reset), computed
        # from integer milliseconds, so an episode's times are bit-identical whenever it runs.
        self.epoch_ms = 0
        self.vehicle_time_ms: int | None = None  # newest ATTITUDE time_boot_ms seen
        self.vehicle_time_s: float | None = None
        self.truth: Truth | None = None
        self.refused: collections.Counter[str] = collections.Counter()
        self.last_position_fix: tuple[float, float, float] | None = None  # (t, n, e) raw, for plots
        self.last_rudder_pwm: int | None = None
        self._jump_candidate_ms: int | None = None
        self._backwards_in_a_row = 0
        self.rebooted = False  # set when the vehicle's clock restarted; the bridge reconnects
        self.last_heading: float | None = None  # raw, for starting the EKF without a reset

    def reset_clock(self) -> None:
        """Forget the vehicle clock (a new connection: the vehicle may have rebooted)."""
        self._backwards_in_a_row = 0
        self.vehicle_time_ms = None
        self.vehicle_time_s = None
        self.epoch_ms = 0

    def start_epoch(self) -> None:
        """Measure time from now on (an episode starts); older messages become stale."""
        self.epoch_ms = self.vehicle_time_ms or 0
        self.vehicle_time_s = 0.0
        self.last_position_fix = None

    def _seconds(self, time_boot_ms: int) -> float:
        return (time_boot_ms - self.epoch_ms) / 1000.0

    def _confirmed_jump(self, time_boot_ms: int) -> bool:
        """A clock jump of more than JUMP_MS ahead is believed only when the next ATTITUDE lands
        there too (a real gap in the stream); one stray stamp would otherwise move the EKF's time
        ahead and make every following measurement stale."""
        if self.vehicle_time_ms is None or time_boot_ms <= self.vehicle_time_ms + self.JUMP_MS:
            self._jump_candidate_ms = None
            return True
        candidate, self._jump_candidate_ms = self._jump_candidate_ms, time_boot_ms
        if candidate is not None and 0 < time_boot_ms - candidate <= self.JUMP_MS:
            return True
        self.refused["time_jump_unconfirmed"] += 1
        return False

    JUMP_MS = 1000
    REBOOT_AFTER = 10  # ATTITUDE messages in a row from before our clock: the vehicle restarted

    def _plausible_time(self, time_s: float) -> bool:
        if self.vehicle_time_s is not None and time_s > self.vehicle_time_s + self.max_time_skew_s:
            self.refused["time_ahead"] += 1
            return False
        return True

    def feed(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "ATTITUDE":
            self._attitude(msg)
        elif kind == self.position_type:
            self._position(msg)
        elif kind == "SIM_STATE":
            self._truth(msg)
        elif kind == "SERVO_OUTPUT_RAW":
            self.last_rudder_pwm = msg.servo1_raw

    def _attitude(self, msg: Any) -> None:
        t = self._seconds(msg.time_boot_ms)
        if not (math.isfinite(msg.yaw) and math.isfinite(msg.yawspeed)) or abs(msg.yaw) > 7:
            self.refused["attitude_invalid"] += 1
            return
        if self.vehicle_time_ms is not None and msg.time_boot_ms + 1000 < self.vehicle_time_ms:
            self.refused["clock_went_back"] += 1  # a replayed old message, or a reboot:
            self._backwards_in_a_row += 1         # a whole stream from the past is a reboot
            if self._backwards_in_a_row >= self.REBOOT_AFTER:
                self.rebooted = True
                self.reset_clock()
            return
        self._backwards_in_a_row = 0
        if not self._plausible_time(t) or not self._confirmed_jump(msg.time_boot_ms):
            return
        if self.vehicle_time_ms is None or msg.time_boot_ms > self.vehicle_time_ms:
            self.vehicle_time_ms = msg.time_boot_ms
            self.vehicle_time_s = t
        self.last_heading = msg.yaw
        if self.ekf.initialized:
            self.ekf.update_heading(t, msg.yaw)
            self.ekf.update_yaw_rate(t, msg.yawspeed)

    def _position(self, msg: Any) -> None:
        t = self._seconds(msg.time_boot_ms)
        if msg.get_type() == "GLOBAL_POSITION_INT":
            if not (-90e7 <= msg.lat <= 90e7 and -180e7 <= msg.lon <= 180e7) or (msg.lat == 0 and msg.lon == 0):
                self.refused["position_invalid"] += 1
                return
            north, east = self.origin.from_degE7(msg.lat, msg.lon)
            vn, ve = msg.vx / 100.0, msg.vy / 100.0
        else:
            north, east, vn, ve = msg.x, msg.y, msg.vx, msg.vy
        if not all(math.isfinite(v) for v in (north, east, vn, ve)) or max(abs(vn), abs(ve)) > 20:
            self.refused["position_invalid"] += 1
            return
        if not self._plausible_time(t):
            return
        if self.vehicle_time_ms is not None and msg.time_boot_ms > self.vehicle_time_ms + self.JUMP_MS:
            self.refused["position_time_ahead"] += 1  # a fix cannot be newer than the attitude clock
            return
        if self.last_position_fix is not None and self.last_position_fix[0] == t:
            return  # the same fix re-sent at a higher stream rate
        self.last_position_fix = (t, north, east)
        if self.ekf.initialized:
            self.ekf.update_velocity(t, vn, ve)
            self.ekf.update_position(t, north, east)

    def _truth(self, msg: Any) -> None:
        if msg.lat_int == 0 and msg.lon_int == 0:
            return
        north, east = self.origin.from_degE7(msg.lat_int, msg.lon_int)
        self.truth = Truth(self.vehicle_time_s or 0.0, north, east, msg.yaw, msg.vn, msg.ve)
