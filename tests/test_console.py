"""The trainer's console as a person uses it: `auv-sil up --trainer human` in a real terminal.

The whole stack runs (simulator, learner, console) in a pseudo-terminal read through a VT100
screen; keys are typed into it, Ctrl-C included. What is checked is what a person sees and what
is left behind: presses credited, "PAUSED" once the learner confirms, no steps while paused in
lockstep, the safe controller driving while paused in real time with no transition stored
across the pause, and quitting (Q, Ctrl-C, or `up` itself killed) leaving no process behind,
with the checkpoint written once and the summary saying the run was interrupted.
"""

from __future__ import annotations

import json
import math
import re
import signal
import socket
import subprocess
import sys
import time

import pytest

from auv_sil.connection import connection_problem
from conftest import CONFIGS, free_udp_port
from ground_station.describe import describe
from ground_station.picture import picture
from ground_station.status import Status
from processes import alive, children
from terminal import Terminal

STEP = r"step\s+(\d+)\s+vehicle time\s+([\d.]+) s"
EPISODE_STEP = r"episode\s+(\d+)\s+step\s+(\d+)\s+vehicle time"


def wait_gone(pids: list[int], timeout: float = 30.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if alive(p)]


def up_in_terminal(tmp_path, *clock: str) -> Terminal:
    return Terminal([sys.executable, "-m", "auv_sil", "up", "--config", str(CONFIGS / "line.yaml"),
                     "--agent", "dqnh", "--trainer", "human", *clock, "--episodes", "50",
                     "--gcs-port", str(free_udp_port()), "--run-dir", str(tmp_path / "run")], tmp_path)


def up_summary(term: Terminal) -> dict:
    lines = [ln for ln in term.output().replace("\r", "").splitlines() if ln.startswith('{"recording"')]
    assert lines, term.output()[-3000:]
    return json.loads(lines[-1])


def step_on_screen(term: Terminal) -> tuple[int, float]:
    found = term.wait(STEP)
    return int(found.group(1)), float(found.group(2))


def progress_on_screen(term: Terminal) -> tuple[int, int]:
    """(episode, step) on the status line: the run's progress, which goes on across episodes."""
    found = term.wait(EPISODE_STEP)
    return int(found.group(1)), int(found.group(2))


def checkpoints_written(tmp_path) -> int:
    return (tmp_path / "run" / "logs" / "learner.log").read_text().count("checkpoint written")


def test_lockstep_presses_credited_pause_takes_no_step_and_ctrl_c_stops_everything(tmp_path):
    term = up_in_terminal(tmp_path, "--lockstep")
    try:
        term.wait(r"LEARNING\s+link UP", timeout=120)
        step_on_screen(term)
        stack = children(term.proc.pid)
        assert len(stack) == 3  # sim, learner, console

        term.keys("g")
        credited = term.wait(r"ep\s+\d+ step\s+(\d+)\s+\+0\.8 good\s+credited ")
        assert int(credited.group(1)) > 0

        term.keys("p")
        term.wait(r"PAUSED \(confirmed by the learner")
        paused_at = step_on_screen(term)
        paused_progress = progress_on_screen(term)
        first = term.text()
        time.sleep(1.5)
        # The link line's "heard ... s ago" cycles with the learner's 1 Hz heartbeat, so a later
        # screen can match the first again: the redraw is judged when it is seen, not after.
        deadline = time.monotonic() + 15  # a redraw can wait on shared cores; the step never moves
        redrawn = False
        while not redrawn and time.monotonic() < deadline:
            redrawn = term.text() != first
            time.sleep(0.1)
        assert step_on_screen(term) == paused_at  # lockstep: not one step while paused
        assert redrawn  # ... and the screen goes on updating (the link line)
        term.keys("b")  # nothing is learned: the press is not sent
        term.wait(r"presses are not sent")

        term.keys("p")
        term.wait(r"\nLEARNING\s+link UP")
        # it steps again: later in the episode, or in the next one (a pause near an episode's end)
        deadline = time.monotonic() + 30
        while progress_on_screen(term) == paused_progress and time.monotonic() < deadline:
            time.sleep(0.1)
        assert progress_on_screen(term) > paused_progress

        term.keys("\x03")  # Ctrl-C: SIGINT to up and the console, from the terminal
        assert term.finish() == 0
        assert wait_gone(stack) == []
        summary = up_summary(term)
        assert summary["interrupted"] is True
        learner = summary["learner"]
        assert learner["interrupted"] is True and learner["link_losses"] == 0
        assert checkpoints_written(tmp_path) == 1
    finally:
        term.close()


