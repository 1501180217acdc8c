"""The `sim` section: the simulator process's clock, endpoints, ids, streams and failsafe."""

from dataclasses import dataclass
from typing import Literal

from auv_sil.sections.validation import require
from auv_sil.connection import connection_problem


@dataclass(frozen=True)
class SimConfig:
    """How `auv-sil sim` runs and what it says on the wire."""

    clock: Literal["realtime", "lockstep"] = "realtime"
    """realtime: steps on the wall clock x speed_factor; lockstep: one step per SIM_STEP frame."""
    speed_factor: float = 1.0
    """Real-time speed-up (realtime clock only)."""
    control_period_s: float = 0.1
    """Simulated time advanced per step (and per lockstep frame)."""
    outputs: tuple[str, ...] = ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550")
    """pymavlink connection strings: companion (learner) and ground-station endpoints."""
    system_id: int = 1
    component_id: int = 1
    controller_system_id: int = 255
    """Only this system id may send setpoints, arm, step and reset (ArduPilot's MAV_GCS_SYSID)."""
    failsafe_timeout_s: float = 3.0
    """Rudder to neutral when the controller is silent this long (ArduPilot RC_OVERRIDE_TIME)."""
    rudder_channel: int = 1
    """RC channel that steers (ArduPilot Rover: channel 1)."""
    rudder_servo: int = 1
    """Servo output number that drives the rudder (SERVO_OUTPUT_RAW, DO_SET_SERVO)."""
    pwm_min: int = 1100
    pwm_trim: int = 1500
    pwm_max: int = 1900
    origin_lat_deg: float = 36.0
    """Geodetic origin of local NED (GLOBAL_POSITION_INT is about it)."""
    origin_lon_deg: float = 120.5
    origin_alt_m: float = 0.0
    start_north: float = 0.0
    start_east: float = 0.0
    start_heading_deg: float = 0.0
    seed: int = 0
    """Seed of sensor noise and current (CLI --seed overrides)."""
    tlog: str = "auv-sil-sim.tlog"
    """Telemetry log path ('' to disable). Written like MAVProxy's .tlog."""
    attitude_hz: float = 10.0
    global_position_hz: float = 1.0
    local_position_hz: float = 1.0
    servo_output_hz: float = 10.0
    sys_status_hz: float = 1.0
    system_time_hz: float = 1.0
    sim_state_hz: float = 10.0
    status_report_s: float = 10.0
    """Period of the STATUSTEXT that reports counters of refused/bad input (0: never)."""

    signing_key_file: str = ""
    """MAVLink 2 signing key file ('' = signing off); see auv_sil/signing.py and `auv-sil keygen`."""

    def __post_init__(self) -> None:
        for output in self.outputs:
            problem = connection_problem(output)
            require(problem is None, "outputs", f"{output!r}: {problem}")
        require(0 < self.speed_factor <= 1000, "speed_factor", f"must be in (0, 1000], got {self.speed_factor}")
        require(0.005 <= self.control_period_s <= 1.0, "control_period_s", f"must be in [0.005, 1] s, got {self.control_period_s}")
        for key in ("system_id", "controller_system_id"):
            require(1 <= getattr(self, key) <= 255, key, "must be a MAVLink id in 1..255")
        require(0 <= self.component_id <= 255, "component_id", "must be in 0..255")
        require(self.failsafe_timeout_s > 0, "failsafe_timeout_s", "must be > 0")
        require(1 <= self.rudder_channel <= 18, "rudder_channel", "must be an RC channel in 1..18")
        require(1 <= self.rudder_servo <= 16, "rudder_servo", "must be a servo output in 1..16")
        require(800 <= self.pwm_min < self.pwm_trim < self.pwm_max <= 2200, "pwm_trim",
                "need 800 <= pwm_min < pwm_trim < pwm_max <= 2200")
        require(-90 <= self.origin_lat_deg <= 90, "origin_lat_deg", "must be in [-90, 90]")
        require(-180 <= self.origin_lon_deg <= 180, "origin_lon_deg", "must be in [-180, 180]")
        for key in ("attitude_hz", "global_position_hz", "local_position_hz", "servo_output_hz",
                    "sys_status_hz", "system_time_hz", "sim_state_hz"):
            require(0 <= getattr(self, key) <= 200, key, "must be in [0, 200] Hz (0: off)")
        require(self.status_report_s >= 0, "status_report_s", "must be >= 0")
