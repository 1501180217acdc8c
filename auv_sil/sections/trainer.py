"""The `trainer` section: the ground station link and the (human or simulated) trainer."""

from dataclasses import dataclass
from typing import Literal

from auv_sil.config import require


@dataclass(frozen=True)
class TrainerConfig:
    """Who gives human reward, and how it reaches the learner (auv_sil/feedback.py)."""

    kind: Literal["human", "simulated", "none"] = "simulated"
    """human: the console's keys; simulated: the oracle below; none: no station."""
    learner_endpoint: str = "udpin:127.0.0.1:14560"
    """Where the learner listens for the station (the station sends to the matching udpout)."""
    station_system_id: int = 255
    station_component_id: int = 190
    """Human reward is taken only from this system/component (MAV_COMP_ID_MISSIONPLANNER)."""
    lockstep_sync: bool = True
    """Lockstep: the learner waits, each step, for the simulated trainer's verdict on it."""
    sync_timeout_s: float = 2.0
    """Wall-clock wait for that verdict before going on without it (counted)."""
    status_hz: float = 5.0
    """Learner status rate to the station in real time (every step in lockstep)."""

    def __post_init__(self) -> None:
        require(1 <= self.station_system_id <= 255, "station_system_id", "must be in 1..255")
        require(0 <= self.station_component_id <= 255, "station_component_id", "must be in 0..255")
        require(self.sync_timeout_s > 0, "sync_timeout_s", "must be > 0")
        require(0 < self.status_hz <= 50, "status_hz", "must be in (0, 50] Hz")
