"""The Gymnasium environment over the real stack: `auv-sil sim --lockstep` in a subprocess + the bridge."""

from __future__ import annotations

import gc
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from conftest import CONFIGS  # noqa: E402
from learner.gym_env import ENV_ID, AuvPathFollowingEnv  # noqa: E402

LINE = str(CONFIGS / "line.yaml")
SHORT = ["path.length_m=30", "episode.max_steps=250"]


def gone(proc) -> bool:
    return proc.poll() is not None and not Path(f"/proc/{proc.pid}").exists()


@pytest.fixture
def env():
    e = AuvPathFollowingEnv(LINE, overrides=SHORT)
    yield e
    e.close()


def test_check_env_passes_through_gym_make():
    from gymnasium.utils.env_checker import check_env

    made = gym.make(f"learner.gym_env:{ENV_ID}", config=LINE, overrides=SHORT)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            # the unwrapped env keeps its spec, so check_env also checks render modes and double close
            check_env(made.unwrapped)
        # check_env reports lesser API problems (unbounded spaces, ...) as "WARN: ..." warnings
        assert not [str(w.message) for w in caught if "WARN" in str(w.message)]
    finally:
        made.close()
    assert gone(made.unwrapped.sim_process)


def test_spaces_follow_the_config(env):
    assert env.action_space == gym.spaces.Discrete(7)
    # the default agent preset (improved) trains on the extended state: d, c, yaw rate, rudder
    assert env.observation_space.shape == (4,) and env.observation_space.dtype == np.float32
    assert env.rudder_actions_rad[0] == pytest.approx(math.radians(-20))


def test_reset_step_round_trip_terminates_on_path_end_and_truncates_at_the_step_cap(env):
    obs, info = env.reset(seed=3)
    again, info_again = env.reset(seed=3)
    assert np.array_equal(obs, again) and info == info_again  # seeded start pose and noise seed
    assert obs in env.observation_space and abs(obs[0]) >= 5.0  # start offset 5-15 m
    straight = env.rudder_actions_rad.index(0.0)
    steps, total, terminated, truncated = 0, 0.0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(straight)
        steps += 1
        total += reward
        assert obs in env.observation_space and math.isfinite(reward)
        assert info["steps"] == steps and info["truth_cross_track"] is not None
    assert terminated and not truncated and info["termination"] == "path_end"
    assert 150 <= steps < 250  # 30 m at ~1.5 m/s and 10 Hz
    with pytest.raises(RuntimeError):
        env.step(straight)

    obs, info = env.reset(options={"offset_m": 0.0})  # on the path, hard rudder: circles inside the corridor
    assert abs(obs[0]) < 0.5 and info["start_offset_m"] == 0.0
    hard = env.rudder_actions_rad.index(max(env.rudder_actions_rad))
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(hard)
    assert truncated and not terminated and info["termination"] == "step_limit" and info["steps"] == 250
    assert env.render() is None  # render_mode None; "ansi" is covered by check_env


def test_stable_baselines3_dqn_trains_on_it():
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import DQN

    torch.set_num_threads(1)  # two torch threads on a busy 2-core machine crawl
    e = AuvPathFollowingEnv(LINE, overrides=["path.length_m=30"])
    try:
        model = DQN("MlpPolicy", e, policy_kwargs={"net_arch": [64, 64]}, batch_size=64, train_freq=1,
                    gradient_steps=1, learning_starts=200, buffer_size=10_000, target_update_interval=200,
                    exploration_fraction=0.5, seed=0, device="cpu")
        assert model.learn(total_timesteps=1200) is model
        assert model.num_timesteps >= 1200
        obs, _ = e.reset(seed=0)
        action, _ = model.predict(obs, deterministic=True)
        assert e.action_space.contains(int(action))
    finally:
        e.close()
    assert gone(e.sim_process)


def test_close_stops_the_simulator_and_a_forgotten_env_does_not_leak_it():
    e = AuvPathFollowingEnv(LINE, overrides=SHORT)
    proc = e.sim_process
    assert proc.poll() is None and e.sim_pid == proc.pid
    e.reset(seed=0)
    e.step(0)
    e.close()
    assert gone(proc)
    e.close()  # idempotent

    forgotten = AuvPathFollowingEnv(LINE, overrides=SHORT)
    proc = forgotten.sim_process
    assert proc.poll() is None
    del forgotten
    gc.collect()
    assert gone(proc)


def test_the_training_docs_stable_baselines3_example_runs_as_written(tmp_path):
    """docs/training.md's example, verbatim, in a fresh interpreter: SB3 trains through the
    environment and its greedy episode flies to the path's end."""
    pytest.importorskip("stable_baselines3")
    import re
    import subprocess
    import sys

    docs = (Path(__file__).resolve().parents[1] / "docs" / "training.md").read_text()
    example = re.search(r"## Another RL library.*?```python\n(.*?)```", docs, re.S).group(1)
    done = subprocess.run([sys.executable, "-c", example], cwd=tmp_path, capture_output=True, text=True,
                          timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    termination, d = done.stdout.split()[-2:]
    # the end of the path, not how close: 1,500 steps of SB3 (seeds 0-5 all reach it, 0.9-19.5 m off)
    assert termination == "path_end" and math.isfinite(float(d)), done.stdout
