"""Bring a real autopilot under the companion computer's control, as a companion should.

The sequence (each step bounded, with progress on stderr, and each refusal reported in the
vehicle's own words, its STATUSTEXT):

1. Read the parameters that decide how the vehicle takes our commands (the profile names them:
   RC ranges, RC_OVERRIDE_TIME, MAV_GCS_SYSID, failsafes) and use them: the PWM mapping from the
   vehicle's own ranges; a refusal when the vehicle ignores our system id; a loud warning, or a
   refusal unless `safety.allow_unsafe_failsafe`, when losing the learner would leave it moving.
2. Put it in the mode the profile needs (Rover MANUAL; Sub STABILIZE), confirmed by its
   heartbeat.
3. Wait until it is ready: an EKF origin (GPS_GLOBAL_ORIGIN), a position fix, its own EKF
   using an absolute position (EKF_STATUS_REPORT; ArduSub arms before it uses GPS, and its
   position then jumps), and SYS_STATUS saying its pre-arm checks pass; outputs neutral meanwhile
   (Rover refuses to arm while RC3 is not neutral).
4. Arm, confirmed by its heartbeat; a refusal is retried while the vehicle is still getting ready,
   up to `link.ready_timeout_s`, then reported with the vehicle's last reason.
"""

from __future__ import annotations

import logging
import time
from typing import Any, Callable

from auv_sil.mav import mavlink
from autopilot_bridge.link import LinkError, VehicleLink, VehicleRefused
from autopilot_bridge.profiles import SAFE, UNSAFE, OutputProfile, gcs_sysid

log = logging.getLogger("autopilot_bridge.autopilot")

PREARM_OK = mavlink.MAV_SYS_STATUS_PREARM_CHECK
EKF_POS_HORIZ_ABS = 16  # ardupilotmega EKF_STATUS_FLAGS: absolute horizontal position good
EKF_CONST_POS_MODE = 128  # ... not using any position source (holding a constant position)
PROGRESS_EVERY_S = 5.0
ARDUPILOT_TYPES = {mavlink.MAV_TYPE_GROUND_ROVER: "ardupilot-rover", mavlink.MAV_TYPE_SURFACE_BOAT: "ardupilot-rover",
                   mavlink.MAV_TYPE_SUBMARINE: "ardusub"}


def suggested_profile(link: VehicleLink) -> str | None:
    """The profile a vehicle's heartbeat calls for, when it is one we know."""
    if link.vehicle_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT_TYPES.get(link.vehicle_type)
    if link.vehicle_autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return "px4"
    return None


