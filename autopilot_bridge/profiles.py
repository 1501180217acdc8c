"""Output profiles: a rudder angle (and forward thrust) -> the messages a given autopilot takes.

Angles are radians, positive = starboard (heading increases). Each profile scales the angle by
`full_deflection_deg` to the autopilot's command range, applies reversal, re-sends the setpoint
at `resend_hz` (every autopilot lets a silent override lapse), and hands control back on release.

What the real autopilot needs before it obeys (autopilot_bridge/autopilot.py brings it there:
parameters read and checked, mode set and confirmed, ready, armed):

* ``sim``: our simulator, armed. In lockstep the rudder travels inside each SIM_STEP frame
  (exact under packet loss); in real time it is sent as RC_CHANNELS_OVERRIDE. The simulated
  REMUS holds its own speed: no thrust is commanded.
* ``ardupilot-rover`` (Rover / boat firmware): MANUAL mode, armed, and our system id equal to
  MAV_GCS_SYSID (SYSID_MYGCS before 4.7) or ArduPilot ignores the override.
  RC_CHANNELS_OVERRIDE with the steering and throttle channels set and every other channel 65535
  (leave alone); the override lapses RC_OVERRIDE_TIME (3 s) after the last one, so it is re-sent
  at >= 5 Hz. With only steering overridden the boat never moves: throttle is commanded too,
  neutral (its trim) until armed, since arming is refused while RC3 is not neutral. The PWM
  ranges are the vehicle's own RCn_MIN/TRIM/MAX, and RCn_REVERSED flips the sense. Release:
  neutral once, then 0 on both channels (hand back to the RC receiver).
  MAV_CMD_DO_SET_SERVO is refused on an output that has a function, so it is not used.
* ``ardusub``: STABILIZE mode (a yaw-rate command, which steers like a rudder; MANUAL's raw yaw
  thrust makes LOS+PID weave), armed, sysid = MAV_GCS_SYSID. MANUAL_CONTROL with
  r = yaw (-1000..1000), x = forward thrust, z = 500 (neutral: it floats in MANUAL),
  target = the vehicle's system id, re-sent well inside the pilot-input failsafe
  (FS_PILOT_TIMEOUT, 3 s). Release: neutral sticks once, then silence.
* ``px4``: offboard-capable firmware with an actuator mapped to "Peripheral via Actuator Set 1";
  MAV_CMD_DO_SET_ACTUATOR (param1 = -1..1, NaN = leave alone), streamed at > 2 Hz as offboard
  setpoints must be. Release: 0 once, then silence (PX4 leaves offboard on the stream timeout).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from auv_sil.mav import PWM_IGNORE, PWM_RELEASE, mavlink
from auv_sil.sections.profile import ProfileConfig


@dataclass(frozen=True)
class PwmRange:
    """One RC channel's PWM range (us) and sense."""

    low: int
    trim: int
    high: int
    reversed: bool = False

    def of(self, value: float) -> int:
        """PWM of a command in -1..1 (clamped); reversal mirrors it about trim."""
        value = max(-1.0, min(1.0, value))
        if self.reversed:
            value = -value
        span = (self.high - self.trim) if value >= 0 else (self.trim - self.low)
        return round(self.trim + value * span)


SAFE, WARN, UNSAFE = "safe", "warn", "unsafe"


