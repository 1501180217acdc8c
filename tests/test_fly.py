"""A trained policy off the training stack: `auv-sil export` writes it as data, `auv-sil fly`
flies it with numpy and pymavlink alone, inside the safety envelope, and `learn --eval` flies a
checkpoint through the same code, leaving a run directory to look at later."""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from auv_sil import policy_file
from auv_sil.config import load_config
from autopilot_bridge.rudder_activity import rudder_activity
from conftest import CONFIGS, Proc, free_udp_port

SHORT = ["--set", "path.length_m=40"]


def auv_sil(cwd: Path, *args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "auv_sil", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def summary_of(done: subprocess.CompletedProcess) -> dict:
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def with_sim(cwd: Path, args: list[str], *sim_args: str, python: list[str] | None = None) -> subprocess.CompletedProcess:
    """`auv-sil ARGS --master ...` against a lockstep simulator of its own."""
    port = free_udp_port()
    sim = Proc(["sim", "--config", str(CONFIGS / "line.yaml"), "--lockstep", "--out", f"udpout:127.0.0.1:{port}",
                "--tlog", "", *sim_args], cwd=cwd)
    try:
        return subprocess.run([*(python or [sys.executable]), "-m", "auv_sil", *args, "--master",
                               f"udpin:127.0.0.1:{port}"], cwd=cwd, capture_output=True, text=True, timeout=240)
    finally:
        sim.stop()


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A 3-episode DQNE run on a 40 m line with an evaluation at its end: its run directory."""
    cwd = tmp_path_factory.mktemp("trained")
    summary_of(with_sim(cwd, ["learn", "--config", str(CONFIGS / "line.yaml"), "--agent", "dqne", "--episodes", "3",
                              "--run-dir", str(cwd / "run"), "--set", "episode.eval_every=3", *SHORT]))
    return cwd / "run"


def test_fly_and_learn_eval_fly_the_exported_policy_as_training_evaluated_it(trained, tmp_path):
    exported = summary_of(auv_sil(tmp_path, "export", str(trained), str(tmp_path / "policy.npz")))
    assert exported["bytes"] < 64 * 1024 and exported["provenance"]["episode"] == 3
    with open(trained / "eval.csv") as f:
        (evaluation,) = list(csv.DictReader(f))
    assert exported["provenance"]["evaluation"]["eval_mean_abs_d_m"] == evaluation["eval_mean_abs_d_m"]
    policy = policy_file.read(tmp_path / "policy.npz")
    assert policy.task == "line" and policy.rudder_actions_deg == (-20, -10, -5, 0, 5, 10, 20)

    flown = summary_of(with_sim(tmp_path, ["fly", "--policy", str(tmp_path / "policy.npz"),
                                           "--run-dir", str(tmp_path / "fly")]))
    evaluated = summary_of(with_sim(tmp_path, ["learn", "--config", str(CONFIGS / "line.yaml"), "--eval",
                                               str(trained / "checkpoint.pt"), "--episodes", "2",
                                               "--run-dir", str(tmp_path / "eval"), *SHORT]))
    # the same two episodes as the run's own greedy evaluation: same starts, noise, network
    for result in (flown, evaluated):
        assert result["mean_abs_d_m"] == float(evaluation["eval_mean_abs_d_m"])
        assert result["rudder_travel_deg_s"] == float(evaluation["eval_rudder_travel_deg_s"])
        assert result["envelope"]["takeovers"] == 0
    for run_dir in (tmp_path / "fly", tmp_path / "eval"):
        with open(run_dir / "episodes.csv") as f:
            assert [r["termination"] for r in csv.DictReader(f)] == evaluation["eval_terminations"].split()
        assert load_config(run_dir / "config.yaml").path.length_m == 40
        tlog = mavutil.mavlink_connection(str(run_dir / "fly.tlog"))
        assert tlog.recv_match(type="ATTITUDE") is not None  # what the vehicle said, to replay later
    # the evaluation's recording ends each episode with its figures, as a training run's does
    from test_recording import read_rrd, temporal

    rows = read_rrd(tmp_path / "eval" / "recording.learner.rrd")
    with open(tmp_path / "eval" / "episodes.csv") as f:
        episodes = list(csv.DictReader(f))
    ends = [r["TextLog:text"][0] for r in temporal(rows, "/events/learner") if " ended" in r["TextLog:text"][0]]
    assert ends == [f"episode {e['episode']} ended ({e['termination']}) after {e['steps']} steps mean |d| "
                    f"{float(e['mean_abs_d_m']):.2f} m rudder travel {float(e['rudder_travel_deg_s']):.1f} deg/s"
                    for e in episodes]
    assert [r["Scalars:scalars"][0] for r in temporal(rows, "/plots/tracking_error")] == \
        pytest.approx([float(e["mean_abs_d_m"]) for e in episodes])


def test_fly_imports_neither_torch_nor_rerun_nor_filterpy_nor_the_training_code(trained, tmp_path):
    summary_of(auv_sil(tmp_path, "export", str(trained), str(tmp_path / "policy.npz")))
    done = with_sim(tmp_path, ["fly", "--policy", str(tmp_path / "policy.npz"), "--episodes", "1",
                               "--run-dir", str(tmp_path / "fly")], python=[sys.executable, "-X", "importtime"])
    assert done.returncode == 0, done.stderr[-3000:]
    imported = {line.split("|")[-1].strip().split(".")[0] for line in done.stderr.splitlines()
                if line.startswith("import time:")}
    assert "numpy" in imported and "pymavlink" in imported and "autopilot_bridge" in imported
    assert not imported & {"torch", "rerun", "filterpy", "scipy", "learner"}


def test_a_policy_that_always_turns_one_way_is_caught_by_the_envelope(trained, tmp_path):
    # full starboard rudder whatever the state: alone it circles out of the corridor; in the
    # envelope LOS+PID takes over at each breach and the episode still reaches the path end
    policy = _exported(trained, tmp_path)
    W, b = policy.params[-1]
    b = np.zeros_like(b)
    b[-1] = 1e6
    turning = policy_file.Policy([*policy.params[:-1], (np.zeros_like(W), b)], policy.input_scale,
                                 policy.rudder_actions_deg, policy.task, policy.extended_state, policy.state_names,
                                 policy.config_yaml, {"note": "always +20 deg"})
    policy_file.write(tmp_path / "turning.npz", turning)
    caught = summary_of(with_sim(tmp_path, ["fly", "--policy", str(tmp_path / "turning.npz"), "--episodes", "1",
                                            "--run-dir", str(tmp_path / "caught")]))
    assert caught["per_episode"][0]["termination"] == "path_end"
    assert caught["envelope"]["takeovers"] >= 1
    assert set(caught["envelope"]["takeovers_by_cause"]) <= {"corridor", "course_error"}
    loose = summary_of(with_sim(tmp_path, ["fly", "--policy", str(tmp_path / "turning.npz"), "--episodes", "1",
                                           "--run-dir", str(tmp_path / "loose"), "--set", "envelope.enabled=false"]))
    assert loose["per_episode"][0]["termination"] != "path_end"
    texts = [m.text for m in _messages(tmp_path / "caught" / "fly.tlog", "STATUSTEXT")]
    assert any("LOS+PID takes over" in t for t in texts) and any("policy steers again" in t for t in texts)


def test_a_forced_offset_hands_the_rudder_to_los_pid_until_it_has_been_inside_for_the_hold_time(trained, tmp_path):
    _exported(trained, tmp_path)
    done = summary_of(with_sim(tmp_path, ["fly", "--policy", str(tmp_path / "policy.npz"), "--episodes", "1",
                                          "--run-dir", str(tmp_path / "fly"), "--set", "envelope.corridor_m=4",
                                          "--set", "envelope.hold_s=2"]))
    # the start is 10 m off the path: out of a 4 m corridor from the first step
    assert done["envelope"]["takeovers_by_cause"].get("corridor", 0) >= 1
    assert done["envelope"]["fallback_steps"] >= 20  # held at least the 2 s (20 steps) after coming inside


def test_stale_position_fixes_hand_the_rudder_to_los_pid(trained, tmp_path):
    _exported(trained, tmp_path)
    done = summary_of(with_sim(tmp_path, ["fly", "--policy", str(tmp_path / "policy.npz"), "--episodes", "1",
                                          "--run-dir", str(tmp_path / "fly"), "--set", "envelope.max_fix_age_s=1.5"],
                               "--set", "sensors.position_rate_hz=0.25"))  # a fix every 4 s
    assert done["envelope"]["takeovers_by_cause"].get("stale_telemetry", 0) >= 1


def test_the_autopilots_estimator_flags_take_the_rudder_from_the_policy(tmp_path):
    # ArduPilot's EKF_STATUS_REPORT, arriving on the real link from the vehicle's system id
    from autopilot_bridge.bridge import Bridge
    from autopilot_bridge.envelope import EKF_GPS_GLITCH, EKF_NEEDED, Envelope

    from pymavlink.dialects.v20 import ardupilotmega

    config = load_config(CONFIGS / "line.yaml", ["profile.name=ardupilot-rover"])
    port = free_udp_port()
    bridge = Bridge(config, f"udpin:127.0.0.1:{port}")
    # (a packer of ArduPilot's dialect, not mavutil's dialect switch: that is process-wide)
    vehicle, packer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), ardupilotmega.MAVLink(None, 1, 1)
    try:
        bridge.link.target_system = 1
        envelope = Envelope(config.envelope, bridge)
        bridge.ekf.initialize(0.0, 0.0, 0.0, 0.0, 1.5)
        obs = bridge.observe(0.0)
        verdicts = []
        for flags in (EKF_NEEDED, EKF_NEEDED | EKF_GPS_GLITCH, EKF_NEEDED & ~16):
            report = ardupilotmega.MAVLink_ekf_status_report_message(flags, 0.1, 0.1, 0.1, 0.1, 0.1)
            vehicle.sendto(report.pack(packer), ("127.0.0.1", port))
            deadline = 50
            while envelope._ekf_flags != flags and deadline:
                bridge.link.poll(0.05)
                deadline -= 1
            verdicts.append(envelope.violation(obs))
    finally:
        vehicle.close()
        bridge.link.close()
    assert verdicts[0] is None
    assert verdicts[1] == ("estimator", "autopilot estimator: GPS glitch")
    assert verdicts[2] == ("estimator", "autopilot estimator: no absolute position")


def test_fly_refuses_a_foreign_file_and_a_policy_for_another_task_in_one_line(trained, tmp_path):
    _exported(trained, tmp_path)
    (tmp_path / "not_a_policy.npz").write_bytes(b"PK\x03\x04 nothing")
    np.save(tmp_path / "array.npy", np.zeros(3))
    (tmp_path / "noise.npz").write_bytes(bytes(range(256)) * 4)
    np.savez(tmp_path / "objects.npz", W=np.array([{"a": 1}], dtype=object))
    for args, says in ((["--policy", str(tmp_path / "missing.npz")], "no such file"),
                       (["--policy", str(tmp_path / "noise.npz")], "not a numpy .npz archive"),
                       (["--policy", str(tmp_path / "objects.npz")], "holds pickled objects"),
                       (["--policy", str(tmp_path / "not_a_policy.npz")], "not an auv-sil policy file"),
                       (["--policy", str(tmp_path / "array.npy")], "not an auv-sil policy file"),
                       (["--policy", str(tmp_path / "policy.npz"), "--config", str(CONFIGS / "sinusoid.yaml")],
                        "trained on the line task"),
                       (["--policy", str(tmp_path / "policy.npz"), "--set", "guidance.extended_state=false"],
                        "extended_state")):
        done = auv_sil(tmp_path, "fly", *args, "--master", "udpin:127.0.0.1:1")
        assert done.returncode == 2, (args, done.stderr[-2000:])
        (line,) = done.stderr.strip().splitlines()
        assert says in line and "Traceback" not in line and "allow_pickle" not in line, line


def test_rudder_figures_of_a_known_series():
    # 10 Hz: 0, 1, 2, 1, 2 deg -> changes +1 +1 -1 +1: 4 deg over 0.4 s, two reversals in 0.4 s
    series = np.radians([0.0, 1.0, 2.0, 1.0, 2.0])
    figures = rudder_activity(series, 0.1)
    assert figures == {"rudder_travel_deg_s": 10.0, "rudder_reversals_per_min": 300.0}
    assert rudder_activity(np.radians([5.0] * 20), 0.1) == {"rudder_travel_deg_s": 0.0, "rudder_reversals_per_min": 0.0}
    # moves under the deadband never make a reversal
    assert rudder_activity(np.radians([0.0, 0.05, 0.0, 0.05]), 0.1)["rudder_reversals_per_min"] == 0.0


def _exported(trained: Path, tmp_path: Path) -> policy_file.Policy:
    summary_of(auv_sil(tmp_path, "export", str(trained), str(tmp_path / "policy.npz")))
    return policy_file.read(tmp_path / "policy.npz")


def _messages(tlog: Path, kind: str) -> list:
    conn = mavutil.mavlink_connection(str(tlog))
    out = []
    while (msg := conn.recv_match(type=kind)) is not None:
        out.append(msg)
    return out


@pytest.mark.slow
def test_fly_runs_from_a_fresh_venv_with_the_small_dependency_set_alone(trained, tmp_path):
    """requirements-fly.txt and the project without its dependencies: no torch, rerun or filterpy
    in the venv at all, and fly still flies (minutes: pip fetches numpy and pymavlink)."""
    from conftest import REPO

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "-q"]
    subprocess.run([*pip, "-r", str(REPO / "requirements-fly.txt")], check=True, timeout=600)
    subprocess.run([*pip, "--no-deps", str(REPO)], check=True, timeout=600)
    for absent in ("torch", "rerun", "filterpy", "scipy"):
        probe = subprocess.run([str(venv / "bin" / "python"), "-c", f"import {absent}"], capture_output=True)
        assert probe.returncode != 0, f"{absent} is installed in the fly venv"
    summary_of(auv_sil(tmp_path, "export", str(trained), str(tmp_path / "policy.npz")))
    flown = summary_of(with_sim(tmp_path, ["fly", "--policy", str(tmp_path / "policy.npz"), "--episodes", "1",
                                           "--run-dir", str(tmp_path / "fly")], python=[str(venv / "bin" / "python")]))
    assert flown["episodes_done"] == 1
