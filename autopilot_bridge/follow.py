"""`auv-sil follow`: a classic LOS+PID controller through the bridge; the baseline row."""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

from auv_sil.errors import RuntimeFailure
from autopilot_bridge.bridge import Bridge
from autopilot_bridge.controllers import LosPid
from autopilot_bridge.episodes import EVAL_NOISE_SEED, fixed_start_poses, fly_episode, start_pose
from autopilot_bridge.rudder_activity import mean_rudder_activity

log = logging.getLogger("autopilot_bridge.follow")


def run_follow(config: Any, master: str | None, episodes: int, tlog_path: str | None,
               eval_starts: bool = False) -> dict[str, Any]:
    """LOS+PID for `episodes` episodes from random starts (episode.seed), or with `eval_starts`
    from the learner's greedy-evaluation starts and noise seeds (the same episodes, for an
    apples-to-apples comparison with eval.csv)."""
    bridge = Bridge(config, master, tlog_path)
    rng = np.random.default_rng(config.episode.seed)
    g = config.guidance
    controller = LosPid(g.pid_kp, g.pid_ki, g.pid_kd, math.radians(config.safety.max_rudder_deg))
    results: list[dict[str, Any]] = []
    started = time.monotonic()
    failure: RuntimeFailure | None = None
    try:
        bridge.connect()
        dt = config.link.control_period_s
        fixed = fixed_start_poses(bridge.path, config.episode, episodes) if eval_starts else None
        for episode in range(1, episodes + 1):
            pose = fixed[episode - 1] if fixed else start_pose(bridge.path, config.episode, rng)
            controller.reset()
            result = {"episode": episode,
                      **fly_episode(bridge, lambda obs: controller(obs, dt), pose, config.episode,
                                    EVAL_NOISE_SEED + episode if fixed else 0)}
            log.info("episode %d: %s", episode, result)
            results.append(result)
    except RuntimeFailure as err:  # the episodes finished so far are kept in the summary
        failure = err
    finally:
        bridge.close()
    summary = _summary(config, bridge, results, started, str(failure) if failure else None)
    if failure is not None:
        raise RuntimeFailure(str(failure), summary) from None
    return summary


def _summary(config: Any, bridge: Bridge, results: list[dict[str, Any]], started: float,
             error: str | None = None) -> dict[str, Any]:
    rms = [r["rms_cross_track_m"] for r in results if r["rms_cross_track_m"] is not None]
    summary = {
        "command": "follow", "controller": "los-pid", "task": config.path.task,
        "lockstep": bridge.lockstep, "real_vehicle": bridge.real_vehicle, "episodes": len(results),
        "mean_abs_d_m": round(float(np.mean([r["mean_abs_d_m"] for r in results])), 4) if results else None,
        "rms_cross_track_m": round(float(np.mean(rms)), 4) if rms else None,
        **mean_rudder_activity(results),
        "wall_time_s": round(time.monotonic() - started, 2),
        "estimator": bridge.estimator_summary(),
        "refused_telemetry": dict(bridge.intake.refused),
        "link": bridge.link.summary(),
        "per_episode": results,
    }
    if bridge.vehicle_setup:
        summary["vehicle"] = {k: v for k, v in bridge.vehicle_setup.items() if k != "parameters"}
    if error is not None:
        summary["error"] = error
    return summary
