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
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        if foreground:
            proc = subprocess.Popen(cmd, env=env)
            child = Child(name, proc, None)
        else:
            log_path = self.run_dir / "logs" / f"{name}.log"
            out = open(log_path, "w")
            # own process group: a terminal Ctrl-C reaches `up` only, which stops children in order
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env=env, start_new_session=True)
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


def run_up(config_path: str | None, overrides: list[str], agent: str, trainer: str, episodes: int,
           lockstep: bool, speed: float | None, run_dir: Path, gcs_port: int = 14550,
           recording_args: list[str] | None = None, resume: bool = False,
           ports: tuple[int, int] | None = None, save: Path | None = None) -> dict[str, Any]:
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
        clock = ["--lockstep"] if lockstep else ["--speed", str(speed or 1.0)]
        sim = stack.start("sim", ["sim", *common, *clock, "--out", f"udpout:127.0.0.1:{learner_port}",
                                  "--out", f"udpout:127.0.0.1:{gcs_port}", "--tlog", str(run_dir / "sim.tlog"), *rec])
        stack.wait_healthy(sim, "vehicle up")
        print(f"auv-sil up: vehicle for a second GCS at udpin:127.0.0.1:{gcs_port} "
              f"(e.g. mavproxy.py --master=udpin:127.0.0.1:{gcs_port})", file=sys.stderr, flush=True)
        learner = stack.start("learner", [
            "learn", *common, *rec, "--agent", agent, "--episodes", str(episodes),
            *(["--resume", str(run_dir)] if resume else ["--run-dir", str(run_dir)]),
            "--master", f"udpin:127.0.0.1:{learner_port}", "--station", f"udpin:127.0.0.1:{station_port}",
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
        "logs": str(run_dir / "logs"),
    }
