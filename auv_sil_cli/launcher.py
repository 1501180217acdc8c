"""`auv-sil up`: the whole stack on localhost — simulator, learner, station — as three processes.

Ports are free ones picked at start (the ground-station endpoint 14550 is kept, so MAVProxy or
QGroundControl listening there see the vehicle). Each child writes its log to
`<run_dir>/logs/<name>.log`; `up` waits until each is healthy and exits non-zero naming the
process that failed.

Stopping: when the learner finishes, a child dies, the human console quits (`Q`), or `up` gets
SIGINT (Ctrl-C), SIGTERM or SIGHUP (its terminal closed), `up` stops the learner first (it ends
its step and writes its checkpoint once, while the vehicle is still there), then the others;
whatever is left after `STOP_TIMEOUT_S` is killed. Children never outlive `up`: each asks the
kernel for SIGTERM when its parent dies (`die_with_parent`), so even a SIGKILL of `up` stops them.
"""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from auv_sil.errors import RuntimeFailure
from auv_sil.processes import PARENT_ENV, child_env, die_with_parent, free_udp_port  # noqa: F401 (re-exported)

log = logging.getLogger("auv_sil.up")

STOP_TIMEOUT_S = 10.0
"""Stopping the stack: SIGINT, then SIGKILL for whatever still runs this long after. A safety net:
the learner ends its step, checkpoints and exits in 1-3 s even on a loaded machine, and killing it
sooner could cost the checkpoint."""
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class ChildFailed(RuntimeFailure):
    """A child of the stack failed to start or died: the command says which and its log's tail
    (exit 1, no traceback: it is the child's error, and its log has the rest)."""

    def __init__(self, name: str, message: str):
        self.name = name
        super().__init__(f"{name}: {message}")


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path | None

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path and self.log_path.exists() else ""

    def tail(self, lines: int = 15) -> str:
        return "\n".join(self.log_text().splitlines()[-lines:])


