"""Shared test helpers: free UDP ports, the simulator as a real subprocess, pymavlink clients."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from auv_sil import numerics  # noqa: E402
from auv_sil.mav import mavlink, mavutil  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
AVX2_HOST = numerics.pinnable()
"""Where auv_sil.numerics pins numpy's BLAS kernel (OpenBLAS's Haswell kernels)."""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A subprocess of the stack, stopped by SIGINT at the end; keeps its output.

    The output goes to files, not pipes: nobody reads a pipe while the test runs, and a child
    that logs more than the pipe buffer (64 KiB) would block on its next write and go silent."""

    def __init__(self, args: list[str], cwd: Path):
        self.args = args
        self._out, self._err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "auv_sil", *args], cwd=cwd, stdout=self._out, stderr=self._err,
            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.stdout = self.stderr = ""

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for name, file in (("stdout", self._out), ("stderr", self._err)):
            file.seek(0)
            setattr(self, name, file.read())
        return self.proc.returncode

    def summary(self) -> dict:
        lines = [ln for ln in self.stdout.strip().splitlines() if ln.startswith("{")]
        assert lines, f"no JSON summary in stdout: {self.stdout!r} / {self.stderr[-2000:]}"
        return json.loads(lines[-1])


def client(port: int, system_id: int = 255, component_id: int = 191):
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=system_id,
                                      source_component=component_id)
    conn.mav.robust_parsing = True
    return conn


def wait_for(conn, msg_type: str | list[str], timeout: float = 10.0, condition=None):
    """Next message of a type (that meets condition), or fail the test."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=msg_type, blocking=True, timeout=0.2)
        if msg is not None and (condition is None or condition(msg)):
            return msg
    raise AssertionError(f"no {msg_type} within {timeout}s")


def command(conn, cmd: int, *params: float, target: int = 1, timeout: float = 5.0):
    p = (list(params) + [0.0] * 7)[:7]
    conn.mav.command_long_send(target, 1, cmd, 0, *p)
    return wait_for(conn, "COMMAND_ACK", timeout, lambda m: m.command == cmd)


class SimHarness:
    """`auv-sil sim` in a subprocess serving one udpout endpoint the test listens on."""

    def __init__(self, tmp_path: Path, *extra: str, config: str = "line.yaml", system_id: int = 255):
        self.port = free_udp_port()
        self.tlog = tmp_path / "sim.tlog"
        self.conn = client(self.port, system_id=system_id)
        self.proc = Proc(["sim", "--config", str(CONFIGS / config), "--out",
                          f"udpout:127.0.0.1:{self.port}", "--tlog", str(self.tlog),
                          "--set", "sim.status_report_s=0.5", *extra], cwd=tmp_path)
        self.heartbeat = wait_for(self.conn, "HEARTBEAT", 20.0)

    def close(self) -> int:
        code = self.proc.stop()
        self.conn.close()
        return code


@pytest.fixture
def sim_factory(tmp_path):
    made: list[SimHarness] = []

    def make(*extra: str, **kw) -> SimHarness:
        h = SimHarness(tmp_path, *extra, **kw)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


def mavproxy_executable() -> str:
    """The mavproxy.py of this venv (or on PATH); skips the test without it."""
    for candidate in (Path(sys.executable).parent / "mavproxy.py", shutil.which("mavproxy.py")):
        if candidate and Path(candidate).exists():
            return str(candidate)
    pytest.skip("mavproxy.py not installed")


class MavProxy:
    """MAVProxy as a relay (`--daemon --non-interactive`): --master=udpin:PORT, --out=udpout:PORT.
    Its output goes to a file (an unread pipe would block it); `stop()` returns it."""

    def __init__(self, state_dir: Path, vehicle_port: int, client_port: int, *extra: str):
        state_dir.mkdir(parents=True, exist_ok=True)
        self._out = tempfile.TemporaryFile("w+")
        self.proc = subprocess.Popen(
            [sys.executable, mavproxy_executable(), "--daemon", "--non-interactive",
             f"--master=udpin:127.0.0.1:{vehicle_port}", f"--out=udpout:127.0.0.1:{client_port}",
             f"--state-basedir={state_dir}", *extra],
            cwd=state_dir, stdin=subprocess.DEVNULL, stdout=self._out, stderr=subprocess.STDOUT, text=True)

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._out.seek(0)
        return self._out.read()