def test_the_console_says_when_the_learner_evaluates_and_sends_no_press_then(tmp_path):
    # A greedy evaluation after every episode of a short path, in real time at 16x so that the
    # evaluation lasts a known time (one start: ~200 s of vehicle time, ~13 s here), longer than the
    # 3 s link timeout whatever the host's speed; 50 episodes so that training always goes on after.
    term = Terminal([sys.executable, "-m", "auv_sil", "up", "--config", str(CONFIGS / "line.yaml"),
                     "--agent", "dqnh", "--trainer", "human", "--speed", "16", "--episodes", "50",
                     "--set", "path.length_m=30", "--set", "episode.eval_every=1", "--set", "episode.eval_starts=1",
                     "--gcs-port", str(free_udp_port()), "--run-dir", str(tmp_path / "run")], tmp_path)
    try:
        term.wait(r"EVALUATING: greedy episodes, nothing is learned", timeout=180)
        term.keys("g")
        term.wait(r"evaluating: greedy episodes, nothing is learned, so presses are not sent")
        screens, started, deadline = [], time.monotonic(), time.monotonic() + 60
        while "EVALUATING" in term.text() and time.monotonic() < deadline:
            screens.append(term.text())
            time.sleep(0.2)
        evaluated_s = time.monotonic() - started
        term.wait(r"\nLEARNING\s+link UP")  # training goes on ...
        assert evaluated_s > 3.0  # (the link timeout) ...
        assert not [s for s in screens if "link DOWN" in s]  # ... and the link stayed up through the evaluation
        term.keys("Q")
        assert term.finish() == 0
        summary = up_summary(term)
        assert summary["interrupted"] is True and summary["learner"]["station_losses"] == 0
    finally:
        term.close()


def test_real_time_pause_holds_the_path_and_q_stops_the_stack(tmp_path):
    term = up_in_terminal(tmp_path, "--speed", "4")
    try:
        term.wait(r"LEARNING\s+link UP", timeout=120)
        step_on_screen(term)
        stack = children(term.proc.pid)

        term.keys("p")
        term.wait(r"PAUSED \(confirmed by the learner")
        step, time_s = step_on_screen(term)
        deadline = time.monotonic() + 30
        while step_on_screen(term)[1] < time_s + 4.0 and time.monotonic() < deadline:
            time.sleep(0.2)
        held_step, held_time_s = step_on_screen(term)
        assert held_step == step and held_time_s >= time_s + 4.0  # the vehicle moves, nothing is learned
        term.keys("p")
        term.wait(r"\nLEARNING\s+link UP")
        deadline = time.monotonic() + 30
        while step_on_screen(term)[0] <= step + 5 and time.monotonic() < deadline:
            time.sleep(0.1)

        term.keys("Q")
        assert term.finish() == 0
        assert wait_gone(stack) == []
        summary = up_summary(term)
        assert summary["interrupted"] is True and summary["learner"]["interrupted"] is True
        learner = summary["learner"]
        assert learner["paused_s"] >= 4.0
        assert learner["longest_transition_s"] < 1.0  # no stored transition spans the pause
        assert checkpoints_written(tmp_path) == 1
        sim_steps = summary["sim"]["steps"]
        assert sim_steps > learner["steps"] + 40  # the held steps: the vehicle was driven, not learned on
    finally:
        term.close()


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGHUP])
def test_children_do_not_outlive_up_killed_or_hung_up(tmp_path, signum):
    run_dir = tmp_path / "run"
    up = subprocess.Popen([sys.executable, "-m", "auv_sil", "up", "--config", str(CONFIGS / "line.yaml"),
                           "--agent", "dqne", "--trainer", "none", "--lockstep", "--episodes", "50",
                           "--set", "path.length_m=30",
                           "--gcs-port", str(free_udp_port()), "--run-dir", str(run_dir)],
                          cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        log = run_dir / "logs" / "learner.log"
        while not (log.exists() and "episode 1/50" in log.read_text()) and time.monotonic() < deadline:
            time.sleep(0.2)
        stack = children(up.pid)
        assert len(stack) == 2
        up.send_signal(signum)  # SIGHUP: its terminal closed; SIGKILL: no chance to clean up
        assert up.wait(30) == (0 if signum == signal.SIGHUP else -signal.SIGKILL)
        assert wait_gone(stack) == []  # SIGKILL: the kernel's SIGTERM on the parent's death (PR_SET_PDEATHSIG)
        assert log.read_text().count("checkpoint written") == 1
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()


def run_cli(*args: str, stdin=subprocess.DEVNULL) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "auv_sil", *args], stdin=stdin, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("args, said", [
    (["station", "--trainer", "simulated", "--learner", "udpout:127.0.0.1:99999"], "port 99999 is out of range"),
    (["station", "--trainer", "simulated", "--learner", "127.0.0.1:14560"], "no scheme: write udpin:127.0.0.1:14560"),
    (["learn", "--master", "udpin:127.0.0.1"], "has no port"),
    (["learn", "--station", "udpout::14560"], "no host to send to"),
    (["sim", "--out", "udpout:127.0.0.1:14540", "--out", "upd:127.0.0.1:14550"], "unknown scheme 'upd'"),
    (["follow", "--master", "tcp:localhost:x"], "port 'x' is not a number"),
    (["follow", "--set", "link.master=localhost:14540"], "link.master"),
    (["up", "--gcs-port", "70000"], "--gcs-port: port 70000 is out of range"),
    # well formed, but not ours to listen on (TEST-NET-1: no machine has it; the bind fails locally)
    (["learn", "--master", "udpin:192.0.2.1:14540"], "'udpin:192.0.2.1:14540': that host is not an address of this machine"),
    (["station", "--trainer", "simulated", "--learner", "udpin:192.0.2.1:14560"], "not an address of this machine"),
])
def test_a_bad_address_is_refused_in_one_line_naming_it(args, said):
    done = run_cli(*args)
    assert done.returncode == 2, done.stderr
    assert said in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr


