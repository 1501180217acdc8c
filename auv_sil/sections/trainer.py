"""The `trainer` section: the ground station link and the (human or simulated) trainer.

The simulated trainer (`ground_station/oracle.py`) judges each learner status it sees. Two
tests decide the verdict; the first decides its sign, the second its strength:

* right action (A): the rudder steers the course towards the desired course c_d
  (`oracle_rule`: ``direction`` = the rudder's sign, ``reference`` = close to a LOS-P rudder;
  with `steady_rudder`, also no needless move of the rudder);
* closing (B): |d| shrank since the previous step, or the AUV is within `on_path_m` of the path.

    A and B: +0.8    A only: +0.5    B only: -0.5    neither: -0.8

Then it speaks with `feedback_probability`, flips the sign with `error_rate`, and presses after a
reaction delay (`delay_model`), stamped with the vehicle time it is looking at by then.
"""

import math
from dataclasses import dataclass
from typing import Literal

from auv_sil.sections.validation import require
from auv_sil.connection import connection_problem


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
    connect_timeout_s: float = 10.0
    """learn: how long to wait for the station before training without it."""
    status_hz: float = 5.0
    """Learner status rate to the station in real time (every step in lockstep)."""

    # --- the simulated trainer (ground_station/oracle.py) ---
    feedback_probability: float = 0.5
    """Probability that the trainer gives feedback on a step (Advise's L, Griffith et al. 2013).
    0.5 is what the calibration run of docs/sources.md trained DQNH with (line converged in
    ~9 episodes): an attentive but not tireless trainer."""
    error_rate: float = 0.1
    """Probability that a given feedback has the wrong sign (+0.8 <-> -0.8, +0.5 <-> -0.5);
    1 - Advise's C, SABL's flip rate eps. 0.1 as in the calibration run (docs/sources.md)."""
    oracle_rule: Literal["direction", "reference"] | None = None
    """How the trainer decides that the action is right; None: from agent.preset (paper:
    direction; improved: reference), filled in by the config loader (`auv_sil.config`), and
    direction where a TrainerConfig is built by hand. direction: the rudder turns the course
    towards c_d (same sign as the course error c_d - c), or, within `course_deadband_deg` of c_d,
    the rudder is near neutral (|rudder| <= hold_rudder_deg) -- what a human sees on a display.
    reference: the rudder is within `reference_tolerance_deg` of the LOS-P rudder
    clip(reference_gain * (c_d - c), +-reference_limit_deg) -- the snapped LOS-P labeller of the
    calibration run of docs/sources.md; it prefers one rudder size, so DQNH imitates a proportional law."""
    steady_rudder: bool | None = None
    """Also judge the rudder's motion, the helmsman's "leave it alone": a rudder moved (more than
    steady_change_deg since the previous step) while the previous rudder would still have passed
    oracle_rule's test is wrong. Without it neither rule tells a rudder flipping between right
    answers from one that holds (issue 30). None: from agent.preset (paper: false; improved:
    true), false where a TrainerConfig is built by hand."""
    course_deadband_deg: float = 3.0
    """direction rule: a course error this small counts as on course (about the heading noise
    plus the course jitter of one step, so the trainer does not demand turns it cannot see)."""
    hold_rudder_deg: float = 5.0
    """direction rule: on course, a rudder up to this size counts as holding (the smallest
    non-zero action of the default action set)."""
    steady_change_deg: float = 1.0
    """steady_rudder: a rudder that moved more than this since the previous step has been moved
    (below the smallest gap of the default actions, 5 deg; above the commanded rudder's float
    noise)."""
    reference_gain: float = 1.0
    """reference rule: LOS-P gain, deg of rudder per deg of course error (guidance.pid_kp's
    default, 1 rad/rad)."""
    reference_limit_deg: float = 20.0
    """reference rule: the LOS-P rudder saturates here (the largest default action)."""
    reference_tolerance_deg: float = 5.0
    """reference rule: how far from the LOS-P rudder an action may be and still be right (half
    the 10 deg gap between the default actions, so one or two actions qualify)."""
    on_path_m: float = 1.0
    """Closing test: within this |d| the AUV counts as on the path (closing), else |d| must have
    shrunk since the previous step. About the position noise left after the EKF."""
    delay_model: Literal["fixed", "uniform", "gamma"] = "fixed"
    """Reaction delay between the judged step and the press, in vehicle seconds; the press is
    stamped with the vehicle time on display when it lands (a later step), exactly as a human's
    is, so credit assignment is the learner's job (agent.human_credit). fixed (default, with
    delay_fixed_s = 0): the stamp names the judged step, the idealised trainer that the learner's
    default step credit assigns exactly. uniform / gamma: a human-like delay, to be paired with
    agent.human_credit=window."""
    delay_fixed_s: float = 0.0
    """fixed delay, s."""
    delay_uniform_s: tuple[float, float] = (0.2, 0.6)
    """uniform delay bounds (min, max), s (TAMER, Knox & Stone 2009; Deep TAMER used 0.2-4)."""
    delay_gamma: tuple[float, float] = (2.0, 0.28)
    """gamma delay (shape, scale in s): mean 0.56 s (TAMER, Knox & Stone 2009)."""
    delay_max_s: float = 4.0
    """Any delay is clipped to this (Deep TAMER's upper bound; keep it within
    agent.human_credit_history_s, or late presses are refused as too old)."""
    budget_episodes: int = 0
    """The trainer tires: give feedback during this many episodes (counted from the first one
    seen), then answer every step with no feedback. 0: never tires (DQNH learns only from the
    trainer, as in the paper, so the default trains throughout)."""
    seed: int = 0
    """Seed of the trainer's choices; a step's draws depend only on (seed, episode, step), so a
    run replays identically and a lost status does not shift later verdicts."""

    # --- the station's link to the learner (ground_station/station.py) ---
    link_timeout_s: float = 3.0
    """Either side counts the other as down after this long without a message from it (both
    heartbeat at 1 Hz, so three missed heartbeats): the station shows the learner as lost, and a
    lockstep learner stops waiting for the station's verdicts until it is heard again."""
    press_retry_s: float = 0.5
    """Re-send a press not acknowledged within this wall time (the learner acks within a step)."""
    press_max_tries: int = 5
    """A press unacknowledged after this many sends is shown as lost."""
    press_history: int = 8
    """How many recent presses (and their acks) the station keeps and shows."""

    signing_key_file: str = ""
    """MAVLink 2 signing key file ('' = signing off); see auv_sil/signing.py and `auv-sil keygen`."""

    def __post_init__(self) -> None:
        problem = connection_problem(self.learner_endpoint)
        require(problem is None, "learner_endpoint", f"{self.learner_endpoint!r}: {problem}")
        require(1 <= self.station_system_id <= 255, "station_system_id", "must be in 1..255")
        require(0 <= self.station_component_id <= 255, "station_component_id", "must be in 0..255")
        require(self.connect_timeout_s >= 0, "connect_timeout_s", "must be >= 0")
        require(self.sync_timeout_s > 0, "sync_timeout_s", "must be > 0")
        require(0 < self.status_hz <= 50, "status_hz", "must be in (0, 50] Hz")
        for key in ("feedback_probability", "error_rate"):
            value = getattr(self, key)
            require(0 <= value <= 1, key, f"must be in [0, 1], got {value}")
        for key in ("course_deadband_deg", "hold_rudder_deg", "reference_tolerance_deg", "on_path_m",
                    "steady_change_deg"):
            value = getattr(self, key)
            require(math.isfinite(value) and value >= 0, key, f"must be >= 0, got {value}")
        require(math.isfinite(self.reference_gain) and self.reference_gain > 0, "reference_gain",
                f"must be > 0, got {self.reference_gain}")
        require(0 < self.reference_limit_deg <= 90, "reference_limit_deg",
                f"must be in (0, 90] deg, got {self.reference_limit_deg}")
        require(math.isfinite(self.delay_max_s) and 0 <= self.delay_max_s <= 60, "delay_max_s",
                f"must be in [0, 60] s, got {self.delay_max_s}")
        require(0 <= self.delay_fixed_s <= self.delay_max_s, "delay_fixed_s",
                f"must be in [0, delay_max_s={self.delay_max_s}], got {self.delay_fixed_s}")
        low_high = self.delay_uniform_s
        require(len(low_high) == 2 and 0 <= low_high[0] <= low_high[1] <= self.delay_max_s,
                "delay_uniform_s", f"must be [min, max] with 0 <= min <= max <= delay_max_s, "
                f"got {list(low_high)}")
        gamma = self.delay_gamma
        require(len(gamma) == 2 and all(math.isfinite(g) and g > 0 for g in gamma), "delay_gamma",
                f"must be [shape, scale_s], both > 0, got {list(gamma)}")
        require(self.budget_episodes >= 0, "budget_episodes", f"must be >= 0 (0: no limit), got {self.budget_episodes}")
        require(0 <= self.seed < 2**32, "seed", f"must be in [0, 2^32), got {self.seed}")
        require(math.isfinite(self.link_timeout_s) and self.link_timeout_s > 0, "link_timeout_s", "must be > 0")
        require(math.isfinite(self.press_retry_s) and self.press_retry_s > 0, "press_retry_s", "must be > 0")
        require(self.press_max_tries >= 1, "press_max_tries", f"must be >= 1, got {self.press_max_tries}")
        require(1 <= self.press_history <= 100, "press_history", f"must be in 1..100, got {self.press_history}")
