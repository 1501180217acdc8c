"""Episode start poses and termination, shared by `follow` and `learn`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from auv_sil.sections.episode import EpisodeConfig
from autopilot_bridge.geometry import wrap_angle
from autopilot_bridge.paths import Path
from autopilot_bridge.rudder_activity import rudder_activity


@dataclass(frozen=True)
class StartPose:
    north: float
    east: float
    heading: float
    speed: float
    offset_m: float
    """Signed lateral offset from the path start (+ = starboard)."""


def pose_beside_start(path: Path, cfg: EpisodeConfig, offset: float) -> StartPose:
    """The pose `offset` m to starboard (+) or port (-) of the path start, heading along the
    path plus the configured heading error, at the configured start speed."""
    start = path.paper_point(*path.start)
    course = start.tangent_course
    return StartPose(start.north - offset * math.sin(course), start.east + offset * math.cos(course),
                     wrap_angle(course + math.radians(cfg.start_heading_error_deg)), cfg.start_speed, offset)


def start_pose(path: Path, cfg: EpisodeConfig, rng: np.random.Generator) -> StartPose:
    """A pose beside the path start: lateral offset in [min, max] (random side), heading error."""
    offset = float(rng.uniform(cfg.start_offset_min_m, cfg.start_offset_max_m))
    side = rng.random()  # always drawn, so the sequence does not depend on random_side
    if cfg.random_side and side < 0.5:
        offset = -offset
    return pose_beside_start(path, cfg, offset)


EVAL_NOISE_SEED = 900_000
"""Simulator noise seed of evaluation start i (1-based) is EVAL_NOISE_SEED + i: the learner's
greedy evaluations and `follow --eval-starts` fly exactly the same episodes."""


def fixed_start_poses(path: Path, cfg: EpisodeConfig, count: int) -> list[StartPose]:
    """Evaluation starts: the same every time, alternating sides, offsets spread over [min, max]."""
    poses = []
    for i in range(count):
        fraction = 0.5 if count <= 2 else (i // 2) / max(1, (count - 1) // 2)
        offset = cfg.start_offset_min_m + fraction * (cfg.start_offset_max_m - cfg.start_offset_min_m)
        poses.append(pose_beside_start(path, cfg, offset if i % 2 == 0 else -offset))
    return poses


SELECTION_NOISE_SEED = 910_000
"""Simulator noise seed of policy-selection start i (1-based): SELECTION_NOISE_SEED + i."""


def selection_start_poses(path: Path, cfg: EpisodeConfig, count: int) -> list[StartPose]:
    """Policy-selection starts (agent.policy_selection_starts): the two ends of the training
    offset range, on both sides (+max, -min, -max, +min, then again), never the mid-range offset
    the evaluation starts use, so the policy reported is not chosen on the starts it is judged on."""
    ends = [cfg.start_offset_max_m, -cfg.start_offset_min_m, -cfg.start_offset_max_m, cfg.start_offset_min_m]
    return [pose_beside_start(path, cfg, ends[i % len(ends)]) for i in range(count)]


LOST_MEAN_ABS_D_M = 5.0
"""A set of greedy episodes whose mean |d| is above this lost a start (LOS+PID: ~1.3 m)."""


def lost_start(terminations: str, mean_abs_d_m: float) -> bool:
    """A set of greedy episodes (an evaluation, a policy selection) lost a start: one of them did
    not reach the path end (left the corridor or hit the step cap), or their mean |d| is above
    LOST_MEAN_ABS_D_M."""
    return any(t != "path_end" for t in terminations.split()) or mean_abs_d_m > LOST_MEAN_ABS_D_M


def becomes_policy(terminations: str, mean_abs_d_m: float, kept_mean_abs_d_m: float | None, keep: str) -> bool:
    """Policy selection (agent.policy_selection_keep): whether a network that flew the selection
    starts so becomes the policy over the kept one, which flew them with kept_mean_abs_d_m (None:
    none kept, or its score unknown). It must lose none of them; keeping the best, it must also
    fly them no worse. The learner decides with this, and learner.experiment.kept_by re-judges
    a run's evaluations with it."""
    no_worse = keep == "newest" or kept_mean_abs_d_m is None or mean_abs_d_m <= kept_mean_abs_d_m
    return no_worse and not lost_start(terminations, mean_abs_d_m)


def fly_episode(bridge, policy: Callable[[Any], float], pose: StartPose, cfg: EpisodeConfig,
                noise_seed: int = 0) -> dict[str, Any]:
    """One episode under a fixed policy (obs -> rudder rad), no learning: the evaluation metrics
    (mean |d|, RMS true cross-track error, rudder travel and reversals) the follow baseline and
    greedy evaluations share."""
    obs = bridge.begin_episode(pose.north, pose.east, pose.heading, pose.speed, noise_seed)
    abs_d, xte_sq, steps, reason = [], [], 0, None
    rudder = [bridge.rudder_rad]  # as commanded, after the safety limits
    while reason is None:
        obs = bridge.step(policy(obs))
        steps += 1
        rudder.append(bridge.rudder_rad)
        abs_d.append(abs(obs.d))
        if obs.truth_cross_track is not None:
            xte_sq.append(obs.truth_cross_track ** 2)
        reason = termination(obs.d, obs.finished, steps, cfg, obs.breach)
    if reason == "geofence":
        bridge.stop_control(obs.breach or "geofence")
    return {"steps": steps, "termination": reason, "start_offset_m": round(pose.offset_m, 3),
            "mean_abs_d_m": round(float(np.mean(abs_d)), 4),
            "rms_cross_track_m": round(math.sqrt(float(np.mean(xte_sq))), 4) if xte_sq else None,
            **rudder_activity(rudder, bridge.config.link.control_period_s)}


def termination(d: float, finished: bool, steps: int, cfg: EpisodeConfig, breach: str | None) -> str | None:
    """Why the episode ends now (the paper's ifend), or None. 'step_limit' is a truncation."""
    if breach is not None:
        return "geofence"
    if finished:
        return "path_end"
    if abs(d) > cfg.corridor_m:
        return "corridor"
    if steps >= cfg.max_steps:
        return "step_limit"
    return None
