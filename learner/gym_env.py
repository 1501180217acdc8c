"""A Gymnasium environment over the real stack: the bridge and `auv-sil sim`, in lockstep over MAVLink.

    import gymnasium as gym
    env = gym.make("learner.gym_env:AuvSil/PathFollowing-v0", overrides=["path.length_m=30"])
    # or: from learner.gym_env import AuvPathFollowingEnv; env = AuvPathFollowingEnv("configs/line.yaml")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    env.close()   # stops the simulator this environment started

What it is, so that other RL libraries (Stable-Baselines3, CleanRL, ...) train on exactly what
`auv-sil learn` trains on:

- action: `Discrete(n)`, index into `agent.rudder_actions_deg` (the DQN agents' action set); the
  angle goes through the bridge's safety limits and rudder profile like the learner's does.
- observation: the learner's RL state (`autopilot_bridge.features`, float32, raw SI): the paper's
  line {d, c}, sinusoid {d, c, k, c_d}, plus {yaw rate, rudder} with `guidance.extended_state`
  (on under the default agent preset, improved; `agent.preset=paper` gives the paper's). The Box is
  finite (d within 10 corridors, angles within pi, ...) and observations are clipped to it, which
  only bites far outside the corridor, where the episode has already ended.
- reward: the environment reward R of the paper (`Observation.reward`).
- terminated: path end, corridor left, geofence breach (`autopilot_bridge.episodes.termination`);
  truncated: `episode.max_steps` reached.
- seeding: `reset(seed=s)` seeds `self.np_random`, which draws every episode's start pose
  (`episodes.start_pose`, from `episode.*`) and its simulator noise seed (> 0, below 2**24 because
  it travels as a MAVLink float), so a seeded reset replays the same episode bit for bit.
  `reset(options=...)` may fix the episode instead: `{"offset_m": x}` (lateral start offset,
  + = starboard, other pose fields from `episode.*`), `{"pose": StartPose or (n, e, heading_rad,
  speed)}`, `{"noise_seed": k}`.
- info: `d`, `truth_cross_track` (m, from the simulator's ground truth; None on a real vehicle),
  `time_s` (vehicle time), `steps`, `termination` (None while running), `start_offset_m` (reset).

The simulator: with `master=None` the environment starts its own `auv-sil sim --lockstep` on a
free UDP port (the bridge binds an ephemeral udpin port first, the simulator sends to it, so two
environments never race for a port), with this environment's resolved config and no tlog, and
stops it by its PID in `close()`; a `weakref.finalize` (which also runs at interpreter exit)
stops it if `close()` is forgotten. With `master` set, it connects to that vehicle instead (any
pymavlink connection string), which must be a lockstep simulator for `reset` to place it.

This module does not import torch; it registers the id "AuvSil/PathFollowing-v0" on import
(learner/__init__ does not, so that importing the learner does not import gymnasium).
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import weakref
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from auv_sil.config import dump_config, load_config
from autopilot_bridge.bridge import Bridge, Observation
from autopilot_bridge.episodes import StartPose, start_pose, termination
from autopilot_bridge.features import state_dim
from autopilot_bridge.geometry import wrap_angle
from autopilot_bridge.link import LinkError

ENV_ID = "AuvSil/PathFollowing-v0"
TERMINAL = ("path_end", "corridor", "geofence")
NOISE_SEED_LIMIT = 1 << 24  # the noise seed travels as a float32 command parameter


def pose_at_offset(path: Any, episode_cfg: Any, offset_m: float) -> StartPose:
    """The start pose `episodes.start_pose` would draw for this signed lateral offset."""
    start = path.paper_point(*path.start)
    course = start.tangent_course
    return StartPose(start.north - offset_m * math.sin(course), start.east + offset_m * math.cos(course),
                     wrap_angle(course + math.radians(episode_cfg.start_heading_error_deg)),
                     episode_cfg.start_speed, float(offset_m))


def resolve_config(config: Any = None, overrides: list[str] | tuple[str, ...] = ()) -> Any:
    """A config object from None (defaults), a YAML path, or a config object, plus `--set` overrides."""
    if config is None or isinstance(config, (str, Path)):
        return load_config(config, list(overrides))
    if not overrides:
        return config
    with tempfile.TemporaryDirectory(prefix="auv-sil-env-") as tmp:  # re-validate through the loader
        dump_config(config, Path(tmp) / "config.yaml")
        return load_config(Path(tmp) / "config.yaml", list(overrides))


def _stop_process(proc: subprocess.Popen, tmp_dir: str | None) -> None:
    """Stop the simulator we started, by its PID: SIGINT, then SIGKILL; remove its temp dir."""
    try:
        if proc.poll() is None:
            try:
                os.kill(proc.pid, signal.SIGINT)
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5.0)
            except ProcessLookupError:
                pass
    finally:
        if tmp_dir:
            shutil.rmtree(tmp_dir, ignore_errors=True)


class AuvPathFollowingEnv(gym.Env):
    """Path following with a discrete rudder over the live MAVLink loop (see the module docstring)."""

    metadata = {"render_modes": ["ansi"], "render_fps": 10}

    def __init__(self, config: Any = None, master: str | None = None, render_mode: str | None = None,
                 *, overrides: list[str] | tuple[str, ...] = (), sim_args: list[str] | tuple[str, ...] = (),
                 start_timeout_s: float = 60.0):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.config = cfg = resolve_config(config, overrides)
        self.rudder_actions_rad = tuple(math.radians(a) for a in cfg.agent.rudder_actions_deg)
        self.action_space = spaces.Discrete(len(self.rudder_actions_rad))
        self.observation_space = self._observation_space(cfg)
        self.sim_process: subprocess.Popen | None = None
        self._finalizer: weakref.finalize | None = None
        self._tmp_dir: str | None = None
        self.bridge: Bridge | None = None
        self._closed = False
        self._steps = 0
        self._done = True
        self._last: Observation | None = None
        self._pose: StartPose | None = None
        try:
            self._open(master, list(sim_args), start_timeout_s)
        except BaseException:
            self.close()
            raise

    # ----------------------------------------------------------------- setup
    @staticmethod
    def _observation_space(cfg: Any) -> spaces.Box:
        task, extended = cfg.path.task, cfg.guidance.extended_state
        d_max = 10.0 * cfg.episode.corridor_m
        pi = np.float32(np.pi)
        if task == "sinusoid":
            low, high = [-d_max, -pi, -100.0, -pi], [d_max, pi, 100.0, pi]
        else:
            low, high = [-d_max, -pi], [d_max, pi]
        if extended:
            low, high = low + [-10.0, -np.pi / 2], high + [10.0, np.pi / 2]
        assert len(low) == state_dim(task, extended)
        return spaces.Box(np.array(low, dtype=np.float32), np.array(high, dtype=np.float32), dtype=np.float32)

    def _open(self, master: str | None, sim_args: list[str], start_timeout_s: float) -> None:
        own_sim = master is None
        if own_sim:
            master = "udpin:127.0.0.1:0"  # bind an ephemeral port now; the simulator sends to it
        self.bridge = Bridge(self.config, master)
        if own_sim:
            port = self.bridge.link.conn.port.getsockname()[1]
            self._tmp_dir = tempfile.mkdtemp(prefix="auv-sil-env-")
            config_file = Path(self._tmp_dir) / "config.yaml"
            dump_config(self.config, config_file)
            self._sim_log = Path(self._tmp_dir) / "sim.log"
            with open(self._sim_log, "wb") as log_file:
                self.sim_process = subprocess.Popen(
                    [sys.executable, "-m", "auv_sil", "sim", "--config", str(config_file), "--lockstep",
                     "--out", f"udpout:127.0.0.1:{port}", "--tlog", "", "--log-level", "WARNING", *sim_args],
                    stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT,
                    env={**os.environ, "PYTHONUNBUFFERED": "1"})
            # no reference to self here, or the finalizer would keep the environment alive
            self._finalizer = weakref.finalize(self, _stop_process, self.sim_process, self._tmp_dir)
            self._wait_for_vehicle(start_timeout_s)
        self.bridge.connect()
        if not self.bridge.lockstep:
            raise LinkError(f"{master}: the vehicle is not a lockstep simulator (start `auv-sil sim --lockstep`)")

    def _wait_for_vehicle(self, timeout_s: float) -> None:
        """Wait for the simulator's first heartbeat, failing fast if it exits."""
        deadline = time.monotonic() + timeout_s
        link = self.bridge.link
        while not link.link_up:
            if self.sim_process.poll() is not None:
                raise RuntimeError(f"auv-sil sim exited with code {self.sim_process.returncode}: "
                                   f"{self._sim_log.read_text(errors='replace')[-2000:]}")
            if time.monotonic() > deadline:
                raise LinkError(f"no heartbeat from the environment's simulator within {timeout_s:g}s")
            link.poll(0.1)

    @property
    def sim_pid(self) -> int | None:
        """PID of the simulator this environment started (None when connected to `master`)."""
        return self.sim_process.pid if self.sim_process is not None else None

    # ----------------------------------------------------------------- Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self._closed:
            raise RuntimeError("the environment is closed")
        options = options or {}
        cfg = self.config
        # always draw both, so that the sequence of episodes does not depend on the options
        pose = start_pose(self.bridge.path, cfg.episode, self.np_random)
        noise_seed = int(self.np_random.integers(1, NOISE_SEED_LIMIT))
        if "offset_m" in options:
            pose = pose_at_offset(self.bridge.path, cfg.episode, float(options["offset_m"]))
        if "pose" in options:
            p = options["pose"]
            pose = p if isinstance(p, StartPose) else StartPose(*map(float, p), offset_m=math.nan)
        if "noise_seed" in options:
            noise_seed = int(options["noise_seed"])
            if not 0 <= noise_seed < NOISE_SEED_LIMIT:
                raise ValueError(f"noise_seed must be in [0, 2**24), got {noise_seed}")
        obs = self.bridge.begin_episode(pose.north, pose.east, pose.heading, pose.speed, noise_seed)
        self._pose, self._last, self._steps, self._done = pose, obs, 0, False
        info = self._info(obs, None)
        info["start_offset_m"] = pose.offset_m
        info["noise_seed"] = noise_seed
        return self._state(obs), info

    def step(self, action: Any):
        if self._done:
            raise RuntimeError("step() after the episode ended: call reset()")
        index = int(action)
        if not 0 <= index < self.action_space.n:
            raise ValueError(f"action must be in 0..{self.action_space.n - 1}, got {action!r}")
        obs = self.bridge.step(self.rudder_actions_rad[index])
        self._steps += 1
        reason = termination(obs.d, obs.finished, self._steps, self.config.episode, obs.breach)
        if reason == "geofence":
            self.bridge.stop_control(obs.breach or "geofence")
        self._last = obs
        self._done = reason is not None
        return self._state(obs), float(obs.reward), reason in TERMINAL, reason == "step_limit", self._info(obs, reason)

    def _state(self, obs: Observation) -> np.ndarray:
        return np.clip(obs.state, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def _info(self, obs: Observation, reason: str | None) -> dict[str, Any]:
        return {"d": float(obs.d), "truth_cross_track": obs.truth_cross_track, "time_s": float(obs.time_s),
                "steps": self._steps, "termination": reason}

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        obs = self._last
        if obs is None:
            return "no episode yet\n"
        rudder = math.degrees(self.bridge.rudder_rad)
        return (f"t={obs.time_s:7.1f}s step={self._steps:5d} d={obs.d:+7.2f}m "
                f"course_err={math.degrees(obs.course_error):+7.1f}deg rudder={rudder:+5.1f}deg "
                f"R={obs.reward:+.3f}\n")

    def close(self) -> None:
        """Close the link and stop our simulator (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.bridge is not None:
                self.bridge.close()
        finally:
            if self._finalizer is not None:
                self._finalizer()  # stops the simulator by its PID, once
        super().close()


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="learner.gym_env:AuvPathFollowingEnv",
                 max_episode_steps=None, disable_env_checker=False)

__all__ = ["AuvPathFollowingEnv", "ENV_ID", "pose_at_offset", "resolve_config"]
