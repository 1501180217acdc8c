"""The bridge: one vehicle link -> estimated state -> path-following features and reward, and a
rudder angle -> the messages the vehicle takes, inside the safety limits.

The data path: link (MAVLink) -> intake (plausibility) -> EKF -> path + LOS guidance -> RL state
and reward (`Observation`); angle -> safety -> profile -> link. In lockstep each `step()` advances
the simulator exactly one control period; in real time it waits one control period of vehicle time.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import random
import time

import numpy as np

from auv_sil.config import ConfigError
from auv_sil.geodesy import GeodeticOrigin
from auv_sil.mav import mavlink
from auv_sil.sections.estimator import AUTOPILOT_TUNING
from auv_sil.tlog import TlogWriter
from autopilot_bridge.estimator import NavigationEKF
from autopilot_bridge.features import state_and_reward
from autopilot_bridge.geometry import wrap_angle
from autopilot_bridge.guidance import LosGuidance, select_course
from autopilot_bridge.intake import TelemetryIntake
from autopilot_bridge.observation import Observation  # noqa: F401 (re-exported: the bridge's product)
from autopilot_bridge.autopilot import Readiness, suggested_profile, take_control
from autopilot_bridge.controllers import LosPid
from autopilot_bridge.link import LinkError, VehicleLink, VehicleRefused, result_name
from autopilot_bridge.paths import Path, make_path
from autopilot_bridge.profiles import PROFILES, make_profile
from autopilot_bridge.safety import SafetyGuard


log = logging.getLogger("autopilot_bridge.bridge")


class Bridge:
    """Companion-computer view of one vehicle for path following."""

    def __init__(self, config, master: str | None = None, tlog_path: str | None = None,
                 path: Path | None = None):
        self.config = config
        self.link = VehicleLink(config.link, master, TlogWriter(tlog_path),
                                dialect=PROFILES[config.profile.name].dialect)
        self.ekf = NavigationEKF(config.estimator)
        self.origin = GeodeticOrigin(config.link.origin_lat_deg, config.link.origin_lon_deg,
                                     config.link.origin_alt_m)
        self.intake = TelemetryIntake(self.ekf, self.origin, config.link.position_source,
                                      config.link.max_time_skew_s)
        self.link.listeners.append(self._on_message)
        self.path = path or make_path(config.path)
        self.guidance = LosGuidance.from_config(config.guidance)
        self.safety = SafetyGuard(config.safety)
        self.profile = make_profile(config.profile, self.link)
        self.lockstep = False
        self.real_vehicle = config.episode.reset == "los"  # no SIM_RESET: episodes drive back
        self.readiness = Readiness()
        self.vehicle_setup: dict | None = None  # what take_control found (ArduPilot vehicles)
        self._armed_by_us = False
        self._slow_since: float | None = None  # vehicle time since when it is too slow under thrust
        self.rudder_rad = 0.0
        self._last_command_time: float | None = None  # vehicle time of the last rudder command
        # Reset ids must differ from a previous session's, or the simulator takes a reset as a repeat.
        self.reset_count = random.randrange(1, 1 << 22)
        self.last: Observation | None = None

    def _on_message(self, msg) -> None:
        if msg.get_type() == "GPS_GLOBAL_ORIGIN":
            self.origin = GeodeticOrigin(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude / 1000)
            self.intake.origin = self.origin
        self.readiness.feed(msg)
        self.intake.feed(msg)

    # ----------------------------------------------------------------- session
    def connect(self, arm: bool = True) -> None:
        """Wait for the vehicle, learn its clock mode, request streams and the origin, arm.

        An ArduPilot vehicle is brought under control as autopilot.take_control says (its
        parameters, mode, readiness, then arming); its episodes reset by driving back."""
        self.link.wait_vehicle()
        ardupilot = self.link.vehicle_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        suggested = suggested_profile(self.link)
        if suggested and suggested != self.config.profile.name and (ardupilot or self.config.profile.name == "sim"):
            raise ConfigError("profile.name", None,
                              f"{self.config.profile.name!r} does not drive this vehicle (autopilot "
                              f"{self.link.vehicle_autopilot}, MAV_TYPE {self.link.vehicle_type}): "
                              f"use --set profile.name={suggested}")
        self.intake.reset_clock()
        self.intake.rebooted = False
        ack = self.link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, [mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN])
        if ack.result == mavlink.MAV_RESULT_ACCEPTED:
            self.link.poll(0.2)
        step_ack = self.link.command(mavlink.MAV_CMD_USER_1, [-1.0, math.nan])
        self.lockstep = step_ack.result == mavlink.MAV_RESULT_DENIED
        self.link.frame = step_ack.result_param2
        readiness_streams = ((mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1.0),
                             (mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, self.config.link.attitude_hz))
        self.link.request_streams(readiness_streams if ardupilot else ())
        if ardupilot or self.link.vehicle_autopilot == mavlink.MAV_AUTOPILOT_PX4:
            self._become_real_vehicle()
        if ardupilot:
            if arm:
                self.vehicle_setup = take_control(
                    self.link, self.profile, self.readiness, self.config.link.ready_timeout_s,
                    self.config.safety.allow_unsafe_failsafe)
                self._armed_by_us = True
        elif arm:
            self.link.arm(True)

    def close(self) -> None:
        """Neutral outputs, control handed back, and a vehicle we armed disarmed: on every exit."""
        try:
            self.profile.release()
            if self._armed_by_us and self.link.link_up:
                self._armed_by_us = False
                try:
                    self.link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0.0], retries=3)
                except LinkError:
                    pass  # it is going: the vehicle's own failsafe disarms it
        finally:
            self.link.close()

    def _become_real_vehicle(self) -> None:
        """A real autopilot: episodes drive back to the start, and the estimator takes the
        autopilot tuning (estimator.tuning: auto) before it is first started."""
        self.real_vehicle = True
        cfg = self.config.estimator
        if cfg.tuning == "auto" and self.ekf.cfg == cfg and not self.ekf.initialized:  # not yet retuned
            self.ekf = NavigationEKF(dataclasses.replace(cfg, **AUTOPILOT_TUNING))
            self.intake.ekf = self.ekf
            log.info("estimator: autopilot tuning (%s)", ", ".join(f"{k}={v:g}" for k, v in AUTOPILOT_TUNING.items()))

    def estimator_summary(self) -> dict[str, float]:
        """The EKF's non-zero counters, and the share of headings and fixes it gated (%)."""
        counters: dict[str, float] = {k: v for k, v in sorted(self.ekf.counters.items()) if v}
        for kind in ("heading", "position"):
            fused = sum(self.ekf.counters[f"{kind}_{r}"] for r in ("accepted", "reacquired", "gated"))
            if fused:
                counters[f"{kind}_gated_pct"] = round(100.0 * self.ekf.counters[f"{kind}_gated"] / fused, 2)
        return counters

    # ----------------------------------------------------------------- episodes
    def begin_episode(self, north: float, east: float, heading: float, speed: float,
                      noise_seed: int = 0) -> Observation:
        """Place the simulated vehicle, restart the estimator there, return the first observation.

        noise_seed > 0 restarts the simulator's noise streams from it (exact resume). With
        `episode.reset: los` (a real vehicle: no reset exists) the vehicle is driven back to the
        start by LOS guidance instead, and the estimator keeps running."""
        if self.real_vehicle:
            return self.return_to_start(north, east, heading)
        self.reset_count += 1
        ack = self.link.command(mavlink.MAV_CMD_USER_2, [north, east, math.degrees(heading), speed,
                                                         float(self.reset_count), 0.0 if self.lockstep else 1.0,
                                                         float(noise_seed)])
        if ack.result == mavlink.MAV_RESULT_UNSUPPORTED and not self.lockstep:
            # not our simulator (a lockstep vehicle is, whatever a stray ack says): a real vehicle
            log.warning("the vehicle does not take SIM_RESET: a real vehicle; episodes start by "
                        "driving back to the start")
            self._become_real_vehicle()
            return self.return_to_start(north, east, heading)
        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
            raise LinkError(f"SIM_RESET refused by the simulator ({result_name(ack.result)})")
        if not self.lockstep:
            self.link.poll(0.05)
        self.intake.start_epoch()
        t = 0.0
        self.ekf.initialize(t, north, east, heading, speed)
        self.guidance.reset()
        self.safety.reset()
        self.rudder_rad = 0.0
        self._last_command_time = None
        self.last = None
        return self.observe(t)

    APPROACH_M = 60.0
    """Length of the approach line that ends at the start pose: the REMUS turns on a ~15 m radius,
    so after the U-turn it needs most of this to settle onto the line (20 m left it up to 10 m
    off: episodes through the firmware began at |d| 20 m where the simulator's reset gives 10)."""
    START_LATERAL_M = 2.0
    START_HEADING_DEG = 15.0
    """How close to the start pose an episode may begin: off the approach line by no more than this,
    heading within this of the start heading; else around again."""
    RETURN_MAX_S = 900.0  # vehicle time allowed to get back to the start

    def return_to_start(self, north: float, east: float, heading: float) -> Observation:
        """Steer with LOS+PID from where the vehicle is to a point APPROACH_M behind the start,
        then along the approach line through the start pose, until past the start; around again
        (to the point behind, then the line) until the vehicle passes the start on the pose."""
        from autopilot_bridge.paths import StraightLine

        if not self.ekf.initialized:
            self.initialize_from_telemetry()
        obs = self.observe(self.intake.vehicle_time_s or 0.0)
        behind = (north - self.APPROACH_M * math.cos(heading), east - self.APPROACH_M * math.sin(heading))
        g = self.config.guidance
        controller = LosPid(g.pid_kp, g.pid_ki, g.pid_kd, math.radians(self.config.safety.max_rudder_deg))
        mission = self.path
        start = obs.time_s
        try:
            while True:
                # two legs, each a line that starts where its leg starts (a polyline's extended end
                # legs would count a vehicle already beyond the start as finished)
                for leg_end in (behind, (north, east)):
                    here = (obs.estimate.north, obs.estimate.east)
                    if math.dist(here, leg_end) < 1.0:
                        continue
                    course = math.atan2(leg_end[1] - here[1], leg_end[0] - here[0])
                    self.path = StraightLine(here[0], here[1], course, math.dist(here, leg_end))
                    self.guidance.reset()
                    while not self.path.is_finished(obs.estimate.north, obs.estimate.east):
                        if obs.time_s - start > self.RETURN_MAX_S:
                            raise VehicleRefused(
                                f"return to start: not back within {self.RETURN_MAX_S:g} s of vehicle time "
                                f"({math.dist((obs.estimate.north, obs.estimate.east), leg_end):.0f} m to go)")
                        obs = self.step(controller(obs, self.config.link.control_period_s))
                est = obs.estimate
                lateral = -(est.north - north) * math.sin(heading) + (est.east - east) * math.cos(heading)
                heading_error = math.degrees(wrap_angle(est.heading - heading))
                if abs(lateral) <= self.START_LATERAL_M and abs(heading_error) <= self.START_HEADING_DEG:
                    break
                log.info("return to start: passed the start %.1f m off the approach line, heading %.0f deg off: "
                         "around again", lateral, heading_error)
        finally:
            self.path = mission
            self.guidance.reset()
        return self.observe(obs.time_s)

    def initialize_from_telemetry(self, timeout_s: float = 30.0) -> None:
        """Start the estimator from the vehicle's own position fix and heading (no reset exists)."""
        import time as wall

        deadline = wall.monotonic() + timeout_s
        while self.intake.last_position_fix is None or self.intake.last_heading is None:
            if wall.monotonic() > deadline:
                raise LinkError(f"no position fix and heading within {timeout_s:g}s")
            self.link.poll(0.1)
        t, n, e = self.intake.last_position_fix
        self.ekf.initialize(t, n, e, self.intake.last_heading, 0.0)

    # ----------------------------------------------------------------- control
    def step(self, rudder_rad: float) -> Observation:
        """Send a rudder angle (after the safety limits) and return the next observation.

        The rate limit uses the vehicle time that really passed since the last command (in real
        time, commands queued behind late telemetry must not add up to a jump)."""
        period = self.config.link.control_period_s
        start = self.intake.vehicle_time_s or 0.0
        elapsed = period if self.lockstep or self._last_command_time is None else max(0.0, start - self._last_command_time)
        self.rudder_rad = self.safety.limit(rudder_rad, elapsed)
        self._last_command_time = start
        if self.lockstep:
            self.link.step(self.profile.normalised(self.rudder_rad))
        else:
            self.profile.command(self.rudder_rad)
            waited_since = time.monotonic()
            while (self.intake.vehicle_time_s or 0.0) < start + period - 1e-6:
                self.link.poll(0.02)
                self.profile.keepalive()
                if not self.link.link_up:
                    raise LinkError("link lost while waiting for telemetry")
                if self.intake.rebooted:
                    raise LinkError("the vehicle's clock restarted (a reboot?)")
                if time.monotonic() - waited_since > self.config.link.heartbeat_timeout_s:
                    raise LinkError("vehicle time stopped: no ATTITUDE for "
                                    f"{self.config.link.heartbeat_timeout_s:g}s although the link is up")
        obs = self.observe(self.intake.vehicle_time_s or start, period)
        if not self.lockstep:
            self._check_obeys(obs)
        return obs

    MIN_SPEED_M_S = 0.2  # slower than this under thrust counts as not moving

    def _check_obeys(self, obs: Observation) -> None:
        """No silent waits: a vehicle we armed that disarms, or one that does not move under
        thrust for `safety.stall_timeout_s` of vehicle time, is reported with the likely cause."""
        if self._armed_by_us and self.link.vehicle_armed is False:
            said = self.link.texts_since(time.monotonic() - 10.0)
            why = [t for t in said if "arm" in t.lower() or "failsafe" in t.lower()] or said
            raise VehicleRefused(f"{self.profile.autopilot} disarmed itself" + (f": {why[-1]}" if why else ""))
        if self.profile.thrust <= 0 or obs.estimate.speed_over_ground >= self.MIN_SPEED_M_S:
            self._slow_since = None
            return
        if self._slow_since is None:
            self._slow_since = obs.time_s
        elif obs.time_s - self._slow_since > self.config.safety.stall_timeout_s:
            wanted = self.profile.mode
            mode = wanted[1] if wanted and wanted[0] == self.link.vehicle_mode else f"custom mode {self.link.vehicle_mode}"
            raise VehicleRefused(
                f"{self.profile.autopilot} does not move: thrust {self.profile.thrust:.2f} commanded for "
                f"{obs.time_s - self._slow_since:.0f} s, speed over ground {obs.estimate.speed_over_ground:.2f} m/s "
                f"(heartbeat: {'armed' if self.link.vehicle_armed else 'disarmed'}, {mode}); likely: it "
                f"ignores our override (mode, MAV_GCS_SYSID) or profile.thrust is too low"
                + self.link.reason_since(time.monotonic() - 10.0))

    def stop_control(self, why: str) -> None:
        """Safety stop: centre the rudder and hand control back."""
        self.rudder_rad = 0.0
        if self.lockstep:
            return
        self.profile.command(0.0)
        self.profile.release()

    def observe(self, time_s: float, dt: float = 0.0) -> Observation:
        est = self.ekf.estimate(time_s)
        cfg = self.config
        vn = est.speed_over_ground * math.cos(est.course_over_ground)
        ve = est.speed_over_ground * math.sin(est.course_over_ground)
        course = select_course(cfg.guidance.course_source, est.heading, vn, ve,
                               cfg.guidance.min_speed_for_course_m_s)
        out = self.guidance.update(self.path, est.north, est.east, dt)
        state, reward = state_and_reward(
            cfg.path.task, self.path, out.point, out.desired_course, course,
            extended=cfg.guidance.extended_state, yaw_rate=est.yaw_rate, rudder=self.rudder_rad)
        nearest = self.path.nearest_point(est.north, est.east)
        truth = self.intake.truth
        truth_xte = self.path.nearest_point(truth.north, truth.east).signed_distance if truth else None
        obs = Observation(
            time_s=time_s, state=state, reward=reward, d=out.point.signed_distance,
            cross_track=nearest.signed_distance, course=course, desired_course=out.desired_course,
            course_error=wrap_angle(out.desired_course - course), target=out.target,
            point=(out.point.north, out.point.east), estimate=est, truth=truth,
            truth_cross_track=truth_xte, finished=self.path.is_finished(est.north, est.east),
            breach=self.safety.breach(nearest.signed_distance, est.north, est.east))
        self.last = obs
        return obs
