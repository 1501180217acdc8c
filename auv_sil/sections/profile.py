"""The `profile` section: how a rudder angle becomes the messages a given autopilot takes."""

from dataclasses import dataclass
from typing import Literal

from auv_sil.config import require


@dataclass(frozen=True)
class ProfileConfig:
    """Rudder output profile (see autopilot_bridge/profiles.py for each autopilot's rules)."""

    name: Literal["sim", "ardupilot-rover", "ardusub", "px4"] = "sim"
    """sim: our simulator (lockstep frames carry the rudder); ardupilot-rover: RC override;
    ardusub: MANUAL_CONTROL r axis; px4: MAV_CMD_DO_SET_ACTUATOR."""
    full_deflection_deg: float = 20.0
    """Rudder angle at full command (PWM max, r=1000, actuator 1); match the vehicle's servo."""
    rc_channel: int = 1
    """Steering RC channel (ArduPilot Rover: 1)."""
    pwm_min: int = 1100
    pwm_trim: int = 1500
    pwm_max: int = 1900
    reversed: bool = False
    """Servo reversed: a positive angle needs PWM below trim."""
    resend_hz: float = 10.0
    """Setpoints are re-sent at this rate (ArduPilot override lapses after 3 s; PX4 wants > 2 Hz)."""
    ardusub_forward: int = 0
    """ArduSub MANUAL_CONTROL x (forward) while steering, -1000..1000."""

    def __post_init__(self) -> None:
        require(0 < self.full_deflection_deg <= 45, "full_deflection_deg", "must be in (0, 45]")
        require(1 <= self.rc_channel <= 18, "rc_channel", "must be an RC channel in 1..18")
        require(800 <= self.pwm_min < self.pwm_trim < self.pwm_max <= 2200, "pwm_trim",
                "need 800 <= pwm_min < pwm_trim < pwm_max <= 2200")
        require(2 < self.resend_hz <= 50, "resend_hz", f"must be in (2, 50] Hz, got {self.resend_hz}")
        require(-1000 <= self.ardusub_forward <= 1000, "ardusub_forward", "must be in -1000..1000")
