"""The `link` section: how the companion (bridge/learner) talks to a vehicle."""

from dataclasses import dataclass
from typing import Literal

from auv_sil.sections.validation import require
from auv_sil.connection import connection_problem


@dataclass(frozen=True)
class LinkConfig:
    """MAVLink identity and connection of the companion computer side."""

    master: str = "udpin:127.0.0.1:14540"
    """pymavlink connection string of the vehicle (CLI --master overrides)."""
    system_id: int = 255
    """Our system id; 255 because ArduPilot takes RC override only from MAV_GCS_SYSID."""
    component_id: int = 191
    """MAV_COMP_ID_ONBOARD_COMPUTER."""
    heartbeat_timeout_s: float = 3.0
    """Link is lost after this long without a vehicle heartbeat."""
    connect_timeout_s: float = 30.0
    """How long to wait for the first vehicle heartbeat."""
    ready_timeout_s: float = 180.0
    """A real autopilot (ArduPilot): how long to wait, from its first heartbeat, until it is in
    the mode the profile needs, ready and armed (SITL needs ~20-40 s of vehicle time for its EKF
    origin); progress is reported every 5 s, and the vehicle's last reason when it runs out."""
    reconnect_timeout_s: float = 300.0
    """learn: after a link loss, wait this long for the vehicle to come back before giving up."""
    step_timeout_s: float = 0.05
    """Lockstep: resend a SIM_STEP frame when its ack is this late (wall-clock s)."""
    attitude_hz: float = 10.0
    position_hz: float = 1.0
    sim_state_hz: float = 10.0
    """Requested stream rates (MAV_CMD_SET_MESSAGE_INTERVAL)."""
    position_source: Literal["global_position_int", "local_position_ned"] = "global_position_int"
    """Which message feeds position fixes to the EKF (every autopilot sends GLOBAL_POSITION_INT)."""
    origin_lat_deg: float = 36.0
    origin_lon_deg: float = 120.5
    origin_alt_m: float = 0.0
    """Local NED origin used when the vehicle does not answer GPS_GLOBAL_ORIGIN."""
    control_period_s: float = 0.1
    """Real time: the bridge acts every this much vehicle time (lockstep: one simulator step)."""
    max_time_skew_s: float = 5.0
    """Telemetry stamped further than this ahead of the newest vehicle time is refused."""

    signing_key_file: str = ""
    """MAVLink 2 signing key file ('' = signing off); see auv_sil/signing.py and `auv-sil keygen`."""

    def __post_init__(self) -> None:
        problem = connection_problem(self.master)
        require(problem is None, "master", f"{self.master!r}: {problem}")
        for key in ("system_id",):
            require(1 <= getattr(self, key) <= 255, key, "must be a MAVLink id in 1..255")
        require(0 <= self.component_id <= 255, "component_id", "must be in 0..255")
        for key in ("heartbeat_timeout_s", "connect_timeout_s", "step_timeout_s", "reconnect_timeout_s",
                    "ready_timeout_s"):
            require(getattr(self, key) > 0, key, "must be > 0")
        require(-90 <= self.origin_lat_deg <= 90, "origin_lat_deg", "must be in [-90, 90]")
        require(-180 <= self.origin_lon_deg <= 180, "origin_lon_deg", "must be in [-180, 180]")
        require(0.01 <= self.control_period_s <= 2.0, "control_period_s", "must be in [0.01, 2] s")
        require(self.max_time_skew_s > 0, "max_time_skew_s", "must be > 0")
        for key in ("attitude_hz", "position_hz", "sim_state_hz"):
            require(0 <= getattr(self, key) <= 200, key, "must be in [0, 200] Hz")
