"""The `profile` section: how a rudder angle and forward thrust become the messages a given
autopilot takes (autopilot_bridge/profiles.py has each autopilot's rules)."""

from dataclasses import dataclass
from typing import Literal

from auv_sil.sections.validation import require


@dataclass(frozen=True)
class ProfileConfig:
    """Output profile of the companion computer (rudder and thrust)."""

    name: Literal["sim", "ardupilot-rover", "ardusub", "px4"] = "sim"
    """sim: our simulator (lockstep frames carry the rudder); ardupilot-rover: RC override of the
    steering and throttle channels; ardusub: MANUAL_CONTROL (r yaw rate, x forward);
    px4: MAV_CMD_DO_SET_ACTUATOR."""
    full_deflection_deg: float = 20.0
    """Rudder angle at full command (PWM max, r=1000, actuator 1); match the vehicle's servo."""
    rc_channel: int = 1
    """Steering RC channel (ArduPilot Rover: 1)."""
    pwm_min: int = 1100
    pwm_trim: int = 1500
    pwm_max: int = 1900
    """Steering PWM range; on ArduPilot the vehicle's own RCn_MIN/TRIM/MAX replace these."""
    reversed: bool = False
    """Servo reversed: a positive angle needs PWM below trim (on ArduPilot, RCn_REVERSED of the
    vehicle flips this once more)."""
    resend_hz: float = 10.0
    """Setpoints are re-sent at this rate (ArduPilot override lapses after 3 s; PX4 wants > 2 Hz)."""
    thrust: float | None = None
    """Constant forward thrust while steering, as a fraction of full forward (the paper's AUV runs
    at constant speed): ardupilot-rover throttle PWM = trim + thrust * (max - trim) on
    `throttle_channel`; ardusub MANUAL_CONTROL x = thrust * 1000. Neutral until armed, on release
    and on every exit. None: ardupilot-rover takes it from the vehicle's own CRUISE_THROTTLE (%)
    at CRUISE_SPEED, scaled to `cruise_speed_m_s` (SITL's rover.parm, 30 % at 5 m/s: 0.09, the
    motorboat at ~1.7 m/s), or 0.08 when the vehicle does not report them; ardusub 1.0 (1.0 m/s
    in STABILIZE on SITL). Measured: README "On a real ArduPilot vehicle". Not used by sim and px4
    (their vehicle holds its own speed)."""
    cruise_speed_m_s: float = 1.5
    """ardupilot-rover with `thrust` unset: the speed its thrust is chosen for (the paper's AUV)."""
    throttle_channel: int = 3
    """Throttle RC channel (ArduPilot Rover: 3)."""
    throttle_pwm_min: int = 1100
    throttle_pwm_trim: int = 1500
    throttle_pwm_max: int = 1900
    """Throttle PWM range; on ArduPilot the vehicle's own RCn_MIN/TRIM/MAX replace these."""

    def __post_init__(self) -> None:
        require(0 < self.full_deflection_deg <= 45, "full_deflection_deg", "must be in (0, 45]")
        require(1 <= self.rc_channel <= 18, "rc_channel", "must be an RC channel in 1..18")
        require(1 <= self.throttle_channel <= 18, "throttle_channel", "must be an RC channel in 1..18")
        require(self.throttle_channel != self.rc_channel, "throttle_channel",
                "must differ from rc_channel (the steering channel)")
        require(800 <= self.pwm_min < self.pwm_trim < self.pwm_max <= 2200, "pwm_trim",
                "need 800 <= pwm_min < pwm_trim < pwm_max <= 2200")
        require(800 <= self.throttle_pwm_min <= self.throttle_pwm_trim < self.throttle_pwm_max <= 2200,
                "throttle_pwm_trim", "need 800 <= throttle_pwm_min <= throttle_pwm_trim < throttle_pwm_max <= 2200")
        require(2 < self.resend_hz <= 50, "resend_hz", f"must be in (2, 50] Hz, got {self.resend_hz}")
        require(0 < self.cruise_speed_m_s <= 10, "cruise_speed_m_s", "must be in (0, 10] m/s")
        require(self.thrust is None or 0 <= self.thrust <= 1, "thrust",
                f"must be in [0, 1] (fraction of full forward), got {self.thrust}")
