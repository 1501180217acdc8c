"""The learner <-> ground-station wire: human reward, its acknowledgement, learner status.

Standard common.xml messages only, so MAVProxy or a plain pymavlink script can take part:

Station -> learner
* NAMED_VALUE_FLOAT ``HUMAN_RWD``: value = human reward (+0.8, +0.5, -0.5, -0.8 by default),
  time_boot_ms = the vehicle time (ms) the trainer was looking at. A press is identified by
  (time_boot_ms, value); a retry repeats both and is acknowledged again, credited once.
* NAMED_VALUE_FLOAT ``HUMAN_NONE``: "I judged the step at time_boot_ms and give no feedback"
  (the simulated trainer in lockstep answers every step, so runs are reproducible).
* NAMED_VALUE_INT ``LRN_PAUSE`` (1 pause, 0 resume), ``LRN_SAVE`` (1: write a checkpoint now),
  ``LRN_STOP`` (1: end training now, as Ctrl-C of the learner does: the step ends, the checkpoint
  is written once, the run's summary says ``"interrupted": true``). Pause and stop are re-sent by
  the station until the learner's LRN_STATE confirms them.

Learner -> station
* NAMED_VALUE_INT ``HRWD_ACK``: time_boot_ms = the press's stamp; value = the learner's global
  step number (its transition id, counted over the whole run) the reward was credited to (>= 0),
  or a negative refusal code (`REFUSAL_CODES`). The feedback log has the episode and step too.
* NAMED_VALUE_FLOAT status, time_boot_ms = vehicle time of the step: see `STATUS_FIELDS`.
  While paused in real time the learner keeps publishing the vehicle's status (the safe
  controller's steps; STEP and TID stay those of the last learning step).
* NAMED_VALUE_INT ``LRN_STATE``: value = `LEARNING`, `PAUSED`, `STOPPED` or `EVALUATING` (greedy
  evaluation or policy-selection episodes: no status is published, nothing is learned, presses
  are refused); sent at once on every change and again with every heartbeat (1 Hz), so a station
  shows "paused" only once it is true.
"""

from __future__ import annotations

HUMAN_REWARD = "HUMAN_RWD"
HUMAN_NONE = "HUMAN_NONE"
PAUSE = "LRN_PAUSE"
SAVE = "LRN_SAVE"
ACK = "HRWD_ACK"
STOP = "LRN_STOP"
STATE = "LRN_STATE"

LEARNING, PAUSED, STOPPED, EVALUATING = 0, 1, 2, 3
STATE_NAMES = {LEARNING: "learning", PAUSED: "paused", STOPPED: "stopped", EVALUATING: "evaluating"}

ALLOWED_REWARDS = (0.8, 0.5, -0.5, -0.8)

REFUSED_VALUE, REFUSED_TOO_OLD, REFUSED_FUTURE, REFUSED_SENDER, REFUSED_NO_STEP = -1, -2, -3, -4, -5
REFUSAL_CODES = {
    REFUSED_VALUE: "value not in the allowed set",
    REFUSED_TOO_OLD: "stamped time is older than the credit window",
    REFUSED_FUTURE: "stamped time is ahead of the vehicle",
    REFUSED_SENDER: "sender is not the configured station",
    REFUSED_NO_STEP: "no learning step at that time (reset, paused or evaluating)",
}

# status name (<= 10 chars) -> what it carries
STATUS_FIELDS = {
    "EPISODE": "episode number",
    "STEP": "step within the episode",
    "EPSILON": "exploration rate",
    "D": "signed distance to P, m",
    "C": "course, rad",
    "C_D": "desired course, rad",
    "CRS_ERR": "wrap(c_d - c), rad",
    "RUDDER": "last rudder action, rad",
    "REWARD": "environment reward of the step",
    "LOSS": "last TD loss",
    "TID": "the step's transition id (HRWD_ACK's step number): ack - TID + STEP = the credited step",
    "PATH_CRS": "path tangent course at P, rad",
    "LOS_M": "distance from P to the LOS point S along the tangent, m",
}


def name_of(msg) -> str:
    """NAMED_VALUE_* name as str (pymavlink may give bytes or a NUL-padded str)."""
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode(errors="replace")
    return name.rstrip("\x00")
