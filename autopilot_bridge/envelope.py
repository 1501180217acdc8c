"""The safety envelope a learned policy flies in (`auv-sil fly`, `learn --eval`).

Each step, before the policy's rudder is used: is the telemetry fresh (the newest position fix
young enough in vehicle time; in real time, the step's telemetry not late on the wall clock), does
the autopilot's own estimator say it is healthy (EKF_STATUS_REPORT, where the vehicle sends it),
is |d| inside the corridor and the course error inside its bound? If not, LOS+PID takes the
rudder at once, the vehicle is told (STATUSTEXT, which an autopilot routes to its GCS), and the
takeover is counted by cause and logged. The policy gets the rudder back after `hold_s` of
vehicle time inside the envelope.
"""

from __future__ import annotations

import collections
import logging
import math
import time
from typing import Any, Callable

from auv_sil.mav import mavlink
from auv_sil.sections.envelope import EnvelopeConfig
from autopilot_bridge.controllers import LosPid

log = logging.getLogger("autopilot_bridge.envelope")

# EKF_STATUS_REPORT.flags (ardupilotmega.xml EKF_STATUS_FLAGS)
EKF_ATTITUDE, EKF_VELOCITY_HORIZ, EKF_POS_HORIZ_ABS = 1, 2, 16
EKF_CONST_POS_MODE, EKF_UNINITIALIZED, EKF_GPS_GLITCH = 128, 1024, 32768
EKF_NEEDED = EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_POS_HORIZ_ABS
EKF_BAD = EKF_CONST_POS_MODE | EKF_UNINITIALIZED | EKF_GPS_GLITCH

CAUSES = ("stale_telemetry", "estimator", "corridor", "course_error")


def estimator_problem(flags: int) -> str | None:
    """What an EKF_STATUS_REPORT's flags say is wrong, or None."""
    missing = [name for bit, name in ((EKF_ATTITUDE, "attitude"), (EKF_VELOCITY_HORIZ, "horizontal velocity"),
                                      (EKF_POS_HORIZ_ABS, "absolute position")) if not flags & bit]
    bad = [name for bit, name in ((EKF_CONST_POS_MODE, "constant-position mode"), (EKF_UNINITIALIZED, "uninitialised"),
                                  (EKF_GPS_GLITCH, "GPS glitch")) if flags & bit]
    if not missing and not bad:
        return None
    return ", ".join([f"no {m}" for m in missing] + bad)


class Envelope:
    """Chooses, each step, whether the policy or LOS+PID steers (see the module doc)."""

    def __init__(self, cfg: EnvelopeConfig, bridge: Any):
        self.cfg = cfg
        self.bridge = bridge
        g, safety = bridge.config.guidance, bridge.config.safety
        self.fallback = LosPid(g.pid_kp, g.pid_ki, g.pid_kd, math.radians(safety.max_rudder_deg))
        self.period_s = bridge.config.link.control_period_s
        self.takeovers: collections.Counter[str] = collections.Counter()
        self.fallback_steps = 0
        self.policy_steers = True
        self._inside_since: float | None = None
        self._last_step_wall: float | None = None
        self._ekf_flags: int | None = None
        self._ekf_heard: float | None = None  # wall clock of the last EKF_STATUS_REPORT
        bridge.link.listeners.append(self.feed)

    def feed(self, msg: Any) -> None:
        """A link listener: the vehicle's EKF_STATUS_REPORT (ArduPilot's dialect)."""
        if msg.get_type() == "EKF_STATUS_REPORT" and msg.get_srcSystem() == self.bridge.link.target_system:
            self._ekf_flags, self._ekf_heard = int(msg.flags), time.monotonic()

    def begin_episode(self) -> None:
        self.policy_steers, self._inside_since, self._last_step_wall = True, None, None
        self.fallback.reset()

    def violation(self, obs: Any) -> tuple[str, str] | None:
        """(cause, what) of the first envelope bound `obs` breaks, or None."""
        cfg = self.cfg
        now = time.monotonic()
        fix = self.bridge.intake.last_position_fix
        if fix is not None and obs.time_s - fix[0] > cfg.max_fix_age_s:
            return "stale_telemetry", f"position fix {obs.time_s - fix[0]:.1f} s old (> {cfg.max_fix_age_s:g})"
        if not self.bridge.lockstep and self._last_step_wall is not None \
                and now - self._last_step_wall > cfg.max_step_gap_s:
            return "stale_telemetry", f"telemetry {now - self._last_step_wall:.1f} s late (> {cfg.max_step_gap_s:g})"
        if cfg.require_healthy_estimator and self._ekf_heard is not None:
            if now - self._ekf_heard > cfg.estimator_report_timeout_s:
                return "estimator", f"no EKF_STATUS_REPORT for {now - self._ekf_heard:.1f} s"
            problem = estimator_problem(self._ekf_flags or 0)
            if problem:
                return "estimator", f"autopilot estimator: {problem}"
        if abs(obs.d) > cfg.corridor_m:
            return "corridor", f"|d| {abs(obs.d):.1f} m (> {cfg.corridor_m:g})"
        error_deg = abs(math.degrees(obs.course_error))
        if error_deg > cfg.course_error_deg:
            return "course_error", f"course error {error_deg:.0f} deg (> {cfg.course_error_deg:g})"
        return None

    def steer(self, obs: Any, policy: Callable[[Any], float]) -> float:
        """The rudder for this step: the policy's inside the envelope, else LOS+PID's."""
        broken = self.violation(obs)
        self._last_step_wall = time.monotonic()
        if broken is not None:
            self._inside_since = None
            if self.policy_steers:
                cause, what = broken
                self.policy_steers = False
                self.takeovers[cause] += 1
                self.fallback.reset()
                self._tell(f"auv-sil: LOS+PID takes over: {what}", mavlink.MAV_SEVERITY_WARNING)
        elif not self.policy_steers:
            if self._inside_since is None:
                self._inside_since = obs.time_s
            if obs.time_s - self._inside_since >= self.cfg.hold_s:
                self.policy_steers = True
                self._tell(f"auv-sil: policy steers again after {self.cfg.hold_s:g} s inside", mavlink.MAV_SEVERITY_INFO)
        if self.policy_steers:
            return policy(obs)
        self.fallback_steps += 1
        return self.fallback(obs, self.period_s)

    def _tell(self, text: str, severity: int) -> None:
        log.warning("%s", text)
        self.bridge.link.send(mavlink.MAVLink_statustext_message(severity, text[:50].encode()))

    def summary(self) -> dict[str, Any]:
        return {"takeovers": sum(self.takeovers.values()),
                "takeovers_by_cause": {c: self.takeovers[c] for c in CAUSES if self.takeovers[c]},
                "fallback_steps": self.fallback_steps}
