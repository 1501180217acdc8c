"""MAVLink messages the vehicle emits, built from the world (what a real autopilot would send).

Noisy sensors go out as ATTITUDE (heading, yaw rate), GLOBAL_POSITION_INT and LOCAL_POSITION_NED
(the latest position fix, stamped with the time it was measured, with the DVL velocity); ground
truth goes out only in SIM_STATE, which is for evaluation.
"""

from __future__ import annotations

import math
import time
from typing import Callable

from auv_sil.geodesy import GeodeticOrigin
from auv_sil.mav import mavlink
from auv_sil.sections.sim import SimConfig
from vehicle_sim.world import World


def rudder_pwm(angle_rad: float, limit_rad: float, sim: SimConfig) -> int:
    """Servo PWM of a rudder angle (+ = starboard = above trim)."""
    fraction = max(-1.0, min(1.0, angle_rad / limit_rad))
    span = (sim.pwm_max - sim.pwm_trim) if fraction >= 0 else (sim.pwm_trim - sim.pwm_min)
    return round(sim.pwm_trim + fraction * span)


def pwm_to_normalised(pwm: int, sim: SimConfig) -> float:
    """Normalised rudder command (-1..1) of a steering PWM, clamped to the PWM range."""
    return pwm_fraction(pwm, sim.pwm_min, sim.pwm_trim, sim.pwm_max)


def pwm_fraction(pwm: int, pwm_min: int, pwm_trim: int, pwm_max: int) -> float:
    """-1..1 from a PWM: linear on each side of trim (trim -> 0, max -> +1), clamped to the range."""
    pwm = max(pwm_min, min(pwm_max, pwm))
    if pwm >= pwm_trim:
        return (pwm - pwm_trim) / (pwm_max - pwm_trim)
    return (pwm - pwm_trim) / (pwm_trim - pwm_min)


def _cdeg(angle_rad: float) -> int:
    """Heading in centidegrees 0..35999 (GLOBAL_POSITION_INT.hdg)."""
    return round(math.degrees(angle_rad) * 100) % 36000


class TelemetryBuilder:
    """Builds each streamed message of the vehicle from the world's current state."""

    def __init__(self, world: World, sim: SimConfig, origin: GeodeticOrigin):
        self.world, self.sim, self.origin = world, sim, origin
        self.last_fix = None  # the latest PositionFix, kept between fixes
        self.last_fix_velocity = (0.0, 0.0)
        self.last_fix_heading = 0.0  # heading measured with the fix: one message, one time
        self.builders: dict[int, Callable[[], object]] = {
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self.servo_output_raw,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            mavlink.MAVLINK_MSG_ID_SIM_STATE: self.sim_state,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self.gps_global_origin,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
        }
        self.error_counts = (0, 0, 0, 0)  # SYS_STATUS errors_count1..4, set by the endpoint

    def default_rates_hz(self) -> dict[int, float]:
        sim = self.sim
        return {
            mavlink.MAVLINK_MSG_ID_ATTITUDE: sim.attitude_hz,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: sim.global_position_hz,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: sim.local_position_hz,
            mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: sim.servo_output_hz,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: sim.sys_status_hz,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: sim.system_time_hz,
            mavlink.MAVLINK_MSG_ID_SIM_STATE: sim.sim_state_hz,
        }

    def note_step(self) -> None:
        """Remember a new position fix from the latest step (fixes arrive at the sensor rate)."""
        m = self.world.last.measurement
        if m.position_fix is not None:
            self.last_fix = m.position_fix
            self.last_fix_velocity = m.velocity_ned
            self.last_fix_heading = m.heading

    def _time_boot_ms(self) -> int:
        return round(self.world.time_s * 1000)

    def attitude(self):
        m = self.world.last.measurement
        return mavlink.MAVLink_attitude_message(self._time_boot_ms(), 0.0, 0.0, m.heading, 0.0, 0.0, m.yaw_rate)

    def global_position_int(self):
        fix = self.last_fix
        if fix is None:
            return None
        lat, lon = self.origin.to_degE7(fix.north, fix.east)
        depth = self.world.last.measurement.depth
        vn, ve = self.last_fix_velocity
        return mavlink.MAVLink_global_position_int_message(
            round(fix.time_s * 1000), lat, lon, round((self.origin.alt_m - depth) * 1000),
            round(-depth * 1000), round(vn * 100), round(ve * 100), 0,
            _cdeg(self.last_fix_heading),
        )

    def local_position_ned(self):
        fix = self.last_fix
        if fix is None:
            return None
        vn, ve = self.last_fix_velocity
        depth = self.world.last.measurement.depth
        return mavlink.MAVLink_local_position_ned_message(
            round(fix.time_s * 1000), fix.north, fix.east, depth, vn, ve, 0.0
        )

    def servo_output_raw(self):
        world = self.world
        pwm = [0] * 16
        pwm[self.sim.rudder_servo - 1] = rudder_pwm(
            world.vehicle.state.rudder_angle, world.rudder_limit_rad, self.sim
        )
        return mavlink.MAVLink_servo_output_raw_message(
            round(world.time_s * 1e6) & 0xFFFFFFFF, 0, *pwm
        )

    def sys_status(self):
        present = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
                   | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER)
        e1, e2, e3, e4 = self.error_counts
        return mavlink.MAVLink_sys_status_message(
            present, present, present, 0, 16000, -1, -1, 0, 0, e1, e2, e3, e4
        )

    def system_time(self):
        return mavlink.MAVLink_system_time_message(int(time.time() * 1e6), self._time_boot_ms())

    def sim_state(self):
        s = self.world.vehicle.state
        lat_e7, lon_e7 = self.origin.to_degE7(s.north, s.east)
        vn, ve = self.world.vehicle.velocity_ned
        half = s.heading / 2
        return mavlink.MAVLink_sim_state_message(
            math.cos(half), 0.0, 0.0, math.sin(half), 0.0, 0.0, s.heading,
            0.0, 0.0, 0.0, 0.0, 0.0, s.yaw_rate,
            lat_e7 * 1e-7, lon_e7 * 1e-7, self.origin.alt_m - self.world.depth_m,
            0.0, 0.0, vn, ve, 0.0, lat_e7, lon_e7,
        )

    def home_position(self):
        lat, lon = self.origin.to_degE7(0.0, 0.0)
        return mavlink.MAVLink_home_position_message(
            lat, lon, round(self.origin.alt_m * 1000), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
            self._time_boot_ms() * 1000,
        )

    def gps_global_origin(self):
        lat, lon = self.origin.to_degE7(0.0, 0.0)
        return mavlink.MAVLink_gps_global_origin_message(
            lat, lon, round(self.origin.alt_m * 1000), self._time_boot_ms() * 1000
        )

    def autopilot_version(self):
        caps = mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        return mavlink.MAVLink_autopilot_version_message(
            caps, 0x00010000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1, [0] * 18
        )