class OutputProfile:
    """Base: scaling, reversal and re-sending of the rudder; subclasses build the messages.

    Thrust: a profile with `commands_thrust` sends `cruise_thrust` forward with every setpoint once
    `engage()` was called (after arming), neutral before that and on release."""

    dialect = "common"
    """The MAVLink dialect the vehicle speaks (what the link parses)."""
    autopilot = "the vehicle"
    commands_thrust = False
    default_thrust = 0.0
    """`profile.thrust` when it is not set (ProfileConfig.thrust says what each moves)."""
    mode: tuple[int, str] | None = None
    """The flight mode (HEARTBEAT custom_mode, name) the vehicle is put in; None: no mode needed."""

    def __init__(self, cfg: ProfileConfig, link: Any):
        self.cfg, self.link = cfg, link
        self.full_deflection_rad = math.radians(cfg.full_deflection_deg)
        self.steering = PwmRange(cfg.pwm_min, cfg.pwm_trim, cfg.pwm_max)
        self.throttle = PwmRange(cfg.throttle_pwm_min, cfg.throttle_pwm_trim, cfg.throttle_pwm_max)
        self.angle_rad: float | None = None  # the setpoint being held, None = released
        self.engaged = False  # thrust on (the vehicle is armed and ours)
        self.cruise_thrust = self.default_thrust if cfg.thrust is None else cfg.thrust
        self._next_send = 0.0

    # ----------------------------------------------------------------- rudder
    def normalised(self, angle_rad: float) -> float:
        """-1..1 command of an angle (clamped, reversal applied)."""
        value = max(-1.0, min(1.0, angle_rad / self.full_deflection_rad))
        return -value if self.cfg.reversed else value

    def pwm(self, angle_rad: float) -> int:
        """Steering PWM of an angle (the vehicle's range and RCn_REVERSED on top of `reversed`)."""
        return self.steering.of(self.normalised(angle_rad))

    @property
    def thrust(self) -> float:
        """The forward thrust being commanded now, 0..1."""
        return self.cruise_thrust if (self.engaged and self.commands_thrust) else 0.0

    def command(self, angle_rad: float) -> None:
        """Hold this angle: send it now and keep re-sending it from `keepalive`."""
        self.angle_rad = angle_rad
        self._send(angle_rad)
        self._next_send = time.monotonic() + 1.0 / self.cfg.resend_hz

    def keepalive(self) -> None:
        if self.angle_rad is not None and time.monotonic() >= self._next_send:
            self.command(self.angle_rad)

    def neutral(self) -> None:
        """Centre the rudder, thrust neutral, and hold that (before arming)."""
        self.engaged = False
        self.command(0.0)

    def engage(self) -> None:
        """Thrust on from the next setpoint (the vehicle is armed)."""
        self.engaged = True

    def release(self) -> None:
        """Neutral once, then hand control back the way this autopilot expects."""
        self.engaged = False
        if self.angle_rad is not None:
            self._send(0.0)
        self.angle_rad = None
        self._release()

    # ----------------------------------------------------------------- the vehicle's settings
    def parameter_names(self) -> tuple[str, ...]:
        """Parameters that decide how the vehicle takes our commands (read at connect)."""
        return ()

    def adopt(self, params: dict[str, float]) -> None:
        """Take the vehicle's own ranges from its parameters (missing ones: the config's)."""

    def failsafe(self, params: dict[str, float]) -> tuple[str, str]:
        """(verdict, what the vehicle does when the learner dies), from its parameters; the verdict
        is SAFE (it stops or holds), WARN (it falls back to something outside our control) or
        UNSAFE (it keeps going on the learner's last command)."""
        return SAFE, ""

    def _send(self, angle_rad: float) -> None:
        raise NotImplementedError

    def _release(self) -> None:
        raise NotImplementedError


def _param(params: dict[str, float], name: str, default: float) -> float:
    value = params.get(name)
    return default if value is None else value


def gcs_sysid(params: dict[str, float]) -> int | None:
    """The system id ArduPilot takes RC override and MANUAL_CONTROL from (None: not reported)."""
    for name in ("MAV_GCS_SYSID", "SYSID_MYGCS"):  # 4.7 renamed SYSID_MYGCS
        if name in params:
            return int(params[name])
    return None


ARDUPILOT_GCS_PARAMS = ("MAV_GCS_SYSID", "SYSID_MYGCS", "FS_GCS_ENABLE")


class RcOverrideProfile(OutputProfile):
    """Our simulator in real time: RC_CHANNELS_OVERRIDE of the steering channel."""

    def _channels(self, values: dict[int, int]) -> list[int]:
        channels = [PWM_IGNORE] * 8 + [0] * 10  # ch9-18: 0 = ignore
        for channel, value in values.items():
            channels[channel - 1] = value
        return channels

    def _outputs(self, angle_rad: float) -> dict[int, int]:
        return {self.cfg.rc_channel: self.pwm(angle_rad)}

    def _send(self, angle_rad: float) -> None:
        self.link.send(mavlink.MAVLink_rc_channels_override_message(
            self.link.target_system, self.link.target_component, *self._channels(self._outputs(angle_rad))))

    def _release(self) -> None:
        released = {channel: PWM_RELEASE if channel <= 8 else PWM_IGNORE - 1
                    for channel in self._outputs(0.0)}
        self.link.send(mavlink.MAVLink_rc_channels_override_message(
            self.link.target_system, self.link.target_component, *self._channels(released)))


