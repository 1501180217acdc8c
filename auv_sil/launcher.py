"""`auv-sil up`: the whole stack on localhost — simulator, learner, station — as three processes.

Ports are free ones picked at start (the ground-station endpoint 14550 is kept, so MAVProxy or
QGroundControl listening there see the vehicle). Each child writes its log to
`<run_dir>/logs/<name>.log`; `up` waits until each is healthy, forwards Ctrl-C, stops all
children cleanly when the learner finishes or one dies, and exits non-zero naming the process
that failed.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger("auv_sil.up")


_handed_out: set[int] = set()


def free_udp_port() -> int:
    """A UDP port free now and not handed out before by this process."""
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port not in _handed_out:
            _handed_out.add(port)
            return port


class ChildFailed(RuntimeError):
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

    def start(self, name: str, args: list[str], foreground: bool = False) -> Child:
        """Start `python -m auv_sil ARGS`; a foreground child keeps the terminal (the console)."""
        cmd = [sys.executable, "-m", "auv_sil", *args]
        log.info("starting %s: %s", name, " ".join(cmd[2:]))
        if not foreground:
            return self.start_command(name, cmd)
        child = Child(name, subprocess.Popen(cmd, env={**os.environ, "PYTHONUNBUFFERED": "1"}), None)
        self.children.append(child)
        return child

    def start_command(self, name: str, cmd: list[str], cwd: Path | None = None) -> Child:
        """Start any command in the background, its output in `<run_dir>/logs/<name>.log`."""
        log_path = self.run_dir / "logs" / f"{name}.log"
        out = open(log_path, "w")
        # own process group: a terminal Ctrl-C reaches `up` only, which stops children in order
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"}, cwd=cwd, start_new_session=True)
        out.close()
        child = Child(name, proc, log_path)
        self.children.append(child)
        return child

    def wait_healthy(self, child: Child, marker: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while marker not in child.log_text():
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

    def stop(self, timeout_s: float = 15.0) -> None:
        """SIGINT to every child still running (learner first: it checkpoints), then wait; kill stragglers."""
        for child in reversed(self.children):
            if child.proc.poll() is None:
                child.proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        for child in reversed(self.children):
            try:
                child.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in time: killing pid %d", child.name, child.proc.pid)
                child.proc.kill()
                child.proc.wait()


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

    def command(self, speedup: float) -> list[str]:
        host = self.json_address.rpartition(":")[0]
        return ["timeout", str(int(self.timeout_s)), str(self.binary), "--model", f"JSON:{host}",
                "--speedup", f"{speedup:g}", "--defaults", self.defaults, "-I0"]


def start_vehicle(stack: Stack, common: list[str], rec: list[str], lockstep: bool, speed: float | None,
                  learner_port: int, gcs_port: int, firmware: Firmware | None) -> tuple[Child, str]:
    """Start the vehicle: our simulator on MAVLink, or our physics under the firmware (firmware in
    the loop: the firmware's own working directory is `<run_dir>/firmware`). Returns the sim
    child and the connection string the learner uses."""
    tlog = ["--tlog", str(stack.run_dir / "sim.tlog")]  # also where the sim's recording part goes
    if firmware is None:
        clock = ["--lockstep"] if lockstep else ["--speed", str(speed or 1.0)]
        sim = stack.start("sim", ["sim", *common, *clock, "--out", f"udpout:127.0.0.1:{learner_port}",
                                  "--out", f"udpout:127.0.0.1:{gcs_port}", *tlog, *rec])
        stack.wait_healthy(sim, "vehicle up")
        print(f"auv-sil up: vehicle for a second GCS at udpin:127.0.0.1:{gcs_port} "
              f"(e.g. mavproxy.py --master=udpin:127.0.0.1:{gcs_port})", file=sys.stderr, flush=True)
        return sim, f"udpin:127.0.0.1:{learner_port}"
    sim = stack.start("sim", ["sim", *common, "--ardupilot-json", firmware.json_address, *tlog, *rec])
    stack.wait_healthy(sim, "ArduPilot JSON physics up")
    workdir = stack.run_dir / "firmware"
    workdir.mkdir(parents=True, exist_ok=True)
    fw = stack.start_command("firmware", firmware.command(speed or 1.0), cwd=workdir)
    stack.wait_healthy(fw, "Waiting for connection")  # it boots when the learner connects
    print(f"auv-sil up: firmware {firmware.binary} on {firmware.master} (its log: {fw.log_path})",
          file=sys.stderr, flush=True)
    return sim, firmware.master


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
    interrupted = False

    def on_signal(signum: int, frame: Any) -> None:
        nonlocal interrupted
        interrupted = True

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    started = time.monotonic()
    try:
        sim, master = start_vehicle(stack, common, rec, lockstep, speed, learner_port, gcs_port, firmware)
        profile = ["--set", "profile.name=ardupilot-rover"] if firmware else []  # before the user's --set
        learner = stack.start("learner", [
            "learn", *profile, *common, *rec, "--agent", agent, "--episodes", str(episodes),
            *(["--resume", str(run_dir)] if resume else ["--run-dir", str(run_dir)]),
            "--master", master, "--station", f"udpin:127.0.0.1:{station_port}",
            "--set", f"trainer.kind={trainer}"])
        stack.wait_healthy(learner, "link up")
        station = None
        if trainer != "none":
            station = stack.start("station", ["station", *common, "--trainer", trainer,
                                              "--learner", f"udpout:127.0.0.1:{station_port}", *rec],
                                  foreground=trainer == "human")
        while learner.proc.poll() is None and not interrupted:
            stack.check()
            time.sleep(0.1)
        if interrupted:
            log.warning("interrupted: stopping the stack")
        stack.check()
    finally:
        stack.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    learner_summary = last_json(learner.log_text())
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