class Stack:
    """Starts and supervises the three processes."""

    def __init__(self, run_dir: Path):
        self.run_dir = run_dir
        (run_dir / "logs").mkdir(parents=True, exist_ok=True)
        self.children: list[Child] = []
        self.interrupted = False

    def interrupt(self, signum: int | None = None, frame: Any = None) -> None:
        """A signal handler (SIGINT/SIGTERM/SIGHUP) or a quit: the supervising loop stops."""
        self.interrupted = True

    def child(self, name: str) -> Child | None:
        return next((c for c in self.children if c.name == name), None)

    def start(self, name: str, args: list[str], foreground: bool = False) -> Child:
        """Start `python -m auv_sil ARGS`; a foreground child keeps the terminal (the console)."""
        cmd = [sys.executable, "-m", "auv_sil", *args]
        log.info("starting %s: %s", name, " ".join(cmd[2:]))
        if not foreground:
            return self.start_command(name, cmd)
        child = Child(name, subprocess.Popen(cmd, env=child_env()), None)
        self.children.append(child)
        return child

    def start_command(self, name: str, cmd: list[str], cwd: Path | None = None) -> Child:
        """Start any command in the background, its output in `<run_dir>/logs/<name>.log`."""
        log_path = self.run_dir / "logs" / f"{name}.log"
        out = open(log_path, "w")
        # own process group: a terminal Ctrl-C reaches `up` only, which stops children in order
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=child_env(), cwd=cwd, start_new_session=True)
        out.close()
        child = Child(name, proc, log_path)
        self.children.append(child)
        return child

    def wait_healthy(self, child: Child, marker: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while marker not in child.log_text() and not self.interrupted:
            if child.proc.poll() is not None:
                raise ChildFailed(child.name, f"exited with code {child.proc.returncode} while starting:\n{child.tail()}")
            if time.monotonic() > deadline:
                raise ChildFailed(child.name, f"not healthy within {timeout_s:g}s (waiting for {marker!r}):\n{child.tail()}")
            time.sleep(0.05)

    def check(self) -> None:
        """Raise if a child died with an error."""
        for child in self.children:
            code = child.proc.poll()
            if code not in (None, 0):
                raise ChildFailed(child.name, f"died with exit code {code}:\n{child.tail()}")

    def stop(self, first: str | None = None, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """SIGINT to the child named `first` and wait for it (the learner: it ends its step and
        checkpoints while the vehicle still answers), then to the others; SIGKILL stragglers
        `timeout_s` after the start. A foreground child (the console, which holds the terminal)
        is waited for before anything is logged, so no line lands on its screen."""
        deadline = time.monotonic() + timeout_s
        ordered = sorted(self.children, key=lambda c: c.name != first)
        for i, child in enumerate(ordered):
            if child.proc.poll() is None:
                child.proc.send_signal(signal.SIGINT)
            if i == 0 and first is not None:
                self._wait(child, deadline)
        for child in sorted(ordered, key=lambda c: c.log_path is not None):  # foreground first
            self._wait(child, deadline)

    def _wait(self, child: Child, deadline: float) -> None:
        try:
            child.proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            child.proc.kill()
            child.proc.wait()
            log.warning("%s did not stop within %.1f s: killed pid %d", child.name, STOP_TIMEOUT_S,
                        child.proc.pid)


def last_json(text: str) -> dict[str, Any] | None:
    for line in reversed(text.splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                return None
    return None


@dataclass(frozen=True)
class Firmware:
    """ArduPilot SITL as the vehicle (`up --firmware`): it flies our physics over its JSON backend."""

    binary: Path
    """build/sitl/bin/ardurover of an ArduPilot tree."""
    defaults: str
    """--defaults of the firmware: comma-separated parameter files."""
    timeout_s: float
    """Wall-clock bound of the firmware process (it is stopped with the stack before that)."""
    json_address: str = "127.0.0.1:9002"
    """Where the physics listens (ArduPilot's default for `--model JSON:127.0.0.1`)."""
    master: str = "tcp:127.0.0.1:5760"
    """The firmware's MAVLink port (SERIAL0), where the learner connects."""
    cruise: tuple[float, float] | None = None
    """(speed m/s, throttle %) of our vehicle's cruise, told to the firmware as its CRUISE_SPEED
    and CRUISE_THROTTLE (a parameter file after `defaults`), as a team sets them for its boat:
    the learner reads them like any ArduRover's and chooses its thrust from them."""

    physics_rate_hz: int | None = None
    """SITL's SIM_RATE_HZ: servo frames (physics steps) per simulated second; None keeps SITL's
    1200. ArduRover's own loop runs at 50 Hz (SCHED_LOOP_RATE); fewer frames is less of our
    Python physics per simulated second (docs/firmware.md: at --speedup 10 both kept up here)."""

    def learner_overrides(self) -> list[str]:
        """What the learner needs to drive the firmware (before the user's --set, which win)."""
        return ["--set", "profile.name=ardupilot-rover"]

    def command(self, speedup: float, workdir: Path) -> list[str]:
        host = self.json_address.rpartition(":")[0]
        defaults = self.defaults
        ours = ([f"CRUISE_SPEED {self.cruise[0]:g}", f"CRUISE_THROTTLE {self.cruise[1]:g}"] if self.cruise else []) + \
            ([f"SIM_RATE_HZ {self.physics_rate_hz}"] if self.physics_rate_hz else [])
        if ours:
            vehicle = workdir.resolve() / "auv-sil-vehicle.parm"  # absolute: the firmware runs in workdir
            vehicle.write_text("\n".join(ours) + "\n")
            defaults = f"{defaults},{vehicle}"
        return ["timeout", str(int(self.timeout_s)), str(self.binary), "--model", f"JSON:{host}",
                "--speedup", f"{speedup:g}", "--defaults", defaults, "-I0"]


def start_vehicle(stack: Stack, common: list[str], rec: list[str], lockstep: bool, speed: float | None,
                  learner_port: int, gcs_port: int, firmware: Firmware | None) -> tuple[Child, str]:
    """Start the vehicle: our simulator on MAVLink, or our physics under the firmware (firmware in
    the loop: the firmware's own working directory is `<run_dir>/firmware`). Returns the sim
    child and the connection string the learner uses."""
    tlog = ["--tlog", str(stack.run_dir / "sim.tlog")]  # also where the sim's recording part goes
    if firmware is None:
        clock = ["--lockstep"] if lockstep else ["--speed", str(1.0 if speed is None else speed)]
        sim = stack.start("sim", ["sim", *common, *clock, "--out", f"udpout:127.0.0.1:{learner_port}",
                                  "--out", f"udpout:127.0.0.1:{gcs_port}", *tlog, *rec])
        stack.wait_healthy(sim, "vehicle up")
        if not stack.interrupted:
            print(f"auv-sil up: vehicle for a second GCS at udpin:127.0.0.1:{gcs_port} "
                  f"(e.g. mavproxy.py --master=udpin:127.0.0.1:{gcs_port})", file=sys.stderr, flush=True)
        return sim, f"udpin:127.0.0.1:{learner_port}"
    sim = stack.start("sim", ["sim", *common, "--ardupilot-json", firmware.json_address, *tlog, *rec])
    stack.wait_healthy(sim, "ArduPilot JSON physics up")
    workdir = stack.run_dir / "firmware"
    workdir.mkdir(parents=True, exist_ok=True)
    fw = stack.start_command("firmware", firmware.command(1.0 if speed is None else speed, workdir), cwd=workdir)
    stack.wait_healthy(fw, "Waiting for connection")  # it boots when the learner connects
    print(f"auv-sil up: firmware {firmware.binary} on {firmware.master} (its log: {fw.log_path})",
          file=sys.stderr, flush=True)
    return sim, firmware.master


def supervise(stack: Stack) -> None:
    """Until the learner is done: raise if a child fails; a console that quits (`Q`) ends the run."""
    learner, station = stack.child("learner"), stack.child("station")
    while not stack.interrupted and learner is not None and learner.proc.poll() is None:
        stack.check()
        if station is not None and station.log_path is None and station.proc.poll() is not None:
            stack.interrupt()  # the trainer quit: the run ends with the console
        time.sleep(0.1)
    if not stack.interrupted:
        stack.check()


def run_up(config_path: str | None, overrides: list[str], agent: str, trainer: str, episodes: int,
           lockstep: bool, speed: float | None, run_dir: Path, gcs_port: int = 14550,
           recording_args: list[str] | None = None, resume: bool = False,
           ports: tuple[int, int] | None = None, save: Path | None = None,
           firmware: Firmware | None = None) -> dict[str, Any]:
    # The children bind seconds after we pick (imports), so concurrent `up`s must be handed
    # distinct ports by their parent (experiment does); alone, free ports are fine.
    learner_port, station_port = ports or (free_udp_port(), free_udp_port())
    from auv_sil.recording import recording_id_for

    common = (["--config", config_path] if config_path else []) + [a for o in overrides for a in ("--set", o)]
    rec = ["--set", f"recording.recording_id={recording_id_for(run_dir)}", *(recording_args or [])]
    stack = Stack(run_dir)
    previous = {s: signal.signal(s, stack.interrupt) for s in STOP_SIGNALS}
    started = time.monotonic()
    try:
        sim, master = start_vehicle(stack, common, rec, lockstep, speed, learner_port, gcs_port, firmware)
        if not stack.interrupted:
            profile = firmware.learner_overrides() if firmware else []
            learner = stack.start("learner", [
                "learn", *profile, *common, *rec, "--agent", agent, "--episodes", str(episodes),
                *(["--resume", str(run_dir)] if resume else ["--run-dir", str(run_dir)]),
                "--master", master, "--station", f"udpin:127.0.0.1:{station_port}",
                "--set", f"trainer.kind={trainer}"])
            stack.wait_healthy(learner, "link up")
        if trainer != "none" and not stack.interrupted:
            stack.start("station", ["station", *common, "--trainer", trainer,
                                    "--learner", f"udpout:127.0.0.1:{station_port}", *rec],
                        foreground=trainer == "human")
        supervise(stack)
    finally:
        stack.stop(first="learner")
        for s, handler in previous.items():
            signal.signal(s, handler)
    learner, station = stack.child("learner"), stack.child("station")
    learner_summary = last_json(learner.log_text()) if learner else None
    # Q stops the learner through the station; the learner can exit before `supervise` sees the
    # console quit, so its own word counts too: a run stopped from outside is interrupted.
    interrupted = stack.interrupted or bool(learner_summary and learner_summary.get("interrupted"))
    if interrupted:
        log.warning("interrupted: the stack is stopped")
    recording = None
    parts = sorted(run_dir.glob("recording.*.rrd"))
    if save is not None and parts:
        from auv_sil.recording import merge_parts

        recording = str(merge_parts(parts, save))
    return {
        "recording": recording or [str(p) for p in parts],
        "command": "up", "agent": agent, "trainer": trainer, "run_dir": str(run_dir),
        "interrupted": interrupted, "wall_time_s": round(time.monotonic() - started, 2),
        "learner": learner_summary,
        "station": last_json(station.log_text()) if station is not None and station.log_path else None,
        "sim": last_json(sim.log_text()),
        "firmware": str(firmware.binary) if firmware else None,
        "logs": str(run_dir / "logs"),
    }
