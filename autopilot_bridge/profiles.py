"""Rudder output profiles: a rudder angle -> the messages a given autopilot takes.

Angles are radians, positive = starboard (heading increases). Each profile scales the angle by
`full_deflection_deg` to the autopilot's command range, applies reversal, re-sends the setpoint
at `resend_hz` (every autopilot lets a silent override lapse), and hands control back on release.

What the real autopilot needs before it obeys:

* ``sim``: our simulator, armed. In lockstep the rudder travels inside each SIM_STEP frame
  (exact under packet loss); in real time it is sent as RC_CHANNELS_OVERRIDE, like ardupilot-rover.
* ``ardupilot-rover`` (Rover / boat firmware): MANUAL mode, armed, and our system id equal to
  MAV_GCS_SYSID (255 by default) or ArduPilot ignores the override. RC_CHANNELS_OVERRIDE with the
  steering channel set and every other channel 65535 (leave alone); the override lapses
  RC_OVERRIDE_TIME (3 s) after the last one, so it is re-sent at >= 5 Hz. Release: 0 on the
  channel (hand back to the RC receiver). MAV_CMD_DO_SET_SERVO is refused on an output that has a
  function (the steering servo), so it is not used.
* ``ardusub``: MANUAL or STABILIZE mode, armed, sysid = MAV_GCS_SYSID. MANUAL_CONTROL with
  r = yaw (-1000..1000), x = forward, z = 500 (neutral), target = the vehicle's system id,
  re-sent well inside the pilot-input failsafe (FS_PILOT_TIMEOUT, 3 s). Release: neutral sticks
  once, then silence.
* ``px4``: offboard-capable firmware with an actuator mapped to "Peripheral via Actuator Set 1";
  MAV_CMD_DO_SET_ACTUATOR (param1 = -1..1, NaN = leave alone), streamed at > 2 Hz as offboard
  setpoints must be. Release: 0 once, then silence (PX4 leaves offboard on the stream timeout).
"""

from __future__ import annotations

import math
import time
from typing import Any

from auv_sil.mav import PWM_IGNORE, PWM_RELEASE, mavlink
from auv_sil.sections.profile import ProfileConfig


class RudderProfile:
    """Base: scaling, reversal and re-sending; subclasses build the messages."""

    def __init__(self, cfg: ProfileConfig, link: Any):
        self.cfg, self.link = cfg, link
        self.full_deflection_rad = math.radians(cfg.full_deflection_deg)
        self.angle_rad: float | None = None  # the setpoint being held, None = released
        self._next_send = 0.0

    def normalised(self, angle_rad: float) -> float:
        """-1..1 command of an angle (clamped, reversal applied)."""
        value = max(-1.0, min(1.0, angle_rad / self.full_deflection_rad))
        return -value if self.cfg.reversed else value

    def pwm(self, angle_rad: float) -> int:
        value, c = self.normalised(angle_rad), self.cfg
        span = (c.pwm_max - c.pwm_trim) if value >= 0 else (c.pwm_trim - c.pwm_min)
        return round(c.pwm_trim + value * span)

    def command(self, angle_rad: float) -> None:
        """Hold this angle: send it now and keep re-sending it from `keepalive`."""
        self.angle_rad = angle_rad
        self._send(angle_rad)
        self._next_send = time.monotonic() + 1.0 / self.cfg.resend_hz

    def keepalive(self) -> None:
        if self.angle_rad is not None and time.monotonic() >= self._next_send:
            self.command(self.angle_rad)

    def release(self) -> None:
        """Hand control back the way this autopilot expects."""
        self.angle_rad = None
        self._release()

    def _send(self, angle_rad: float) -> None:
        raise NotImplementedError

    def _release(self) -> None:
        raise NotImplementedError


class RcOverrideProfile(RudderProfile):
    """ArduPilot Rover / boat (and our simulator in real time): RC_CHANNELS_OVERRIDE."""

    def _channels(self, value: int) -> list[int]:
        channels = [PWM_IGNORE] * 8 + [0] * 10  # ch9-18: 0 = ignore
        channels[self.cfg.rc_channel - 1] = value
        return channels

    def _send(self, angle_rad: float) -> None:
        self.link.send(mavlink.MAVLink_rc_channels_override_message(
            self.link.target_system, self.link.target_component, *self._channels(self.pwm(angle_rad))))

    def _release(self) -> None:
        release = PWM_RELEASE if self.cfg.rc_channel <= 8 else PWM_IGNORE - 1
        self.link.send(mavlink.MAVLink_rc_channels_override_message(
            self.link.target_system, self.link.target_component, *self._channels(release)))


class ManualControlProfile(RudderProfile):
    """ArduSub: MANUAL_CONTROL with r as yaw."""

    def _send(self, angle_rad: float) -> None:
        r = round(self.normalised(angle_rad) * 1000)
        self.link.send(mavlink.MAVLink_manual_control_message(
            self.link.target_system, self.cfg.ardusub_forward, 0, 500, r, 0))

    def _release(self) -> None:
        self.link.send(mavlink.MAVLink_manual_control_message(self.link.target_system, 0, 0, 500, 0, 0))


class ActuatorProfile(RudderProfile):
    """PX4: MAV_CMD_DO_SET_ACTUATOR on actuator 1 of set 0, other actuators NaN."""

    def _actuator(self, value: float) -> None:
        nan = math.nan
        self.link.send(mavlink.MAVLink_command_long_message(
            self.link.target_system, self.link.target_component, mavlink.MAV_CMD_DO_SET_ACTUATOR, 0,
            value, nan, nan, nan, nan, nan, 0))

    def _send(self, angle_rad: float) -> None:
        self._actuator(self.normalised(angle_rad))

    def _release(self) -> None:
        self._actuator(0.0)


class SimProfile(RcOverrideProfile):
    """Our simulator: RC override in real time; in lockstep the frame carries `normalised()`."""


PROFILES: dict[str, type[RudderProfile]] = {
    "sim": SimProfile,
    "ardupilot-rover": RcOverrideProfile,
    "ardusub": ManualControlProfile,
    "px4": ActuatorProfile,
}


def make_profile(cfg: ProfileConfig, link: Any) -> RudderProfile:
    return PROFILES[cfg.name](cfg, link)
