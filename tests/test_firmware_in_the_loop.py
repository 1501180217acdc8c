"""Firmware in the loop with the real thing: ArduRover SITL flying the simulated REMUS.

Needs an ArduPilot tree with a SITL build (build/sitl/bin/ardurover) named by AUV_SIL_ARDUPILOT
(built outside this repository, see README "Firmware in the loop"); skipped without it. Everything
runs inside a private network namespace (`unshare -n`), bounded by timeouts: the firmware serves
MAVLink on every interface.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO

TREE = Path(os.environ.get("AUV_SIL_ARDUPILOT", ""))
FIRMWARE = TREE / "build/sitl/bin/ardurover"


def _skip_reason() -> str | None:
    if not os.environ.get("AUV_SIL_ARDUPILOT"):
        return "AUV_SIL_ARDUPILOT is not set (an ArduPilot tree with build/sitl/bin/ardurover)"
    if not FIRMWARE.exists():
        return f"{FIRMWARE} does not exist (build ArduPilot SITL rover there)"
    if shutil.which("unshare") is None or subprocess.run(["unshare", "-n", "true"]).returncode != 0:
        return "cannot make a private network namespace (unshare -n)"
    return None


pytestmark = [pytest.mark.slow, pytest.mark.skipif(_skip_reason() is not None, reason=_skip_reason() or "")]


def test_real_ardurover_boots_on_our_physics_and_drives_the_remus_where_it_is_told(tmp_path):
    result = subprocess.run(
        ["timeout", "420", "unshare", "-n", sys.executable, str(REPO / "tests/firmware_probe.py"),
         "--ardupilot", str(TREE), "--workdir", str(tmp_path), "--drive-s", "20",
         "--steering", "1700", "--throttle", "1900"],
        cwd=REPO, capture_output=True, text=True, timeout=450)
    lines = [ln for ln in result.stdout.splitlines() if ln.startswith("{")]
    assert result.returncode == 0 and lines, result.stdout[-2000:] + result.stderr[-2000:]
    probe = json.loads(lines[-1])
    assert probe["json_received"], "the firmware never parsed our state line"
    assert any("is using GPS" in t for t in probe["statustexts"]), probe["statustexts"]
    assert probe["armed"], probe["statustexts"]
    assert probe["moved_m"] > 10.0, probe  # by the firmware's own position estimate
    assert probe["yaw_change_deg"] > 10.0, probe  # RC1 above trim: a starboard turn
    sim = probe["sim"]
    assert sim["steps"] == sim["frames"] - sim["repeats"] and sim["resets"] == 0
    assert sum(sim["bad_frames"].values()) == 0


def test_up_with_the_firmware_learns_through_it(tmp_path):
    """`auv-sil up --firmware`: physics, firmware and learner in one command; a short DQNE episode."""
    run_dir = tmp_path / "run"
    script = ("ip link set lo up && exec timeout 600 " + " ".join([
        sys.executable, "-m", "auv_sil", "up", "--firmware", str(FIRMWARE), "--speed", "3",
        "--agent", "dqne", "--trainer", "none", "--episodes", "1", "--run-dir", str(run_dir),
        "--set", "path.length_m=40", "--set", "episode.max_steps=300"]))
    result = subprocess.run(["timeout", "660", "unshare", "-n", "sh", "-c", script], cwd=tmp_path,
                            capture_output=True, text=True, timeout=700)
    lines = [ln for ln in result.stdout.splitlines() if ln.startswith("{")]
    assert result.returncode == 0 and lines, result.stdout[-2000:] + result.stderr[-3000:]
    summary = json.loads(lines[-1])
    assert summary["learner"]["episodes_done"] == 1 and summary["learner"]["real_vehicle"] is True
    sim = summary["sim"]
    assert sim["mode"] == "ardupilot-json" and sim["steps"] > 10_000 and sim["resets"] == 0
    assert (run_dir / "firmware" / "eeprom.bin").exists()  # the firmware ran in its own directory
    assert (run_dir / "recording.sim.rrd").exists()  # truth from the physics, beside the learner's part


def test_the_exported_lua_policy_loads_and_steers_inside_real_ardurover(tmp_path):
    """`auv-sil export --lua` in the firmware's scripts/ (SCR_ENABLE 1): ArduRover runs it, it says
    it is loaded, and once armed in the mode it was exported for (MANUAL here: the probe holds the
    throttle by RC override) it takes the steering servo and steers along the path, by a blended,
    low-passed greedy rule."""
    import socket

    from conftest import CONFIGS

    port = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    port.bind(("127.0.0.1", 0))
    master = f"udpin:127.0.0.1:{port.getsockname()[1]}"
    port.close()
    sim = subprocess.Popen([sys.executable, "-m", "auv_sil", "sim", "--config", str(CONFIGS / "line.yaml"), "--lockstep",
                            "--out", master.replace("udpin", "udpout"), "--tlog", ""], cwd=tmp_path,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        learned = subprocess.run([sys.executable, "-m", "auv_sil", "learn", "--config", str(CONFIGS / "line.yaml"),
                                  "--agent", "dqne", "--episodes", "3", "--master", master, "--run-dir",
                                  str(tmp_path / "run"), "--set", "episode.eval_every=3", "--set", "path.length_m=40",
                                  # the greedy rule with the most Lua in it: a blend (math.exp), low-passed
                                  "--set", "agent.greedy_temperature=0.2", "--set", "agent.greedy_lowpass=0.5"],
                                 cwd=tmp_path, capture_output=True, text=True, timeout=300)
    finally:
        sim.send_signal(2)
        sim.wait(timeout=20)
    assert learned.returncode == 0, learned.stderr[-2000:]
    exported = subprocess.run([sys.executable, "-m", "auv_sil", "export", "--lua", "--lua-mode", "0",
                               str(tmp_path / "run"), str(tmp_path / "policy.lua")], capture_output=True, text=True)
    assert exported.returncode == 0, exported.stderr
    assert "local BLEND_TEMPERATURE = 0.2" in (tmp_path / "policy.lua").read_text()
    result = subprocess.run(
        ["timeout", "420", "unshare", "-n", sys.executable, str(REPO / "tests/firmware_probe.py"),
         "--ardupilot", str(TREE), "--workdir", str(tmp_path / "fw"), "--drive-s", "25",
         "--steering", "1500", "--throttle", "1900", "--lua", str(tmp_path / "policy.lua")],
        cwd=REPO, capture_output=True, text=True, timeout=450)
    lines = [ln for ln in result.stdout.splitlines() if ln.startswith("{")]
    assert result.returncode == 0 and lines, result.stdout[-2000:] + result.stderr[-2000:]
    probe = json.loads(lines[-1])
    texts = probe["statustexts"]
    assert any(t.startswith("RLP: loaded") for t in texts), texts
    assert any(t.startswith("RLP: policy steers in MANUAL") for t in texts), texts
    assert not any("error" in t.lower() and ("RLP" in t or "Lua" in t) for t in texts), texts
    print(json.dumps({k: probe[k] for k in ("servo1_us_seen", "wall_s") if k in probe}), [t for t in texts if "RLP" in t])
    assert probe["armed"] and len(probe["servo1_us_seen"]) > 1, probe  # the script moved the rudder, not RC1's 1500
