"""`auv-sil learn` against `auv-sil sim` over real MAVLink, as a user runs them."""

from __future__ import annotations

import csv
import shutil
import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from auv_sil import feedback
from autopilot_bridge.episodes import lost_start
from auv_sil.mav import connect, mavlink, read_messages
from conftest import CONFIGS, Proc, free_udp_port

SHORT = ["--set", "path.length_m=30", "--set", "episode.checkpoint_every=1",
         "--set", "agent.learning_starts=64"]


def start_sim(tmp_path: Path, port: int, *extra: str) -> Proc:
    return Proc(["sim", "--config", str(CONFIGS / "line.yaml"), "--lockstep", "--out",
                 f"udpout:127.0.0.1:{port}", "--tlog", "", *extra], cwd=tmp_path)


def learn(tmp_path: Path, port: int, *args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "auv_sil", "learn", "--config", str(CONFIGS / "line.yaml"),
         "--master", f"udpin:127.0.0.1:{port}", *SHORT, *args],
        cwd=tmp_path, capture_output=True, text=True, timeout=timeout)


def summary_of(done: subprocess.CompletedProcess) -> dict:
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def metrics(run_dir: Path) -> list[dict]:
    with open(run_dir / "metrics.csv") as f:
        return list(csv.DictReader(f))


@pytest.fixture
def sim(tmp_path):
    port = free_udp_port()
    proc = start_sim(tmp_path, port)
    yield port
    proc.stop()


def test_dqne_run_writes_config_metrics_checkpoint_and_tlog(tmp_path, sim):
    run_dir = tmp_path / "run"
    out = summary_of(learn(tmp_path, sim, "--agent", "dqne", "--episodes", "3", "--run-dir", str(run_dir)))
    assert out["command"] == "learn" and out["episodes_done"] == 3 and out["lockstep"] is True
    rows = metrics(run_dir)
    assert [int(r["episode"]) for r in rows] == [1, 2, 3]
    assert all(r["termination"] in ("path_end", "corridor", "step_limit") for r in rows)
    assert float(rows[-1]["mean_loss"]) > 0
    assert (run_dir / "config.yaml").exists() and (run_dir / "checkpoint.pt").exists()
    written = yaml.safe_load((run_dir / "config.yaml").read_text())["agent"]
    assert (written["preset"], written["loss"], written["n_step"]) == ("improved", "huber", 1)  # resolved
    from auv_sil.mav import mavutil
    log = mavutil.mavlink_connection(str(run_dir / "learner.tlog"))
    assert log.recv_match(type="SIM_STATE") is not None


def evaluations(run_dir: Path) -> list[dict]:
    with open(run_dir / "eval.csv") as f:
        return list(csv.DictReader(f))


# One rudder action, starts on the path: every network flies the same episode, straight to the
# path end, and passes policy selection; a step cap of 5 makes every network lose every start.
SELECTION = ["--set", "agent.policy_selection_starts=2", "--set", "episode.eval_every=1",
             "--set", "agent.rudder_actions_deg=[0.0]", "--set", "episode.start_offset_min_m=0",
             "--set", "episode.start_offset_max_m=0"]


def test_policy_selection_keeps_the_newest_network_that_loses_no_selection_start(tmp_path, sim):
    run_dir = tmp_path / "run"
    summary_of(learn(tmp_path, sim, "--agent", "dqne", "--episodes", "1", "--run-dir", str(run_dir), *SELECTION))
    out = summary_of(learn(tmp_path, sim, "--episodes", "3", "--resume", str(run_dir), "--set", "episode.max_steps=5"))
    first, second, third = evaluations(run_dir)
    assert first["selection_terminations"] == "path_end path_end" and first["policy_episode"] == "1"
    # the newest network lost its first selection start, so the second was not flown: the
    # evaluation judges episode 1's network
    assert second["selection_terminations"] == "step_limit" and second["policy_episode"] == "1"
    assert int(second["selection_steps"]) == 15 and out["policy_episode"] == 1  # 1 start, then the newest's evaluation
    assert second["newest_terminations"] == "step_limit step_limit" and first["newest_terminations"] == ""
    # the kept policy unchanged since the second evaluation is not flown again on the lockstep
    # simulator: the same figures, 0 steps flown (the newest network is flown, and loses again)
    assert third["policy_episode"] == "1" and int(second["eval_steps"]) == 10 and int(third["eval_steps"]) == 0
    keys = ("eval_mean_abs_d_m", "eval_rms_cross_track_m", "eval_terminations", "eval_rudder_travel_deg_s")
    assert [third[k] for k in keys] == [second[k] for k in keys]
    assert int(third["selection_steps"]) == 15

    from learner import checkpoint
    from learner.training import new_agent
    from auv_sil.config import load_config
    agent = new_agent(load_config(str(run_dir / "config.yaml")))
    payload = checkpoint.read(run_dir / "checkpoint.pt", agent)
    assert payload["policy"]["kept"] is True and payload["policy"]["episode"] == 1 and payload["episode"] == 3
    assert any((a != b).any() for a, b in zip(payload["policy"]["network"], payload["agent"]["q_network"]))
    flown = summary_of(learn(tmp_path, sim, "--eval", str(run_dir / "checkpoint.pt"), "--episodes", "1",
                             "--config", str(run_dir / "config.yaml")))
    assert flown["policy_episode"] == 1


