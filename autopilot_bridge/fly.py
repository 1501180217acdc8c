"""Fly a trained policy greedily on any MAVLink vehicle: `auv-sil fly` and `learn --eval`.

numpy and pymavlink only (no torch, rerun, filterpy or training code): this is what runs on a
companion computer. The episodes start from the learner's evaluation starts (with their noise
seeds on our simulator; a real vehicle drives back to each start), inside the safety envelope
(autopilot_bridge/envelope.py) unless `envelope.enabled` is false. The run directory gets what
a training run's has for these episodes: config.yaml (resolved), episodes.csv (a row per
episode), fly.tlog (every MAVLink frame both ways), and the recording when the caller records.
"""

from __future__ import annotations

import csv
import logging
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from auv_sil.config import dump_config
from auv_sil.errors import RuntimeFailure
from auv_sil.policy_file import Policy
from autopilot_bridge.bridge import Bridge
from autopilot_bridge.envelope import Envelope
from autopilot_bridge.episodes import EVAL_NOISE_SEED, fixed_start_poses, fly_episode
from autopilot_bridge.rudder_activity import mean_rudder_activity

log = logging.getLogger("autopilot_bridge.fly")

EPISODES = ["episode", "steps", "termination", "start_offset_m", "mean_abs_d_m", "rms_cross_track_m",
            "rudder_travel_deg_s", "rudder_reversals_per_min", "takeovers", "fallback_steps"]
"""episodes.csv columns (takeovers: how often LOS+PID took the rudder in the episode;
fallback_steps: the steps it steered)."""

StepHook = Callable[[int, int, Any, float], None]
"""on_step(episode, step, observation, rudder rad): e.g. the recording of `learn --eval`."""
EpisodeHook = Callable[[dict[str, Any]], None]
"""on_episode(row): each episode's episodes.csv row, once it is written."""


class PolicyMismatch(ValueError):
    """The config asks for a state the policy was not trained on (one line)."""


def check_fits(policy: Policy, config: Any, where: str) -> None:
    """The policy's state is the one this config's bridge computes, else PolicyMismatch."""
    if config.path.task != policy.task:
        raise PolicyMismatch(f"{where}: the policy was trained on the {policy.task} task; the config says "
                             f"path.task={config.path.task}")
    if config.guidance.extended_state != policy.extended_state:
        raise PolicyMismatch(f"{where}: the policy's state is {'extended' if policy.extended_state else 'the paper'}'s; "
                             f"the config says guidance.extended_state={str(config.guidance.extended_state).lower()}")


def fly(config: Any, policy: Policy, master: str | None, episodes: int, run_dir: Path,
        command: str = "fly", on_step: StepHook | None = None,
        on_episode: EpisodeHook | None = None) -> dict[str, Any]:
    """Greedy episodes of `policy` from the evaluation starts; the summary (also on failure, in
    the RuntimeFailure)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    dump_config(config, run_dir / "config.yaml")
    bridge = Bridge(config, master, str(run_dir / "fly.tlog"))
    envelope = Envelope(config.envelope, bridge) if config.envelope.enabled else None
    rows: list[dict[str, Any]] = []
    failure: RuntimeFailure | None = None
    started = time.monotonic()
    cpu_s = 0.0  # the policy's own work per step: state -> rudder
    with open(run_dir / "episodes.csv", "w", newline="", buffering=1) as f:
        writer = csv.DictWriter(f, EPISODES, extrasaction="ignore")
        writer.writeheader()
        try:
            bridge.connect()
            for i, pose in enumerate(fixed_start_poses(bridge.path, config.episode, episodes), start=1):
                step, pilot, next_policy_step = [0], [policy.pilot()], [0]

                def policy_rudder(obs: Any, step: list[int] = step, pilot: list = pilot,
                                  next_policy_step: list[int] = next_policy_step) -> float:
                    nonlocal cpu_s
                    t0 = time.process_time()
                    if step[0] != next_policy_step[0]:
                        # the policy steers again after a takeover: its rule starts afresh (no
                        # hysteresis or low-pass memory of before LOS+PID steered), as the Lua script's
                        pilot[0] = policy.pilot()
                    next_policy_step[0] = step[0] + 1
                    rudder = pilot[0](obs.state)
                    cpu_s += time.process_time() - t0
                    return rudder

                def steer(obs: Any, episode: int = i) -> float:
                    rudder = envelope.steer(obs, policy_rudder) if envelope else policy_rudder(obs)
                    step[0] += 1
                    if on_step is not None:
                        on_step(episode, step[0], obs, rudder)
                    return rudder

                before = envelope.summary() if envelope else {"takeovers": 0, "fallback_steps": 0}
                if envelope:
                    envelope.begin_episode()
                row = {"episode": i, **fly_episode(bridge, steer, pose, config.episode, EVAL_NOISE_SEED + i)}
                after = envelope.summary() if envelope else before
                row["takeovers"] = after["takeovers"] - before["takeovers"]
                row["fallback_steps"] = after["fallback_steps"] - before["fallback_steps"]
                writer.writerow(row)
                rows.append(row)
                if on_episode is not None:
                    on_episode(row)
                log.info("episode %d: %d steps (%s), mean|d| %.2f m, rudder %.2f deg/s, %d takeovers", i,
                         row["steps"], row["termination"], row["mean_abs_d_m"], row["rudder_travel_deg_s"],
                         row["takeovers"])
        except RuntimeFailure as err:
            failure = err
        finally:
            bridge.close()
    steps = sum(r["steps"] for r in rows)
    rms = [r["rms_cross_track_m"] for r in rows if r["rms_cross_track_m"] is not None]
    summary = {
        "command": command, "task": config.path.task, "run_dir": str(run_dir), "episodes_done": len(rows),
        "lockstep": bridge.lockstep, "real_vehicle": bridge.real_vehicle,
        "mean_abs_d_m": round(float(np.mean([r["mean_abs_d_m"] for r in rows])), 4) if rows else None,
        "rms_cross_track_m": round(float(np.mean(rms)), 4) if rms else None,
        **mean_rudder_activity(rows),
        "envelope": envelope.summary() if envelope else None,
        "policy_cpu_us_per_step": round(1e6 * cpu_s / steps, 1) if steps else None,
        "provenance": policy.provenance,
        "wall_time_s": round(time.monotonic() - started, 2),
        "link": bridge.link.summary(),
        "per_episode": rows,
    }
    if failure is not None:
        summary["error"] = str(failure)
        raise RuntimeFailure(str(failure), summary) from None
    return summary