class Readiness:
    """What the vehicle has told about being ready (fed every message by the bridge)."""

    def __init__(self) -> None:
        self.origin = False
        self.position = False
        self.prearm_reported: bool | None = None  # None: no SYS_STATUS with the pre-arm bit yet
        self.ekf_position: bool | None = None  # None: no EKF_STATUS_REPORT (not ArduPilot)

    def feed(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "GPS_GLOBAL_ORIGIN":
            self.origin = True
        elif kind == "GLOBAL_POSITION_INT" and (msg.lat or msg.lon):
            self.position = True
        elif kind == "SYS_STATUS" and msg.onboard_control_sensors_present & PREARM_OK:
            self.prearm_reported = bool(msg.onboard_control_sensors_health & PREARM_OK)
        elif kind == "EKF_STATUS_REPORT":
            self.ekf_position = bool(msg.flags & EKF_POS_HORIZ_ABS) and not msg.flags & EKF_CONST_POS_MODE

    def missing(self) -> str | None:
        """What the vehicle still lacks before it can be armed, or None."""
        if not self.origin:
            return "no EKF origin yet (GPS_GLOBAL_ORIGIN)"
        if not self.position:
            return "no position fix yet (GLOBAL_POSITION_INT)"
        if self.ekf_position is False:
            return "its EKF has no absolute position yet (EKF_STATUS_REPORT)"
        if self.prearm_reported is False:
            return "pre-arm checks failing"
        return None


def take_control(link: VehicleLink, profile: OutputProfile, readiness: Readiness,
                 timeout_s: float, allow_unsafe_failsafe: bool) -> dict[str, Any]:
    """Steps 1-4 of the module doc; returns what was found (parameters, failsafe, timings).
    Raises VehicleRefused (one line, the vehicle's reason) when the vehicle will not obey."""
    started = time.monotonic()
    deadline = started + timeout_s
    params = link.read_parameters(profile.parameter_names())
    check_parameters(link, profile, params)
    verdict, failsafe = profile.failsafe(params)
    if verdict == UNSAFE and not allow_unsafe_failsafe:
        raise VehicleRefused(f"refusing to drive {profile.autopilot}: {failsafe}")
    if failsafe:
        (log.info if verdict == SAFE else log.warning)("if the learner dies: %s", failsafe)
    profile.neutral()
    set_mode(link, profile, deadline)
    arm_when_ready(link, profile, readiness, deadline, started)
    profile.engage()
    return {"autopilot": profile.autopilot, "parameters": params, "if_learner_dies": failsafe,
            "ready_after_s": round(time.monotonic() - started, 1)}


def check_parameters(link: VehicleLink, profile: OutputProfile, params: dict[str, float]) -> None:
    names = profile.parameter_names()
    if not names:
        return
    if not params:
        raise VehicleRefused(f"{profile.autopilot} answered none of {len(names)} parameter requests "
                             f"(PARAM_REQUEST_READ {names[0]}, ...): is it an ArduPilot vehicle? "
                             f"(profile.name={profile.cfg.name})")
    sysid = gcs_sysid(params)
    if sysid is not None and sysid != link.cfg.system_id:
        name = "MAV_GCS_SYSID" if "MAV_GCS_SYSID" in params else "SYSID_MYGCS"
        raise VehicleRefused(f"{profile.autopilot} takes RC override and MANUAL_CONTROL only from system "
                             f"{name}={sysid}, and we are system {link.cfg.system_id}: set "
                             f"--set link.system_id={sysid}, or {name}={link.cfg.system_id} on the vehicle")
    try:
        profile.adopt(params)
    except ValueError as err:
        raise VehicleRefused(f"{profile.autopilot}: {err}") from None
    log.info("%s: steering %s, throttle %s, thrust %.2f", profile.autopilot, profile.steering,
             profile.throttle, profile.cruise_thrust)


def set_mode(link: VehicleLink, profile: OutputProfile, deadline: float) -> None:
    """Put the vehicle in a mode the profile needs, confirmed by its heartbeat."""
    if profile.mode is None or link.vehicle_mode == profile.mode[0]:
        return
    mode, name = profile.mode
    log.info("%s is in mode %s: switching to %s", profile.autopilot, link.vehicle_mode, name)
    since = time.monotonic()
    ack = link.command(mavlink.MAV_CMD_DO_SET_MODE, [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode])
    if ack.result != mavlink.MAV_RESULT_ACCEPTED:
        link.poll(0.2)
        raise VehicleRefused(f"{profile.autopilot} refused mode {name} (custom mode {mode})"
                             + link.reason_since(since))
    if not _hold_until(link, profile, lambda: link.vehicle_mode == mode, min(deadline, since + 5.0)):
        raise VehicleRefused(f"{profile.autopilot} accepted mode {name} but its heartbeat still says "
                             f"custom mode {link.vehicle_mode}" + link.reason_since(since))


def arm_when_ready(link: VehicleLink, profile: OutputProfile, readiness: Readiness,
                   deadline: float, started: float) -> None:
    """Wait until the vehicle is ready, arm it, confirm by its heartbeat (module doc, 3-4)."""
    next_origin_request = 0.0
    next_progress = started + PROGRESS_EVERY_S
    reason = ""
    while True:
        now = time.monotonic()
        if now > deadline:
            raise VehicleRefused(f"{profile.autopilot} not ready to arm after {now - started:.0f} s: "
                                 f"{reason or readiness.missing() or 'no reason given'}")
        if not readiness.origin and now >= next_origin_request:
            link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, [mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN])
            next_origin_request = now + 2.0
        missing = readiness.missing()
        if missing is None:
            since = time.monotonic()
            ack = link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
            if ack.result == mavlink.MAV_RESULT_ACCEPTED and _hold_until(
                    link, profile, lambda: bool(link.vehicle_armed), time.monotonic() + 3.0):
                log.info("%s armed after %.0f s", profile.autopilot, time.monotonic() - started)
                return
            link.poll(0.3)  # its reason follows the ack
            reason = (link.texts_since(since) or [f"arming refused ({ack.result})"])[-1]
        else:
            recent = link.texts_since(now - PROGRESS_EVERY_S)
            reason = recent[-1] if recent else missing
        if now >= next_progress:
            log.warning("waiting for %s to be ready to arm (%.0f s of %.0f s): %s", profile.autopilot,
                        now - started, deadline - started, reason)
            next_progress = now + PROGRESS_EVERY_S
        for _ in range(10):  # ~1 s between tries, outputs kept neutral
            link.poll(0.1)
            profile.keepalive()
            if not link.link_up:
                raise LinkError("link lost while waiting for the vehicle to be ready")


def _hold_until(link: VehicleLink, profile: OutputProfile, condition: Callable[[], bool],
                deadline: float) -> bool:
    """Poll the link, outputs held, until condition() (True) or the monotonic deadline (False)."""
    while not condition():
        if time.monotonic() > deadline:
            return False
        link.poll(0.1)
        profile.keepalive()
    return True