class ArduRoverProfile(RcOverrideProfile):
    """ArduPilot Rover / boat: RC override of steering and throttle, in MANUAL."""

    dialect = "ardupilotmega"
    autopilot = "ArduRover"
    commands_thrust = True
    default_thrust = 0.08
    mode = (0, "MANUAL")

    def _outputs(self, angle_rad: float) -> dict[int, int]:
        return {self.cfg.rc_channel: self.pwm(angle_rad),
                self.cfg.throttle_channel: self.throttle.of(self.thrust)}

    def _channel_params(self) -> tuple[str, ...]:
        return tuple(f"RC{ch}_{what}" for ch in (self.cfg.rc_channel, self.cfg.throttle_channel)
                     for what in ("MIN", "TRIM", "MAX", "REVERSED")) + (f"RC{self.cfg.throttle_channel}_DZ",
                                                                        "CRUISE_SPEED", "CRUISE_THROTTLE")

    def parameter_names(self) -> tuple[str, ...]:
        return self._channel_params() + ARDUPILOT_GCS_PARAMS + ("RC_OVERRIDE_TIME", "FS_TIMEOUT", "FS_ACTION")

    def adopt(self, params: dict[str, float]) -> None:
        def channel_range(ch: int, fallback: PwmRange, reversed_: bool) -> PwmRange:
            low = int(_param(params, f"RC{ch}_MIN", fallback.low))
            trim = int(_param(params, f"RC{ch}_TRIM", fallback.trim))
            high = int(_param(params, f"RC{ch}_MAX", fallback.high))
            if not low <= trim <= high or low == high:
                raise ValueError(f"RC{ch}_MIN/TRIM/MAX = {low}/{trim}/{high} is not a PWM range")
            return PwmRange(low, trim, high, reversed_)

        c = self.cfg
        self.steering = channel_range(c.rc_channel, self.steering, bool(_param(params, f"RC{c.rc_channel}_REVERSED", 0)))
        self.throttle = channel_range(c.throttle_channel, self.throttle,
                                      bool(_param(params, f"RC{c.throttle_channel}_REVERSED", 0)))
        cruise_speed, cruise_throttle = params.get("CRUISE_SPEED"), params.get("CRUISE_THROTTLE")
        if c.thrust is None and cruise_speed and cruise_throttle:
            # the vehicle's own statement of its speed at a throttle (ArduRover's speed controller
            # is tuned from it): scaled to the speed we want, a boat's drag being ~linear at low speed
            self.cruise_thrust = min(1.0, cruise_throttle / 100.0 * c.cruise_speed_m_s / cruise_speed)
        dead_zone = _param(params, f"RC{c.throttle_channel}_DZ", 0)
        offset = abs(self.throttle.of(self.cruise_thrust) - self.throttle.trim)
        if self.cruise_thrust > 0 and offset <= dead_zone:
            # ArduRover reads such a throttle as zero: the boat never moves, and full port rudder
            # at zero throttle is its stick-disarm gesture (ARMING_RUDDER)
            raise ValueError(f"profile.thrust={self.cruise_thrust:g} is {offset} us from throttle trim, "
                             f"inside its dead zone RC{c.throttle_channel}_DZ={dead_zone:g}: the boat "
                             f"would not move; raise profile.thrust")

    def failsafe(self, params: dict[str, float]) -> tuple[str, str]:
        override_s = _param(params, "RC_OVERRIDE_TIME", 3.0)
        gcs = int(_param(params, "FS_GCS_ENABLE", 0))
        action = int(_param(params, "FS_ACTION", 2))
        timeout = _param(params, "FS_TIMEOUT", 1.5)
        actions = {0: "nothing", 1: "RTL", 2: "Hold", 3: "SmartRTL or RTL", 4: "SmartRTL or Hold",
                   5: "Terminate", 6: "Loiter or Hold"}
        if gcs and action:
            return SAFE, (f"ArduRover switches to {actions.get(action, f'FS_ACTION {action}')} "
                          f"{timeout:g} s after the learner's last heartbeat (FS_GCS_ENABLE={gcs})")
        if override_s > 0:
            return WARN, (f"ArduRover keeps the learner's last throttle and rudder for RC_OVERRIDE_TIME="
                          f"{override_s:g} s, then takes them from its RC receiver: no GCS failsafe "
                          f"(FS_GCS_ENABLE={gcs}); set FS_GCS_ENABLE=1 to Hold {timeout:g} s after the "
                          f"learner is gone")
        return UNSAFE, (f"ArduRover would keep the learner's last throttle and rudder for ever: "
                       f"RC_OVERRIDE_TIME={override_s:g} (overrides never lapse) and FS_GCS_ENABLE={gcs}; "
                       f"set FS_GCS_ENABLE=1 or RC_OVERRIDE_TIME=3 on the vehicle, or accept it with "
                       f"--set safety.allow_unsafe_failsafe=true")


