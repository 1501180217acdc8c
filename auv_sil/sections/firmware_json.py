"""The `firmware_json` section: how ArduPilot SITL's servo outputs drive the simulated vehicle.

Used only by `auv-sil sim --ardupilot-json` (firmware in the loop: ArduPilot's `--model JSON`
backend sends servo PWM, vehicle_sim answers with the vehicle's state; see
vehicle_sim/ardupilot_json.py). Channels are 1-based servo outputs (SERVOn in ArduPilot); the
defaults are ArduRover's (SERVO1 = ground steering, SERVO3 = throttle) with rover.parm's ranges.

Steering: PWM above trim turns to STARBOARD (ArduRover's convention, docs/sources.md), which is a
positive rudder angle in vehicle_sim.dynamics; trim -> 0, max -> +vehicle.rudder_limit_deg,
min -> -vehicle.rudder_limit_deg, linear on each side of trim. Throttle: trim is stop; max is
+vehicle.propeller_max_rpm, min is -propeller_max_rpm (astern), linear on each side; the shaft
follows with its lag and the thrust goes as n|n| (vehicle section). A PWM of 0 (output off, as
the firmware sends before it drives a channel) counts as trim.
"""

from dataclasses import dataclass

from auv_sil.sections.validation import require


@dataclass(frozen=True)
class FirmwareJsonConfig:
    """Servo channels and PWM ranges the firmware drives (ArduRover motorboat defaults)."""

    steering_channel: int = 1
    """Servo output (1-based) that steers: ArduRover SERVO1_FUNCTION = 26 (ground steering)."""
    steering_pwm_min: int = 1000
    """PWM of full port rudder (ArduRover SERVO1_MIN in rover.parm)."""
    steering_pwm_trim: int = 1500
    """PWM of a centred rudder (SERVO1_TRIM)."""
    steering_pwm_max: int = 2000
    """PWM of full starboard rudder (SERVO1_MAX in rover.parm)."""
    throttle_channel: int = 3
    """Servo output (1-based) of the propeller: ArduRover SERVO3_FUNCTION = 70 (throttle)."""
    throttle_pwm_min: int = 1000
    """PWM of full astern (SERVO3_MIN in rover.parm; a boat's throttle reverses)."""
    throttle_pwm_trim: int = 1500
    """PWM of a stopped propeller (SERVO3_TRIM)."""
    throttle_pwm_max: int = 2000
    """PWM of full ahead, propeller_max_rpm (SERVO3_MAX in rover.parm)."""
    max_step_s: float = 0.05
    """Longest time step one servo frame may take, s: the frame's dt = 1/frame_rate, capped here
    (ArduPilot's spec lets the physics bound the step; SIM_RATE_HZ is normally ~1200 Hz)."""
    truth_hz: float = 10.0
    """Rate of the true state written to the run's rerun recording (SIM_STATE-style), Hz (0: off)."""

    def __post_init__(self) -> None:
        for key in ("steering_channel", "throttle_channel"):
            require(1 <= getattr(self, key) <= 32, key, f"must be a servo output in 1..32, got {getattr(self, key)}")
        require(self.steering_channel != self.throttle_channel, "throttle_channel",
                "must differ from steering_channel")
        for name in ("steering", "throttle"):
            lo, trim, hi = (getattr(self, f"{name}_pwm_{k}") for k in ("min", "trim", "max"))
            require(800 <= lo < trim < hi <= 2200, f"{name}_pwm_trim",
                    f"need 800 <= {name}_pwm_min < {name}_pwm_trim < {name}_pwm_max <= 2200")
        require(0 < self.max_step_s <= 0.1, "max_step_s", f"must be in (0, 0.1] s, got {self.max_step_s}")
        require(0 <= self.truth_hz <= 200, "truth_hz", "must be in [0, 200] Hz (0: off)")
