"""`auv-sil up`: the three processes on localhost, started, supervised and stopped by one command."""

from __future__ import annotations

import csv
import fcntl
import json
import os
import subprocess
import sys
import termios
import time

from rerun.chunk import RrdReader

from auv_sil import numerics
from conftest import AVX2_HOST, CONFIGS


def up(tmp_path, *args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "auv_sil", "up", "--config", str(CONFIGS / "line.yaml"),
                           "--set", "path.length_m=30", "--gcs-port", "14598", *args],
                          cwd=tmp_path, capture_output=True, text=True, timeout=timeout)


def test_up_trains_dqnhe_with_the_simulated_trainer_over_three_processes(tmp_path):
    run_dir = tmp_path / "run"
    done = up(tmp_path, "--agent", "dqnhe", "--trainer", "simulated", "--episodes", "2", "--run-dir", str(run_dir),
              "--save", str(tmp_path / "run.rrd"))
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["command"] == "up" and summary["learner"]["episodes_done"] == 2
    assert summary["learner"]["verdicts_missed"] == 0
    if AVX2_HOST:  # the kernel the run's numbers depend on, recorded with them
        assert summary["learner"]["blas_core"] == numerics.PINNED_CORE
    station = summary["station"]
    assert station["credited"] > 0 and station["lost"] == 0
    assert summary["sim"]["counters"]["reset"] == 2
    with open(run_dir / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert sum(int(r["human_count"]) for r in rows) == station["credited"]
    for name in ("sim", "learner", "station"):
        assert (run_dir / "logs" / f"{name}.log").exists()
    assert "udpin:127.0.0.1:14598" in done.stderr  # the second-GCS endpoint is announced
    # one recording, written by the learner and the simulator, merged into the saved file
    (store,) = RrdReader(tmp_path / "run.rrd").recordings()
    entities = {chunk.entity_path for chunk in RrdReader(tmp_path / "run.rrd").stream()}
    for entity in ("/world/path", "/world/auv/truth", "/world/auv/estimate", "/plots/d",
                   "/events/learner", "/events/sim"):
        assert entity in entities, sorted(entities)
    assert summary["recording"] == str(tmp_path / "run.rrd")


def test_up_names_the_process_that_failed(tmp_path):
    # a learner with the wrong system id is refused arming by the vehicle and exits with 1
    done = up(tmp_path, "--agent", "dqne", "--trainer", "none", "--episodes", "1",
              "--run-dir", str(tmp_path / "run"), "--set", "link.system_id=42")
    assert done.returncode == 1
    assert "learner" in done.stderr and "arm refused" in done.stderr


def test_a_seeded_run_with_the_simulated_trainer_is_the_same_run_after_run(tmp_path):
    runs = []
    for name in ("first", "second"):
        run_dir = tmp_path / name
        done = up(tmp_path, "--agent", "dqnhe", "--trainer", "simulated", "--episodes", "2",
                  "--run-dir", str(run_dir), "--set", "agent.seed=3", "--set", "episode.seed=3",
                  "--set", "trainer.seed=3")
        assert done.returncode == 0, done.stderr[-3000:]
        with open(run_dir / "metrics.csv") as f:
            metrics = [{k: v for k, v in r.items() if k not in ("wall_s", "steps_per_s")} for r in csv.DictReader(f)]
        feedback = [{k: v for k, v in json.loads(line).items() if k != "wall_time"}
                    for line in (run_dir / "human_feedback.jsonl").read_text().splitlines()]
        runs.append((metrics, feedback))
    assert runs[0][1] and runs[0] == runs[1]  # however the three processes were scheduled


def test_evaluations_longer_than_the_link_timeout_keep_the_trainer_in_step(tmp_path):
    # greedy evaluations (and policy selection) publish no status for longer than the link timeout:
    # the learner keeps the station link alive through them, so no verdict is missed, neither side
    # sees the link drop, and the extra selection episodes leave the training exactly as it was
    runs = {}
    for selection in (0, 6):
        run_dir = tmp_path / f"selection{selection}"
        done = up(tmp_path, "--agent", "dqnhe", "--trainer", "simulated", "--episodes", "2",
                  "--run-dir", str(run_dir), "--set", "trainer.link_timeout_s=2.0", "--set", "episode.eval_every=1",
                  "--set", "episode.eval_starts=6", "--set", f"agent.policy_selection_starts={selection}")
        assert done.returncode == 0, done.stderr[-3000:]
        summary = json.loads(done.stdout.strip().splitlines()[-1])
        assert summary["learner"]["verdicts_missed"] == 0
        assert summary["learner"]["station_losses"] == 0 and summary["station"]["link_downs"] == 0
        with open(run_dir / "metrics.csv") as f:
            metrics = [{k: v for k, v in r.items() if k not in ("wall_s", "steps_per_s")} for r in csv.DictReader(f)]
        with open(run_dir / "eval.csv") as f:
            evals = list(csv.DictReader(f))
        runs[selection] = (metrics, summary["station"]["credited"], evals)
    (plain_metrics, plain_credited, plain_evals), (metrics, credited, evals) = runs[0], runs[6]
    assert len(evals) == 2 and all(int(e["selection_steps"]) > 0 for e in evals)
    assert metrics == plain_metrics and credited == plain_credited > 0


def test_up_refuses_what_a_child_would_refuse_before_starting_anything(tmp_path):
    # each child's config is resolved in `up` as the child resolves it: the simulator and the
    # station take --set as given (beside --agent), the simulator its clock (no default for 0)
    for args, wrong in ((["--speed", "0"], "sim.speed_factor"),
                        (["--set", "agent.kind=foo"], "agent.kind"),
                        (["--trainer", "none", "--speed", "-2"], "sim.speed_factor")):
        done = up(tmp_path, *args, "--episodes", "1", "--run-dir", str(tmp_path / "run"))
        assert done.returncode == 2, (args, done.stderr[-2000:])
        (line,) = done.stderr.strip().splitlines()  # one line, before any child (no logs, no run dir)
        assert wrong in line and "config error" in line, line
        assert not (tmp_path / "run").exists()


def test_up_whose_terminal_goes_away_stops_its_children_and_exits_without_a_traceback(tmp_path):
    # `up` in a terminal (its controlling pty, as in tmux) whose other end closes, as when the tmux
    # server is killed: the kernel hangs the terminal up (SIGHUP) and every later write to it fails
    # with EIO. stderr goes to a file here so that a traceback, if any, can be read.
    master, slave = os.openpty()
    run_dir = tmp_path / "run"
    with open(tmp_path / "stderr.txt", "w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "auv_sil", "up", "--config", str(CONFIGS / "line.yaml"), "--gcs-port", "14597",
             "--agent", "dqne", "--trainer", "none", "--episodes", "50", "--run-dir", str(run_dir)],
            cwd=tmp_path, stdin=slave, stdout=slave, stderr=err, start_new_session=True,
            preexec_fn=lambda: fcntl.ioctl(0, termios.TIOCSCTTY, 0))
    os.close(slave)
    deadline = time.monotonic() + 120
    while not (run_dir / "metrics.csv").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)  # until it trains
    assert proc.poll() is None, (tmp_path / "stderr.txt").read_text()[-2000:]
    os.close(master)  # the terminal goes away
    assert proc.wait(timeout=60) == 0  # an interrupted run's usual status
    stderr = (tmp_path / "stderr.txt").read_text()
    assert "Traceback" not in stderr and "Error" not in stderr, stderr[-3000:]
    assert "interrupted" in stderr
    for name in ("sim", "learner"):  # each child stopped (the learner with its checkpoint)
        assert "Traceback" not in (run_dir / "logs" / f"{name}.log").read_text()
    assert (run_dir / "checkpoint.pt").exists()


def test_launchers_refuse_an_output_path_that_cannot_be_a_directory_before_starting_anything(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("not a directory")
    for command, flag in ((["up", "--episodes", "1", "--run-dir"], "--run-dir"),
                          (["up", "--episodes", "1", "--save"], "--save"),
                          (["experiment", "--quick", "--out"], "--out"),
                          (["learn", "--episodes", "1", "--run-dir"], "--run-dir")):
        target = str(a_file / "x.rrd") if flag == "--save" else str(a_file)
        done = subprocess.run([sys.executable, "-m", "auv_sil", *command, target], cwd=tmp_path,
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2, (command, done.stderr[-2000:])
        (line,) = done.stderr.strip().splitlines()
        assert flag in line and "is not a directory" in line, line