class ManualControlProfile(OutputProfile):
    """ArduSub: MANUAL_CONTROL with r as yaw rate and x as forward thrust, in STABILIZE."""

    dialect = "ardupilotmega"
    autopilot = "ArduSub"
    commands_thrust = True
    default_thrust = 1.0
    mode = (0, "STABILIZE")  # r is a yaw-rate command there, like a rudder; in MANUAL it is raw
                             # yaw thrust and LOS+PID weaved +-35 deg on SITL (README)

    def _send(self, angle_rad: float) -> None:
        r = round(self.normalised(angle_rad) * 1000)
        x = round(self.thrust * 1000)
        self.link.send(mavlink.MAVLink_manual_control_message(self.link.target_system, x, 0, 500, r, 0))

    def _release(self) -> None:
        pass  # neutral was sent; then silence (the pilot-input failsafe takes over)

    def parameter_names(self) -> tuple[str, ...]:
        return ARDUPILOT_GCS_PARAMS + ("FS_GCS_TIMEOUT", "FS_PILOT_INPUT", "FS_PILOT_TIMEOUT")

    def failsafe(self, params: dict[str, float]) -> tuple[str, str]:
        pilot = int(_param(params, "FS_PILOT_INPUT", 2))
        pilot_s = _param(params, "FS_PILOT_TIMEOUT", 3.0)
        gcs = int(_param(params, "FS_GCS_ENABLE", 2))
        gcs_s = _param(params, "FS_GCS_TIMEOUT", 5.0)
        gcs_actions = {2: "disarms", 3: "holds depth/position", 4: "surfaces"}
        if pilot == 2:
            return SAFE, (f"ArduSub disarms {pilot_s:g} s after the learner's last MANUAL_CONTROL "
                          f"(FS_PILOT_INPUT=2)")
        if gcs in gcs_actions:
            return SAFE, (f"ArduSub {gcs_actions[gcs]} {gcs_s:g} s after the learner's last heartbeat "
                          f"(FS_GCS_ENABLE={gcs})")
        return UNSAFE, (f"ArduSub would keep going on the learner's last MANUAL_CONTROL: FS_PILOT_INPUT="
                       f"{pilot} and FS_GCS_ENABLE={gcs} neither disarm nor stop it; set FS_PILOT_INPUT=2 "
                       f"on the vehicle, or accept it with --set safety.allow_unsafe_failsafe=true")


class ActuatorProfile(OutputProfile):
    """PX4: MAV_CMD_DO_SET_ACTUATOR on actuator 1 of set 0, other actuators NaN."""

    autopilot = "PX4"

    def _actuator(self, value: float) -> None:
        nan = math.nan
        self.link.send(mavlink.MAVLink_command_long_message(
            self.link.target_system, self.link.target_component, mavlink.MAV_CMD_DO_SET_ACTUATOR, 0,
            value, nan, nan, nan, nan, nan, 0))

    def _send(self, angle_rad: float) -> None:
        self._actuator(self.normalised(angle_rad))

    def _release(self) -> None:
        pass  # 0 was sent; then silence


class SimProfile(RcOverrideProfile):
    """Our simulator: RC override in real time; in lockstep the frame carries `normalised()`."""

    autopilot = "the auv-sil simulator"


PROFILES: dict[str, type[OutputProfile]] = {
    "sim": SimProfile,
    "ardupilot-rover": ArduRoverProfile,
    "ardusub": ManualControlProfile,
    "px4": ActuatorProfile,
}


def make_profile(cfg: ProfileConfig, link: Any) -> OutputProfile:
    return PROFILES[cfg.name](cfg, link)
