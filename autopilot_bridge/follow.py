"""`auv-sil follow`: a classic LOS+PID controller through the bridge; the baseline row."""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

from autopilot_bridge.bridge import Bridge
from autopilot_bridge.controllers import LosPid
from autopilot_bridge.episodes import fly_episode, start_pose

log = logging.getLogger("autopilot_bridge.follow")


def run_follow(config: Any, master: str | None, episodes: int, tlog_path: str | None) -> dict[str, Any]:
    bridge = Bridge(config, master, tlog_path)
    rng = np.random.default_rng(config.episode.seed)
    g = config.guidance
    controller = LosPid(g.pid_kp, g.pid_ki, g.pid_kd, math.radians(config.safety.max_rudder_deg))
    results = []
    started = time.monotonic()
    try:
        bridge.connect()
        dt = config.link.control_period_s
        for episode in range(1, episodes + 1):
            pose = start_pose(bridge.path, config.episode, rng)
            controller.reset()
            result = {"episode": episode,
                      **fly_episode(bridge, lambda obs: controller(obs, dt), pose, config.episode)}
            log.info("episode %d: %s", episode, result)
            results.append(result)
    finally:
        bridge.close()
    rms = [r["rms_cross_track_m"] for r in results if r["rms_cross_track_m"] is not None]
    return {
        "command": "follow", "controller": "los-pid", "task": config.path.task,
        "lockstep": bridge.lockstep, "episodes": len(results),
        "mean_abs_d_m": round(float(np.mean([r["mean_abs_d_m"] for r in results])), 4),
        "rms_cross_track_m": round(float(np.mean(rms)), 4) if rms else None,
        "wall_time_s": round(time.monotonic() - started, 2),
        "estimator": {k: v for k, v in sorted(bridge.ekf.counters.items()) if v},
        "refused_telemetry": dict(bridge.intake.refused),
        "per_episode": results,
    }