def test_keeping_the_best_a_passing_network_that_flies_the_selection_starts_worse_is_not_kept(tmp_path, sim):
    run_dir = tmp_path / "run"
    summary_of(learn(tmp_path, sim, "--agent", "dqne", "--episodes", "1", "--run-dir", str(run_dir), *SELECTION))
    # resumed with a selection start 2 m off the path: the only action (rudder 0) stays off it, so
    # the newest network passes but flies the selection starts with a larger mean |d|
    off_path = ["--set", "episode.start_offset_max_m=2"]
    for keep, policy_episode in (("best", "1"), ("newest", "2")):
        resumed = tmp_path / keep
        shutil.copytree(run_dir, resumed)
        summary_of(learn(tmp_path, sim, "--episodes", "2", "--resume", str(resumed), *off_path,
                         "--set", f"agent.policy_selection_keep={keep}"))
        first, second = evaluations(resumed)
        assert lost_start(second["selection_terminations"], float(second["selection_mean_abs_d_m"])) is False
        assert float(second["selection_mean_abs_d_m"]) > float(first["selection_mean_abs_d_m"])
        assert second["policy_episode"] == policy_episode, keep


def test_after_the_last_episode_the_kept_policy_flies_the_calmest_greedy_rule_that_tracks(tmp_path, sim):
    run_dir = tmp_path / "run"
    summary_of(learn(tmp_path, sim, "--agent", "dqne", "--episodes", "2", "--run-dir", str(run_dir), *SELECTION,
                     "--set", "agent.rudder_actions_deg=[0.0, 0.5]", "--set", "agent.greedy_rule_tolerance=10",
                     "--set", "agent.greedy_rule_candidates=[blend=1, argmax, hysteresis=0.5]"))
    with open(run_dir / "greedy_rules.csv") as f:
        rules = list(csv.DictReader(f))
    # the config's rule first, each candidate once, all flown from the two selection starts after episode 2
    assert [r["greedy_rule"] for r in rules] == ["argmax", "blend=1", "hysteresis=0.5"]
    assert all(r["episode"] == "2" and r["terminations"] == "path_end path_end" and r["eligible"] == "1" for r in rules)
    (chosen,) = [r for r in rules if r["chosen"] == "1"]
    assert float(chosen["rudder_travel_deg_s"]) == min(float(r["rudder_travel_deg_s"]) for r in rules)
    first, last = evaluations(run_dir)
    assert first["eval_greedy_rule"] == "argmax" and last["eval_greedy_rule"] == chosen["greedy_rule"]
    assert int(last["selection_steps"]) > sum(int(r["steps"]) for r in rules)  # the newest's selection too
    # the config's rule is the kept network's own selection flight: not flown again on a lockstep sim
    (kept,) = [e for e in (first, last) if e["episode"] == rules[0]["policy_episode"]]
    assert rules[0]["steps"] == "0" and all(int(r["steps"]) > 0 for r in rules[1:])
    assert (rules[0]["mean_abs_d_m"], rules[0]["terminations"]) == (kept["selection_mean_abs_d_m"],
                                                                    kept["selection_terminations"])

    from learner import checkpoint
    from learner.training import new_agent
    from auv_sil.config import load_config
    agent = new_agent(load_config(str(run_dir / "config.yaml")))
    assert checkpoint.read(run_dir / "checkpoint.pt", agent)["policy"]["greedy_rule"] == chosen["greedy_rule"]
    exported = subprocess.run([sys.executable, "-m", "auv_sil", "export", str(run_dir), str(tmp_path / "p.npz")],
                              cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert summary_of(exported)["greedy_rule"] == chosen["greedy_rule"]


def test_a_greedy_rule_that_is_none_is_refused_in_one_line(tmp_path):
    from auv_sil.config import ConfigError, load_config
    done = learn(tmp_path, 9, "--agent", "dqnhe", "--episodes", "1", "--set", "agent.greedy_rule_candidates=[calm]")
    assert done.returncode == 2, done.stderr[-2000:]
    (line,) = done.stderr.strip().splitlines()
    assert "greedy_rule_candidates" in line and "is not a greedy rule" in line and "Traceback" not in line, line
    for settings, says in ((["agent.greedy_rule_candidates=[blend=2]"], "blend temperature must be in [0, 1]"),
                           (["agent.greedy_lowpass=0"], "must be in (0, 1]"),
                           (["agent.greedy_temperature=0.2", "agent.greedy_hysteresis=0.1"], "hysteresis or blend, not both")):
        with pytest.raises(ConfigError) as refused:
            load_config(CONFIGS / "line.yaml", settings)
        assert says in str(refused.value) and "agent.greedy" in str(refused.value), refused.value


def test_without_policy_selection_every_evaluation_judges_the_newest_network(tmp_path, sim):
    run_dir = tmp_path / "run"
    out = summary_of(learn(tmp_path, sim, "--agent", "dqne", "--episodes", "2", "--run-dir", str(run_dir),
                           *SELECTION, "--set", "agent.policy_selection_starts=0"))
    assert [(r["policy_episode"], r["selection_terminations"]) for r in evaluations(run_dir)] == [("1", ""), ("2", "")]
    assert out["policy_episode"] == 2


def comparable(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in ("wall_s", "steps_per_s")} for r in rows]


