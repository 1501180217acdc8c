"""Crashes: a learner killed with SIGKILL, a simulator that dies and comes back."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

from conftest import CONFIGS, Proc, client, free_udp_port, wait_for


def learner_proc(tmp_path, port, *args):
    return subprocess.Popen(
        [sys.executable, "-m", "auv_sil", "learn", "--config", str(CONFIGS / "line.yaml"),
         "--master", f"udpin:127.0.0.1:{port}", "--agent", "dqne", "--set", "agent.learning_starts=64",
         "--set", "episode.checkpoint_every=1", *args],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def rows(run_dir):
    with open(run_dir / "metrics.csv") as f:
        return list(csv.DictReader(f))


def test_killed_learner_leaves_the_rudder_neutral_and_resumes_from_its_checkpoint(tmp_path):
    learner_port, gcs_port = free_udp_port(), free_udp_port()
    gcs = client(gcs_port, system_id=254)
    sim = Proc(["sim", "--config", str(CONFIGS / "line.yaml"), "--speed", "10", "--tlog", "",
                "--out", f"udpout:127.0.0.1:{learner_port}", "--out", f"udpout:127.0.0.1:{gcs_port}",
                "--set", "sim.failsafe_timeout_s=1.0"], cwd=tmp_path)
    run_dir = tmp_path / "run"
    try:
        wait_for(gcs, "HEARTBEAT", 20)
        learner = learner_proc(tmp_path, learner_port, "--episodes", "20", "--run-dir", str(run_dir),
                               "--set", "path.length_m=20")
        deadline = time.monotonic() + 120
        while not (run_dir / "checkpoint.pt").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert (run_dir / "checkpoint.pt").exists(), learner.stderr.read() if learner.poll() else "no checkpoint"
        wait_for(gcs, "SERVO_OUTPUT_RAW", 10, lambda m: abs(m.servo1_raw - 1500) > 20)  # it steers
        os.kill(learner.pid, signal.SIGKILL)
        learner.wait()
        killed_at = time.monotonic()
        text = wait_for(gcs, "STATUSTEXT", 10, lambda m: "FAILSAFE" in m.text)
        wait_for(gcs, "SERVO_OUTPUT_RAW", 5, lambda m: abs(m.servo1_raw - 1500) <= 5)
        assert time.monotonic() - killed_at < 5  # 1 s of simulated time at x10, plus the servo
        assert "rudder neutral" in text.text
        done_before = len(rows(run_dir))
        resumed = learner_proc(tmp_path, learner_port, "--episodes", str(done_before + 2), "--resume", str(run_dir))
        out, err = resumed.communicate(timeout=240)
        assert resumed.returncode == 0, err[-3000:]
        episodes = [int(r["episode"]) for r in rows(run_dir)]
        assert episodes == list(range(1, done_before + 3))  # nothing lost, nothing twice
    finally:
        sim.stop()
        gcs.close()


def test_learner_waits_through_a_dead_simulator_and_resumes_when_one_comes_back(tmp_path):
    port = free_udp_port()
    sim_args = ["sim", "--config", str(CONFIGS / "line.yaml"), "--lockstep", "--tlog", "",
                "--out", f"udpout:127.0.0.1:{port}"]
    sim = Proc(sim_args, cwd=tmp_path)
    run_dir = tmp_path / "run"
    learner = learner_proc(tmp_path, port, "--episodes", "3", "--run-dir", str(run_dir),
                           "--set", "path.length_m=60", "--set", "link.heartbeat_timeout_s=1.0")
    second = None
    try:
        deadline = time.monotonic() + 120
        while not (run_dir / "metrics.csv").exists() or not rows(run_dir):
            assert time.monotonic() < deadline, "no episode finished"
            time.sleep(0.2)
        os.kill(sim.proc.pid, signal.SIGKILL)
        sim.proc.wait()
        time.sleep(3.0)
        assert learner.poll() is None, "the learner must wait, not exit"
        second = Proc(sim_args, cwd=tmp_path)
        out, err = learner.communicate(timeout=240)
        assert learner.returncode == 0, err[-3000:]
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["episodes_done"] == 3 and summary["link_losses"] >= 1
        assert "link lost" in err
    finally:
        if learner.poll() is None:
            learner.kill()
        for proc in (sim, second):
            if proc is not None:
                proc.stop()


def lines_of(path):
    return len(path.read_text().splitlines()) if path.exists() else 0


def wait_until(what, condition, timeout, *procs):
    deadline = time.monotonic() + timeout
    while not condition():
        for proc in procs:
            assert proc.proc.poll() is None, f"{proc.args[0]} exited: {proc.proc.stderr.read()[-3000:]}"
        assert time.monotonic() < deadline, what
        time.sleep(0.1)


def test_killed_station_training_goes_on_and_a_new_station_reconnects(tmp_path):
    """Lockstep DQNH with the simulated trainer: SIGKILL the station mid-run. The learner stops
    waiting for verdicts once the station is silent for trainer.link_timeout_s and keeps training
    (episodes keep finishing); a new station is heard, answered at its new address, and its
    human rewards are credited again (human_feedback.jsonl grows, its presses are acked)."""
    learner_port, station_port = free_udp_port(), free_udp_port()
    config = ["--config", str(CONFIGS / "line.yaml")]
    settings = ["--set", "trainer.link_timeout_s=1.5"]
    station_args = ["station", *config, "--trainer", "simulated",
                    "--learner", f"udpout:127.0.0.1:{station_port}", *settings]
    run_dir = tmp_path / "run"
    feedback_log, metrics = run_dir / "human_feedback.jsonl", run_dir / "metrics.csv"
    sim = Proc(["sim", *config, "--lockstep", "--tlog", "", "--out", f"udpout:127.0.0.1:{learner_port}"], cwd=tmp_path)
    first = Proc(station_args, cwd=tmp_path)
    learner = Proc(["learn", *config, "--agent", "dqnh", "--episodes", "100000", "--run-dir", str(run_dir),
                    "--master", f"udpin:127.0.0.1:{learner_port}", "--station", f"udpin:127.0.0.1:{station_port}",
                    "--set", "trainer.kind=simulated", "--set", "path.length_m=20",
                    "--set", "agent.learning_starts=64", *settings], cwd=tmp_path)
    second = None
    try:
        wait_until("no human reward credited", lambda: lines_of(feedback_log) >= 20, 60, sim, first, learner)
        os.kill(first.proc.pid, signal.SIGKILL)
        first.proc.wait()
        episodes_at_kill = lines_of(metrics)
        wait_until("training stopped with the station", lambda: lines_of(metrics) >= episodes_at_kill + 2, 30,
                   sim, learner)
        rewards_before = lines_of(feedback_log)
        second = Proc(station_args, cwd=tmp_path)
        wait_until("no human reward from the new station", lambda: lines_of(feedback_log) >= rewards_before + 20,
                   30, sim, learner, second)
        assert second.stop() == 0, second.stderr[-3000:]
        assert learner.stop(timeout=30) == 0, learner.stderr[-3000:]
    finally:
        for proc in (learner, second, first, sim):
            if proc is not None and proc.proc.returncode is None:
                proc.stop()
    station = second.summary()
    assert station["link"] == "up" and station["credited"] > 0 and station["lost"] == 0, station
    summary = learner.summary()
    assert summary["episodes_done"] >= episodes_at_kill + 2
    assert summary["verdicts_missed"] > 0  # the steps trained while no station answered
    # at least the kill and the return (a loaded machine can starve the station past the 1.5 s)
    assert summary["station_losses"] >= 1 and summary["station_reconnects"] >= 1
    assert "ground station silent" in learner.stderr and "ground station back" in learner.stderr
    log = [json.loads(line) for line in feedback_log.read_text().splitlines()]
    credited_again = [r for r in log[rewards_before:] if r["result"] >= 0]
    assert len(credited_again) >= max(20, station["credited"])
