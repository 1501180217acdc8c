"""episode.reset = los: on a vehicle with no reset, episodes start by driving back to the start."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import CONFIGS, Proc, free_udp_port


def test_follow_returns_to_the_start_by_los_instead_of_resetting(tmp_path):
    port = free_udp_port()
    sim = Proc(["sim", "--config", str(CONFIGS / "line.yaml"), "--speed", "20", "--tlog", "",
                "--out", f"udpout:127.0.0.1:{port}"], cwd=tmp_path)
    try:
        done = subprocess.run(
            [sys.executable, "-m", "auv_sil", "follow", "--config", str(CONFIGS / "line.yaml"),
             "--master", f"udpin:127.0.0.1:{port}", "--episodes", "2",
             "--set", "episode.reset=los", "--set", "path.length_m=40"],
            capture_output=True, text=True, timeout=300, cwd=tmp_path)
    finally:
        sim.stop()
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert [e["termination"] for e in summary["per_episode"]] == ["path_end", "path_end"]
    assert all(e["steps"] > 150 for e in summary["per_episode"])  # each episode flew the 40 m line
    assert "reset" not in sim.summary()["counters"]  # no SIM_RESET was ever sent


def test_a_vehicle_driven_back_begins_each_episode_on_the_start_pose_even_after_a_u_turn(tmp_path):
    """What the simulator's reset gives (the start pose, |d| = the start offset) a vehicle without
    one must reach by driving: from the path's far end, the second start is a U-turn away, and the
    episode begins only once the vehicle passes the start on the approach line, heading along it."""
    import math

    from auv_sil.config import load_config
    from autopilot_bridge.bridge import Bridge
    from autopilot_bridge.controllers import LosPid
    from autopilot_bridge.episodes import fixed_start_poses, termination
    from autopilot_bridge.geometry import wrap_angle

    port = free_udp_port()
    sim = Proc(["sim", "--config", str(CONFIGS / "line.yaml"), "--speed", "20", "--tlog", "",
                "--out", f"udpout:127.0.0.1:{port}"], cwd=tmp_path)
    config = load_config(CONFIGS / "line.yaml", ["episode.reset=los", "path.length_m=40"])
    bridge = Bridge(config, f"udpin:127.0.0.1:{port}")
    try:
        bridge.connect()
        g = config.guidance
        controller = LosPid(g.pid_kp, g.pid_ki, g.pid_kd, math.radians(config.safety.max_rudder_deg))
        for pose in fixed_start_poses(bridge.path, config.episode, 2):  # +10 m, then -10 m
            obs = bridge.begin_episode(pose.north, pose.east, pose.heading, pose.speed)
            assert abs(obs.d - pose.offset_m) <= Bridge.START_LATERAL_M + 0.5, (obs.d, pose.offset_m)
            assert abs(math.degrees(wrap_angle(obs.estimate.heading - pose.heading))) <= Bridge.START_HEADING_DEG
            steps, reason = 0, None
            while reason is None:
                obs = bridge.step(controller(obs, config.link.control_period_s))
                steps += 1
                reason = termination(obs.d, obs.finished, steps, config.episode, obs.breach)
            assert reason == "path_end"
    finally:
        bridge.close()
        sim.stop()