def test_resume_continues_exactly_where_the_run_stopped(tmp_path, sim):
    # with an Adam step that shrinks per episode: the resumed run takes up the schedule where it was
    schedule = ("--set", "agent.learning_rate_end=0.0002", "--set", "agent.learning_rate_decay_episodes=4")
    straight = tmp_path / "straight"
    summary_of(learn(tmp_path, sim, "--agent", "dqne", "--episodes", "4", "--seed", "7", "--run-dir", str(straight),
                     *schedule))
    split = tmp_path / "split"
    summary_of(learn(tmp_path, sim, "--agent", "dqne", "--episodes", "2", "--seed", "7", "--run-dir", str(split),
                     *schedule))
    out = summary_of(learn(tmp_path, sim, "--episodes", "4", "--resume", str(split)))
    assert out["episodes_done"] == 4
    assert comparable(metrics(split)) == comparable(metrics(straight))


def evals(run_dir: Path) -> list[dict]:
    with open(run_dir / "eval.csv") as f:
        return list(csv.DictReader(f))


def test_a_stop_during_an_evaluation_gives_it_up_and_resume_flies_it_again(tmp_path, sim):
    # Evaluations from 6 starts (seconds here, minutes on a real vehicle): SIGINT as the first
    # one begins must not wait for it. The stopped run keeps its episode and none of the
    # evaluation; the resumed run flies it again and ends as the run that never stopped.
    evaluated = ("--agent", "dqne", "--seed", "7", "--set", "episode.eval_every=1", "--set", "episode.eval_starts=6")
    straight = tmp_path / "straight"
    summary_of(learn(tmp_path, sim, "--episodes", "2", "--run-dir", str(straight), *evaluated))
    split = tmp_path / "split"
    proc = Proc(["learn", "--config", str(CONFIGS / "line.yaml"), "--master", f"udpin:127.0.0.1:{sim}", *SHORT,
                 "--episodes", "2", "--run-dir", str(split), *evaluated], cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        while not ((split / "metrics.csv").exists() and metrics(split)) and proc.proc.poll() is None:
            assert time.monotonic() < deadline, "no episode finished"
            time.sleep(0.05)
        stopped_at = time.monotonic()
        assert proc.stop(timeout=30) == 0
        stop_s = time.monotonic() - stopped_at
    finally:
        proc.stop()
    out = proc.summary()
    assert "given up, --resume flies it again" in proc.stderr, proc.stderr[-3000:]
    assert out["interrupted"] is True and out["episodes_done"] == 1
    assert not (split / "eval.csv").exists() and stop_s < 5.0
    assert proc.stderr.count("checkpoint written after episode 1") == 1

    resumed = summary_of(learn(tmp_path, sim, "--episodes", "2", "--resume", str(split)))
    assert resumed["episodes_done"] == 2
    assert comparable(metrics(split)) == comparable(metrics(straight))
    assert evals(split) == evals(straight)


def test_a_corrupted_checkpoint_is_refused_and_the_run_directory_untouched(tmp_path, sim):
    run_dir = tmp_path / "run"
    summary_of(learn(tmp_path, sim, "--agent", "dqne", "--episodes", "1", "--run-dir", str(run_dir)))
    (run_dir / "checkpoint.pt").write_bytes(b"not a checkpoint")
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    done = learn(tmp_path, sim, "--episodes", "2", "--resume", str(run_dir))
    assert done.returncode == 2
    assert "checkpoint" in done.stderr and "Traceback" not in done.stderr
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before


class FakeStation(threading.Thread):
    """A test's own MAVLink sender: judges every STEP status like a trainer would."""

    def __init__(self, port: int, system_id: int = 255, component_id: int = 190, bad_every: int = 0):
        super().__init__(daemon=True)
        self.conn = connect(f"udpout:127.0.0.1:{port}", system_id, component_id)
        self.acks: dict[int, int] = {}
        self.sent: dict[int, float] = {}
        self.bad_every = bad_every
        self.stop = False
        self.status: dict[str, float] = {}

    def send(self, name: str, stamp: int, value: float) -> None:
        self.conn.write(mavlink.MAVLink_named_value_float_message(stamp, name.encode(), value).pack(self.conn.mav))

    def run(self) -> None:
        n = 0
        last_hb = 0.0
        while not self.stop:
            if time.monotonic() - last_hb > 0.5:
                last_hb = time.monotonic()
                self.conn.write(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(self.conn.mav))
            msgs, _, more = read_messages(self.conn)
            if not more:
                time.sleep(0.0005)
            for msg in msgs:
                if msg.get_type() == "NAMED_VALUE_INT" and feedback.name_of(msg) == feedback.ACK:
                    self.acks[msg.time_boot_ms] = msg.value
                elif msg.get_type() == "NAMED_VALUE_FLOAT":
                    name = feedback.name_of(msg)
                    self.status[name] = msg.value
                    if name == "LOSS":  # the last field of a step's status
                        n += 1
                        good = self.status["RUDDER"] * self.status["CRS_ERR"] > 0
                        value = 0.8 if good else -0.8
                        if self.bad_every and n % self.bad_every == 0:
                            value = 0.3  # not an allowed reward: must be refused
                        if n % 2:
                            self.send(feedback.HUMAN_REWARD, msg.time_boot_ms, value)
                            self.sent[msg.time_boot_ms] = value
                        else:
                            self.send(feedback.HUMAN_NONE, msg.time_boot_ms, 0.0)


@pytest.mark.parametrize("agent", ["dqnh", "dqnhe"])
def test_human_reward_from_a_mavlink_sender_is_logged_acked_and_credited(tmp_path, sim, agent):
    station_port = free_udp_port()
    station = FakeStation(station_port, bad_every=25)
    station.start()
    run_dir = tmp_path / "run"
    try:
        out = summary_of(learn(tmp_path, sim, "--agent", agent, "--episodes", "2", "--run-dir", str(run_dir),
                               "--station", f"udpin:127.0.0.1:{station_port}",
                               "--set", "trainer.kind=simulated"))
        time.sleep(0.3)
    finally:
        station.stop = True
    assert out["verdicts_missed"] == 0
    log = [json.loads(line) for line in (run_dir / "human_feedback.jsonl").read_text().splitlines()]
    assert len(log) == len(station.sent) > 50
    refused = [r for r in log if r["result"] < 0]
    assert refused and all(r["value"] == 0.3 and r["result"] == feedback.REFUSED_VALUE for r in refused)
    credited = [r for r in log if r["result"] >= 0]
    assert all(len(r["credited"]) == 1 for r in credited)
    assert set(station.acks) == set(station.sent)  # every press answered
    rows = metrics(run_dir)
    assert sum(int(r["human_count"]) for r in rows) == len(credited)


def test_human_reward_from_another_system_is_refused(tmp_path, sim):
    station_port = free_udp_port()
    station = FakeStation(station_port, system_id=77)
    station.start()
    run_dir = tmp_path / "run"
    try:
        learn(tmp_path, sim, "--agent", "dqnh", "--episodes", "1", "--run-dir", str(run_dir),
              "--station", f"udpin:127.0.0.1:{station_port}", "--set", "trainer.kind=simulated",
              "--set", "trainer.sync_timeout_s=0.01", "--set", "path.length_m=10")
        time.sleep(0.3)
    finally:
        station.stop = True
    assert station.acks and set(station.acks.values()) == {feedback.REFUSED_SENDER}


def test_the_station_pauses_and_stops_the_learner_over_the_wire(tmp_path, sim):
    """LRN_PAUSE is confirmed by LRN_STATE and no step is taken while paused (lockstep); LRN_STOP
    ends training cleanly: one checkpoint, exit 0, "interrupted": true, LRN_STATE stopped."""
    station_port = free_udp_port()
    conn = connect(f"udpout:127.0.0.1:{station_port}", 255, 190)
    run_dir = tmp_path / "run"
    proc = Proc(["learn", "--config", str(CONFIGS / "line.yaml"), "--master", f"udpin:127.0.0.1:{sim}",
                 "--agent", "dqnh", "--episodes", "50", "--run-dir", str(run_dir),
                 "--station", f"udpin:127.0.0.1:{station_port}", "--set", "trainer.kind=human",
                 # no periodic checkpoint: exploring episodes are short, and how many end while the
                 # test pauses depends on the machine's load; the one checkpoint is the stop's
                 "--set", "episode.checkpoint_every=1000"], cwd=tmp_path)
    seen = {"state": None, "step": None}

    def listen(seconds: float, until=lambda: False) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not until():
            conn.write(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(conn.mav))
            more = True
            while more:  # every datagram waiting: the learner sends a status per step, ~1,000 a second
                msgs, _, more = read_messages(conn)
                for msg in msgs:
                    name = feedback.name_of(msg) if msg.get_type().startswith("NAMED_VALUE") else ""
                    if name == feedback.STATE:
                        seen["state"] = msg.value
                    elif name == "STEP":
                        seen["step"] = msg.value
            time.sleep(0.01)

    def command(name: str, value: int) -> None:
        conn.write(mavlink.MAVLink_named_value_int_message(0, name.encode(), value).pack(conn.mav))

    try:
        listen(120, lambda: seen["step"] is not None and seen["step"] > 20 and seen["state"] is not None)
        if seen["state"] != feedback.LEARNING:  # say what the learner did (seen once in a quiet suite run)
            running = proc.proc.poll() is None
            proc.stop()
            raise AssertionError(f"state {seen['state']}, step {seen['step']}, learner "
                                 f"{'running' if running else 'exited'}: {proc.stderr[-3000:]}")
        command(feedback.PAUSE, 1)
        listen(10, lambda: seen["state"] == feedback.PAUSED)
        assert seen["state"] == feedback.PAUSED
        listen(0.5)
        paused_step = seen["step"]
        listen(1.5)
        assert seen["step"] == paused_step  # lockstep: not a step while paused
        command(feedback.PAUSE, 0)
        listen(10, lambda: seen["state"] == feedback.LEARNING and seen["step"] != paused_step)
        assert seen["step"] != paused_step
        command(feedback.STOP, 1)
        listen(20, lambda: seen["state"] == feedback.STOPPED)
        assert seen["state"] == feedback.STOPPED
        assert proc.proc.wait(30) == 0
    finally:
        proc.stop()
        conn.close()
    out = proc.summary()
    assert out["interrupted"] is True and out["episodes_done"] < 50
    assert proc.stderr.count("checkpoint written") == 1
