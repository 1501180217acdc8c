"""The paper's RL state and environment reward.

State (paper): line {d, c}; sinusoid {d, c, k, c_d}. Choices made here, where the paper is
silent or cannot be taken literally:

- d is SIGNED (> 0 with the vehicle to starboard of the path). An unsigned d cannot tell the
  policy which way to turn; the reward uses |d|.
- c and c_d are measured from the path frame's x axis (the paper's horizontal axis) and wrapped
  to (-pi, pi], so a line in any direction gives the same state as the paper's line along x.
- waypoints (polylines): the line's {d, c} with P the nearest point and angles measured from
  the current leg (`Path.frame_course`), so each leg looks like the paper's line task and a
  line-trained policy can fly a lawnmower leg by leg. (c_d would add nothing: on a leg it is a
  function of d alone, and k is 0.)
- extended=True appends yaw rate (rad/s) and rudder angle (rad): the paper's state has neither,
  which, with the vehicle's yaw lag, caps what a policy can learn (docs/sources.md).

Values are raw SI (m, rad, rad/s); any scaling belongs to the agent.
"""

from __future__ import annotations

import numpy as np

from autopilot_bridge.geometry import wrap_angle
from autopilot_bridge.paths import Path, PathPoint

TASKS = ("line", "sinusoid", "waypoints")
_BASE_DIM = {"line": 2, "sinusoid": 4, "waypoints": 2}


def environment_reward(desired_course: float, course: float, distance: float) -> float:
    """The paper's R = -0.9 |c_d - c| + 0.1 * 2^(2 - |d|/10); angle wrapped, d in m.

    Maximum 0.4 on the path on course; the heading term reaches -0.9 pi.
    """
    return (-0.9 * abs(wrap_angle(desired_course - course))
            + 0.1 * 2.0 ** (2.0 - abs(distance) / 10.0))


STATE_SCALE = {"d": 10.0, "c": 1.0, "k": 1.0, "c_d": 1.0, "yaw_rate": 0.1, "rudder": 0.35}
"""Typical magnitude of each state component (m, rad, -, rad, rad/s, rad): 10 m is the LOS
lookahead, 0.1 rad/s about the REMUS's yaw rate at full rudder (16 m radius at 1.5 m/s), 0.35 rad
the 20 deg rudder limit. The agent's `normalise_state` divides by these."""


def state_names(task: str, extended: bool = False) -> list[str]:
    """The components of `rl_state`, in order (keys of STATE_SCALE)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r} (known: {', '.join(TASKS)})")
    names = ["d", "c", "k", "c_d"] if task == "sinusoid" else ["d", "c"]
    return names + (["yaw_rate", "rudder"] if extended else [])


def state_scale(task: str, extended: bool = False) -> list[float]:
    """STATE_SCALE for each component of `rl_state`."""
    return [STATE_SCALE[name] for name in state_names(task, extended)]


def state_dim(task: str, extended: bool = False) -> int:
    """Length of `rl_state` for `task` (line|sinusoid|waypoints)."""
    try:
        return _BASE_DIM[task] + (2 if extended else 0)
    except KeyError:
        raise ValueError(f"unknown task {task!r} (known: {', '.join(TASKS)})") from None


def rl_state(task: str, d_signed: float, course: float, slope: float, desired_course: float, *,
             frame_course: float = 0.0, extended: bool = False, yaw_rate: float = 0.0,
             rudder: float = 0.0) -> np.ndarray:
    """The state vector (float32) for `task`.

    `course` and `desired_course` are absolute (rad from north); they enter the state relative
    to `frame_course` (pass `path.frame_course(P)`: the base course for line and sinusoid).
    line / waypoints: [d, c]; sinusoid: [d, c, k, c_d]; extended adds [yaw_rate, rudder].
    """
    c = wrap_angle(course - frame_course)
    if task == "sinusoid":
        values = [d_signed, c, slope, wrap_angle(desired_course - frame_course)]
    elif task in ("line", "waypoints"):
        values = [d_signed, c]
    else:
        raise ValueError(f"unknown task {task!r} (known: {', '.join(TASKS)})")
    if extended:
        values += [yaw_rate, rudder]
    return np.array(values, dtype=np.float32)


def state_and_reward(task: str, path: Path, point: PathPoint, desired_course: float,
                     course: float, *, extended: bool = False, yaw_rate: float = 0.0,
                     rudder: float = 0.0) -> tuple[np.ndarray, float]:
    """`rl_state` and `environment_reward` for P = `point` of `path` (one call per step)."""
    d = point.signed_distance
    state = rl_state(task, d, course, point.slope, desired_course,
                     frame_course=path.frame_course(point), extended=extended,
                     yaw_rate=yaw_rate, rudder=rudder)
    return state, environment_reward(desired_course, course, d)