@pytest.mark.parametrize("command", [["learn", "--master"], ["follow", "--master"]])
def test_a_port_another_program_holds_is_refused_in_one_line(command):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        address = f"udpin:127.0.0.1:{taken.getsockname()[1]}"
        done = run_cli(*command, address)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == (f"auv-sil {command[0]}: cannot open MAVLink connection {address!r}: "
                                   "that port is in use by another program")


@pytest.mark.parametrize("command", ["up", "station"])
def test_the_human_console_without_a_terminal_exits_2(command):
    done = run_cli(command, "--trainer", "human")  # stdin /dev/null, stdout a pipe (as `| tee log`)
    assert done.returncode == 2
    assert done.stderr.strip() == (f"auv-sil {command}: the human console needs a terminal (stdin and stdout "
                                   "are not one): run it in a terminal or tmux, or use --trainer simulated")


def test_connection_strings_pymavlink_would_misread_are_named():
    for good in ("udpin:0.0.0.0:14550", "udpin::14550", "udpout:127.0.0.1:14540", "tcp:localhost:5760",
                 "tcpin:0.0.0.0:5760", "udp:127.0.0.1:14550", "udpin:127.0.0.1:0", "/dev/ttyUSB0,57600", "/dev/ttyACM0", "COM3,115200",
                 "mcast:", "udpbcast:192.168.1.255:14550"):
        assert connection_problem(good) is None, good
    for bad in ("", "127.0.0.1:14560", "udpout:127.0.0.1:0", "udpout:127.0.0.1:65536", "udpin:host",
                "tcp::5760", "udpout:bad_host!:1", "serial:/dev/ttyS0", "/dev/ttyUSB0,fast", " udpin::1"):
        assert connection_problem(bad) is not None, bad


def status(t_ms: int, d: float, course_deg: float, desired_deg: float, rudder_deg: float) -> Status:
    return Status(t_ms, episode=1, step=t_ms // 100, d=d, course=math.radians(course_deg),
                  desired_course=math.radians(desired_deg), course_error=math.radians(desired_deg - course_deg),
                  rudder=math.radians(rudder_deg), path_course=math.radians(90.0), lookahead_m=10.0, tid=7)


def test_the_console_says_in_words_what_the_vehicle_does():
    # left of an eastbound path (d < 0), heading 122..112 deg while the LOS course is 105: the
    # rudder turns it to port, toward that course, and the gap and the course error both shrink
    closing = [status(1000 + 100 * i, -4.2 + 0.05 * i, 122 - i, 105, -10) for i in range(11)]
    assert describe(closing) == ["left of the path by 3.7 m, closing at 0.5 m/s",
                                 "desired course 7 deg to port, error shrinking",
                                 "rudder 10 deg to port: turning toward the desired course",
                                 "last 1 s: 11 of 11 steps toward the desired course, 0 away"]
    drifting = [status(1000 + 100 * i, 3.0 + 0.1 * i, 60 + i, 50, 15) for i in range(11)]
    assert describe(drifting) == ["right of the path by 4.0 m, drifting away at 1.0 m/s",
                                  "desired course 20 deg to port, error growing",
                                  "rudder 15 deg to starboard: turning away from the desired course",
                                  "last 1 s: 0 of 11 steps toward the desired course, 11 away"]
    steady = [status(1000 + 100 * i, 0.2, 90, 91, 0) for i in range(11)]
    assert describe(steady)[:3] == ["on the path, holding its distance", "on the desired course, error steady",
                                    "rudder amidships: going straight"]


def test_the_picture_puts_the_vehicle_on_its_side_of_the_path_with_s_ahead():
    left = picture(status(1000, -6.0, 135, 121, 0))  # left of the path, turned 45 deg to starboard
    grid = left[1:-3]
    path_row = next(i for i, row in enumerate(grid) if "---->" in row)
    vehicle_row = next(i for i, row in enumerate(grid) if "@" in row)
    assert vehicle_row < path_row  # left of the path = above it (the path runs left to right)
    assert "S" in grid[path_row] and grid[path_row].index("S") > grid[vehicle_row].index("@")
    col = grid[vehicle_row].index("@")
    assert grid[vehicle_row + 1][col + 2] == "\\"  # the nose points down-right, toward the path
    assert left[-2].endswith(" m") and left[-2].startswith("|-")
    right = picture(status(1000, 6.0, 90, 59, 0))
    rows = right[1:-3]
    assert next(i for i, r in enumerate(rows) if "@" in r) > next(i for i, r in enumerate(rows) if "---->" in r)
