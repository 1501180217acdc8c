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
