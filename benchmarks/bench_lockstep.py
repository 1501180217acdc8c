#!/usr/bin/env python
"""Lockstep throughput, side by side: the UDP ceiling, the real simulator, the in-process physics.

Rows (medians over --repeats; each repeat times --steps steps after a warm-up):

  a  ping-pong ceiling  two processes over UDP on 127.0.0.1 with a bare pymavlink codec (own
                        socket, MAVLink.pack / parse_buffer): one COMMAND_LONG out, back the same
                        datagrams the simulator sends per lockstep step at its default rates
                        (the same message types, one datagram each) and a COMMAND_ACK.
  b  sim + VehicleLink  `auv-sil sim --lockstep` in a subprocess (tlog off), stepped by
                        autopilot_bridge.link.VehicleLink.step: the product's lockstep loop.
  b_tlog                the same with the simulator's tlog on (what a default run does).
  b_bare                the simulator (tlog off) stepped by the bare controller of row a, which
                        separates the simulator's cost from VehicleLink's.
  c  World.step         vehicle_sim.world.World.step in-process (physics + current + sensors).
  c_endpoint            VehicleEndpoint.step in-process: physics + telemetry built, packed and
                        sent to a socket nobody reads (no tlog); the simulator's per-step CPU
                        without receiving.

`--pin on` pins every process of a row to one core (os.sched_setaffinity); `--pin both` (the
default) measures unpinned and pinned in the same run. Writes benchmarks/results/lockstep.json.
`--profile` additionally cProfiles the CPU-only round trip (row b_cpu) and prints where the
simulator's lockstep path spends its time. `--whatif` adds rows w_*: the simulator with
benchmark-side patches (one datagram per step; a 0.02 s integration step) to size suggestions.

    /tmp/venv/bin/python benchmarks/bench_lockstep.py --steps 3000 --repeats 5
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import pstats
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine_info import machine as _machine  # noqa: E402  (benchmarks/ is sys.path[0])

os.environ.setdefault("MAVLINK20", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from auv_sil.config import load_config  # noqa: E402
from auv_sil.mav import MAV_CMD_SIM_STEP, mavlink  # noqa: E402

CONFIG = REPO / "configs" / "line.yaml"
RESULTS = REPO / "benchmarks" / "results" / "lockstep.json"
ACK_ID = mavlink.MAVLINK_MSG_ID_COMMAND_ACK


# --------------------------------------------------------------------------- helpers

def pin_core() -> int:
    return min(os.sched_getaffinity(0))


class Pinning:
    """Pins this process (and the given children) to one core for the duration of a block."""

    def __init__(self, enabled: bool, *pids: int):
        self.enabled, self.pids = enabled, pids
        self.saved = os.sched_getaffinity(0)

    def __enter__(self):
        if self.enabled:
            core = {pin_core()}
            os.sched_setaffinity(0, core)
            for pid in self.pids:
                os.sched_setaffinity(pid, core)
        return self

    def __exit__(self, *exc):
        if self.enabled:
            os.sched_setaffinity(0, self.saved)
            for pid in self.pids:
                try:
                    os.sched_setaffinity(pid, self.saved)
                except ProcessLookupError:
                    pass


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> str:
    """Stop a child we started, by its pid; returns its stdout."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out or ""


def telemetry_schedule(period_s: float) -> list[tuple[str, int]]:
    """(message kind, every how many steps) of the simulator's default streams."""
    from auv_sil.sections.sim import SimConfig

    sim = SimConfig()
    rates = [("ATTITUDE", sim.attitude_hz), ("GLOBAL_POSITION_INT", sim.global_position_hz),
             ("LOCAL_POSITION_NED", sim.local_position_hz), ("SERVO_OUTPUT_RAW", sim.servo_output_hz),
             ("SYS_STATUS", sim.sys_status_hz), ("SYSTEM_TIME", sim.system_time_hz),
             ("SIM_STATE", sim.sim_state_hz)]
    return [(kind, max(1, round(1.0 / (hz * period_s)))) for kind, hz in rates if hz > 0]


def build(kind: str, step: int):
    """A message of this kind with plausible values (what the echo server packs per step)."""
    t_ms = step * 100
    x = math.sin(step * 1e-3)
    if kind == "ATTITUDE":
        return mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, x, 0.0, 0.0, 0.01 * x)
    if kind == "GLOBAL_POSITION_INT":
        return mavlink.MAVLink_global_position_int_message(t_ms, 360000000 + step, 1205000000 - step,
                                                           -2000, -2000, 150, 3, 0, 1234)
    if kind == "LOCAL_POSITION_NED":
        return mavlink.MAVLink_local_position_ned_message(t_ms, 1.5 * step, x, 2.0, 1.5, 0.01, 0.0)
    if kind == "SERVO_OUTPUT_RAW":
        return mavlink.MAVLink_servo_output_raw_message(t_ms * 1000, 0, 1500 + step % 400, *([0] * 15))
    if kind == "SYS_STATUS":
        return mavlink.MAVLink_sys_status_message(1, 1, 1, 0, 16000, -1, -1, 0, 0, 0, 0, 0, 0)
    if kind == "SYSTEM_TIME":
        return mavlink.MAVLink_system_time_message(int(time.time() * 1e6), t_ms)
    if kind == "SIM_STATE":
        return mavlink.MAVLink_sim_state_message(1.0, 0.0, 0.0, x, 0.0, 0.0, x, 0.0, 0.0, 0.0, 0.0,
                                                 0.0, 0.01, 36.0, 120.5, 0.0, 0.0, 0.0, 1.5, 0.0,
                                                 0.0, 360000000 + step, 1205000000 - step)
    raise ValueError(kind)


def codec(system_id: int, component_id: int):
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


def pack(msg, mav) -> bytes:
    """Pack with the next sequence number (MAVLink.send does this; msg.pack alone does not)."""
    frame = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return frame


# --------------------------------------------------------------------------- row a: echo server
class EchoServer:
    """Answers each COMMAND_LONG like a lockstep simulator would, with no physics: the step's
    telemetry (one datagram per message, or all in one datagram if `batched`), then the ack."""

    def __init__(self, batched: bool = False, period_s: float = 0.1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.batched = batched
        self.mav = codec(1, 1)
        self.schedule = telemetry_schedule(period_s)
        self.step = 0

    def serve_one(self) -> None:
        data, addr = self.sock.recvfrom(4096)
        for msg in self.mav.parse_buffer(data) or []:
            if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
                continue
            frame = int(msg.param1)
            if frame == self.step + 1:
                self.step = frame
            frames = []
            if frame >= 0:
                frames = [pack(build(kind, self.step), self.mav)
                          for kind, every in self.schedule if self.step % every == 0]
            frames.append(pack(mavlink.MAVLink_command_ack_message(
                msg.command, 0, 0, self.step, msg.get_srcSystem(), msg.get_srcComponent()), self.mav))
            if self.batched:
                self.sock.sendto(b"".join(frames), addr)
            else:
                for f in frames:
                    self.sock.sendto(f, addr)


def echo_server_main(batched: bool) -> None:
    """Child process of rows a / a_batched."""
    server = EchoServer(batched)
    print(server.port, flush=True)
    signal.signal(signal.SIGINT, lambda *_: sys.exit(0))
    while True:
        server.serve_one()


# --------------------------------------------------------------------------- bare controller
class BareController:
    """A minimal lockstep controller: own UDP socket, pymavlink codec, no mavutil.

    Listens like a udpin (the simulator's udpout sends to it first) or sends to a known address.
    step() sends SIM_STEP for the next frame and reads datagrams until its COMMAND_ACK; resends
    on a timeout (a lost datagram).
    """

    def __init__(self, port: int = 0, peer: tuple[str, int] | None = None, timeout_s: float = 0.2):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(timeout_s)
        self.port = self.sock.getsockname()[1]
        self.peer = peer
        self.mav = codec(255, 191)
        self.frame = 0
        self.datagrams = 0
        self.resends = 0

    def wait_peer(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.peer is None:
            if time.monotonic() > deadline:
                raise RuntimeError("no datagram from the simulator")
            try:
                _, self.peer = self.sock.recvfrom(4096)
            except socket.timeout:
                pass

    def send_command(self, command: int, *params: float) -> None:
        p = (list(params) + [0.0] * 7)[:7]
        msg = mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)
        self.sock.sendto(pack(msg, self.mav), self.peer)

    def wait_ack(self, command: int, frame: int | None = None):
        while True:
            data = self.sock.recv(4096)
            self.datagrams += 1
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_msgId() == ACK_ID and msg.command == command and \
                        (frame is None or msg.result_param2 == frame):
                    return msg

    def command(self, command: int, *params: float, frame: int | None = None, tries: int = 20):
        for _ in range(tries):
            self.send_command(command, *params)
            try:
                return self.wait_ack(command, frame)
            except socket.timeout:
                self.resends += 1
        raise RuntimeError(f"no COMMAND_ACK for {command}")

    def sync(self) -> int:
        self.frame = int(self.command(MAV_CMD_SIM_STEP, -1, math.nan).result_param2)
        return self.frame

    def arm(self) -> None:
        ack = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"arming refused: {ack.result}")

    def reset(self, reset_id: int) -> None:
        self.command(mavlink.MAV_CMD_USER_2, 0, 0, 0, 1.5, reset_id)

    def step(self, rudder: float) -> None:
        target = self.frame + 1
        self.command(MAV_CMD_SIM_STEP, target, rudder, frame=target)
        self.frame = target

    def close(self) -> None:
        self.sock.close()


def time_steps(step, steps: int, warmup: int) -> float:
    """Steps per second of `step(i)` over `steps` calls after `warmup` calls."""
    for i in range(warmup):
        step(i)
    t0 = time.perf_counter()
    for i in range(steps):
        step(i)
    return steps / (time.perf_counter() - t0)


def rudder_of(i: int) -> float:
    return 0.8 * math.sin(i / 50.0)


# --------------------------------------------------------------------------- the rows
class EchoRow:
    def __init__(self, batched: bool = False):
        self.name = "a_batched" if batched else "a"
        self.proc = subprocess.Popen([sys.executable, __file__, "--_echo-server",
                                      "batched" if batched else "single"], stdout=subprocess.PIPE, text=True)
        port = int(self.proc.stdout.readline())
        self.ctl = BareController(peer=("127.0.0.1", port))
        self.ctl.frame = 0
        self.pids = [self.proc.pid]

    def run(self, steps: int, warmup: int) -> float:
        return time_steps(lambda i: self.ctl.step(rudder_of(i)), steps, warmup)

    def close(self) -> None:
        self.ctl.close()
        stop_process(self.proc)


OVERRIDES: list[str] = []  # --set K=V, applied to the simulator and the in-process rows


# What-if (benchmark only; vehicle_sim is not changed): the simulator answers each SIM_STEP with
# one datagram holding the step's telemetry and its COMMAND_ACK, instead of one datagram each.
def _batched_emit(self, msg) -> None:
    if msg is None:
        return
    frame = msg.pack(self.mav)
    self.tlog.write(frame)
    if self._capturing:
        self.frame_cache.append(frame)
    batch = getattr(self, "_batch", None)
    if batch is not None:
        batch.append(frame)
        return
    for link in self.links:
        link.write(frame)


def patch_batched(target) -> None:
    """Make a VehicleEndpoint (class or instance) batch each SIM_STEP's answer in one datagram."""
    import types

    step = target.COMMANDS[MAV_CMD_SIM_STEP]

    def batched_step(self, msg, p) -> None:
        self._batch = []
        try:
            step(self, msg, p)
        finally:
            data, self._batch = b"".join(self._batch), None
            if data:
                for link in self.links:
                    link.write(data)

    commands = {**target.COMMANDS, MAV_CMD_SIM_STEP: batched_step}
    if isinstance(target, type):
        target.emit = _batched_emit
    else:
        target.emit = types.MethodType(_batched_emit, target)
    target.COMMANDS = commands


BATCHED_SIM = (f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
               "import runpy, bench_lockstep, vehicle_sim.endpoint as E; "
               "bench_lockstep.patch_batched(E.VehicleEndpoint); runpy.run_module('auv_sil', run_name='__main__')")


def start_sim(port: int, tlog: str, extra: list[str] = (), wrapper: list[str] = (),
              launcher: tuple[str, ...] = ("-m", "auv_sil")) -> subprocess.Popen:
    sets = [arg for kv in OVERRIDES for arg in ("--set", kv)]
    return subprocess.Popen(
        [sys.executable, *wrapper, *launcher, "sim", "--config", str(CONFIG), "--lockstep",
         "--out", f"udpout:127.0.0.1:{port}", "--tlog", tlog, "--log-level", "WARNING", *sets, *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=tempfile.TemporaryFile(), text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})  # stderr to a file: a full pipe would block it


class SimLinkRow:
    """The simulator stepped by VehicleLink (row b / b_tlog)."""

    def __init__(self, name: str, tlog: str):
        from autopilot_bridge.link import VehicleLink
        from auv_sil.sections.link import LinkConfig

        self.name = name
        port = free_port()
        self.link = VehicleLink(LinkConfig(master=f"udpin:127.0.0.1:{port}"))
        self.proc = start_sim(port, tlog)
        self.pids = [self.proc.pid]
        self.link.wait_vehicle(30)
        self.link.sync_frame()
        self.link.arm()

    def run(self, steps: int, warmup: int) -> float:
        return time_steps(lambda i: self.link.step(rudder_of(i)), steps, warmup)

    def close(self) -> None:
        self.link.close()
        self.summary = stop_process(self.proc)


class SimBareRow:
    """The simulator stepped by the bare controller (row b_bare, and the what-if rows)."""

    def __init__(self, tlog: str = "", wrapper: list[str] = (), name: str = "b_bare",
                 launcher: tuple[str, ...] = ("-m", "auv_sil"), extra: list[str] = ()):
        self.name = name
        self.ctl = BareController()
        self.proc = start_sim(self.ctl.port, tlog, wrapper=wrapper, launcher=launcher, extra=extra)
        self.pids = [self.proc.pid]
        self.ctl.wait_peer()
        self.ctl.sync()
        self.ctl.arm()

    def run(self, steps: int, warmup: int) -> float:
        before = self.ctl.datagrams
        rate = time_steps(lambda i: self.ctl.step(rudder_of(i)), steps, warmup)
        self.datagrams_per_step = (self.ctl.datagrams - before) / (steps + warmup)
        return rate

    def close(self) -> None:
        self.ctl.close()
        self.summary = stop_process(self.proc)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sim_config(*extra: str):
    return load_config(CONFIG, [*OVERRIDES, *extra])


def bench_world(steps: int, repeats: int) -> float:
    from vehicle_sim.world import World

    world = World(sim_config(), 0)
    rates = []
    for _ in range(repeats):
        def step(i: int) -> None:
            world.set_rudder(rudder_of(i))
            world.step(True)
        rates.append(time_steps(step, steps, 100))
    return statistics.median(rates)


def in_process_endpoint(port: int, overrides: tuple[str, ...] = ()):
    from vehicle_sim.endpoint import VehicleEndpoint

    config = sim_config(*overrides, "sim.clock=lockstep", "sim.tlog=''")
    return VehicleEndpoint(config, outputs=[f"udpout:127.0.0.1:{port}"])


def bench_endpoint(steps: int, repeats: int) -> float:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # bound, never read: the kernel drops
    sink.bind(("127.0.0.1", 0))
    endpoint = in_process_endpoint(sink.getsockname()[1])
    endpoint.armed = True
    rates = []
    try:
        for _ in range(repeats):
            def step(i: int) -> None:
                endpoint.setpoint(rudder_of(i))
                endpoint.step()
            rates.append(time_steps(step, steps, 100))
    finally:
        endpoint.close()
        sink.close()
    return statistics.median(rates)


class CpuRoundTrip:
    """Rows *_cpu: a round trip of row a (echo server) or b_bare (the simulator's endpoint, with
    optional config overrides / batching) with both ends in this one process (real sockets, but
    no waiting and no wake-ups): what the round trip costs in CPU alone."""

    def __init__(self, sim: bool, overrides: tuple[str, ...] = (), batched: bool = False):
        self.endpoint = self.echo = None
        if sim:
            self.ctl = BareController()
            self.endpoint = in_process_endpoint(self.ctl.port, overrides)
            if batched:
                patch_batched(self.endpoint)
            self.endpoint.heartbeat()
            self.ctl.wait_peer()
            self.serve = lambda: self.endpoint.poll(0.0)
        else:
            self.echo = EchoServer()
            self.ctl = BareController(peer=("127.0.0.1", self.echo.port))
            self.serve = self.echo.serve_one
        self.ctl.frame = int(self.round_trip(MAV_CMD_SIM_STEP, -1, math.nan).result_param2)
        self.round_trip(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def round_trip(self, command: int, *params: float, frame: int | None = None):
        self.ctl.send_command(command, *params)
        self.serve()
        return self.ctl.wait_ack(command, frame)

    def step(self, i: int) -> None:
        target = self.ctl.frame + 1
        self.round_trip(MAV_CMD_SIM_STEP, target, rudder_of(i), frame=target)
        self.ctl.frame = target

    def close(self) -> None:
        self.ctl.close()
        if self.endpoint is not None:
            self.endpoint.close()
        if self.echo is not None:
            self.echo.sock.close()


def bench_cpu_round_trips(steps: int, repeats: int, whatif: bool) -> dict[str, float]:
    variants = {"a_cpu": CpuRoundTrip(sim=False), "b_cpu": CpuRoundTrip(sim=True)}
    if whatif:
        variants["w_batched_cpu"] = CpuRoundTrip(sim=True, batched=True)
        variants["w_rk02_cpu"] = CpuRoundTrip(sim=True, overrides=("vehicle.integration_step_s=0.02",))
        variants["w_both_cpu"] = CpuRoundTrip(sim=True, overrides=("vehicle.integration_step_s=0.02",),
                                              batched=True)
    rates: dict[str, list[float]] = {name: [] for name in variants}
    try:
        for _ in range(repeats):  # interleaved
            for name, variant in variants.items():
                rates[name].append(time_steps(variant.step, steps, 100))
    finally:
        for variant in variants.values():
            variant.close()
    return {name: statistics.median(values) for name, values in rates.items()}


# --------------------------------------------------------------------------- profiling
PROFILE_GROUPS = [  # (label, functions whose cumulative time makes the group), sim side first
    ("sim: everything (VehicleEndpoint.poll)", ["endpoint.py:poll"]),
    ("sim:   select() + read + parse (mav.read_messages)", ["select", "mav.py:read_messages"]),
    ("sim:   dispatch (handle/on_command/cmd_sim_step own)", ["endpoint.py:handle", "endpoint.py:on_command",
                                                           "endpoint.py:cmd_sim_step"]),
    ("sim:   physics + current + sensors (World.step)", ["world.py:step"]),
    ("sim:     of which dynamics (Vehicle.advance)", ["dynamics.py:advance"]),
    ("sim:     of which sensors (World._measure)", ["world.py:_measure"]),
    ("sim:   build telemetry messages (TelemetryBuilder)", ["telemetry.py:*"]),
    ("sim:   emit: pack + sendto + tlog (emit)", ["endpoint.py:emit"]),
    ("sim:     of which sendto (mavudp.write)", ["mavutil.py:write"]),
    ("controller: send SIM_STEP + read until its ack", ["bench_lockstep.py:send_command",
                                                       "bench_lockstep.py:wait_ack"]),
]


def profile_in_process(steps: int) -> dict:
    """cProfile the CPU-only round trip of row b_cpu (simulator endpoint + bare controller in one
    process, real sockets); groups of the simulator's lockstep path in microseconds per step."""
    import cProfile

    ctl = BareController()
    endpoint = in_process_endpoint(ctl.port)
    endpoint.heartbeat()
    ctl.wait_peer()

    def round_trip(command: int, *params: float, frame: int | None = None):
        ctl.send_command(command, *params)
        endpoint.poll(0.0)
        return ctl.wait_ack(command, frame)

    ctl.frame = int(round_trip(MAV_CMD_SIM_STEP, -1, math.nan).result_param2)
    round_trip(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def step(i: int) -> None:
        target = ctl.frame + 1
        round_trip(MAV_CMD_SIM_STEP, target, rudder_of(i), frame=target)
        ctl.frame = target

    unprofiled = time_steps(step, steps, 200)
    profiler = cProfile.Profile()
    profiler.enable()
    profiled = time_steps(step, steps, 0)
    profiler.disable()
    endpoint.close()
    ctl.close()
    stats = pstats.Stats(profiler)
    funcs = []
    for (filename, line, func), (cc, nc, tt, ct, _) in stats.stats.items():
        funcs.append((f"{Path(filename).name}:{func}", f"{Path(filename).name}:{line}({func})", nc, tt, ct))

    def matches(key: str, pattern: str) -> bool:
        if pattern.endswith(":*"):
            return key.startswith(pattern[:-1])
        return key == pattern or (":" not in pattern and pattern in key)

    per_step = 1e6 / steps
    groups = []
    for label, patterns in PROFILE_GROUPS:
        if "own" in label:
            us = sum(f[3] for f in funcs if any(matches(f[0], p) for p in patterns)) * per_step
        elif patterns == ["telemetry.py:*"]:  # builders are leaves called from emit_due_streams
            us = sum(f[4] for f in funcs if f[0].startswith("telemetry.py:") and
                     f[0].split(":")[1] in ("attitude", "global_position_int", "local_position_ned",
                                           "servo_output_raw", "sys_status", "system_time", "sim_state"))
            us *= per_step
        else:
            us = sum(f[4] for f in funcs if any(matches(f[0], p) for p in patterns)) * per_step
        groups.append({"group": label, "us_per_step_profiled": round(us, 1)})
    sim_files = ("endpoint.py", "world.py", "dynamics.py", "sensors.py", "telemetry.py", "mav.py",
                 "mavutil.py", "current.py", "tlog.py")
    top = sorted((f for f in funcs if f[0].split(":")[0] in sim_files or "sendto" in f[0] or "recv" in f[0]),
                 key=lambda f: -f[3])[:20]
    return {
        "steps": steps,
        "us_per_step_unprofiled": round(1e6 / unprofiled, 1),
        "us_per_step_profiled": round(1e6 / profiled, 1),
        "groups": groups,
        "top_own_time": [{"function": f[1], "calls_per_step": round(f[2] / steps, 2),
                          "own_us_per_step": round(f[3] * per_step, 1),
                          "cum_us_per_step": round(f[4] * per_step, 1)} for f in top],
    }


def print_profile(prof: dict) -> None:
    print(f"\ncProfile, CPU-only round trip (b_cpu): {prof['us_per_step_unprofiled']} us/step unprofiled, "
          f"{prof['us_per_step_profiled']} us/step under cProfile (its overhead inflates small calls)")
    for g in prof["groups"]:
        print(f"  {g['us_per_step_profiled']:8.1f} us/step  {g['group']}")
    print("  top own time (simulator side):")
    for f in prof["top_own_time"][:12]:
        print(f"  {f['own_us_per_step']:8.1f} own {f['cum_us_per_step']:8.1f} cum  {f['calls_per_step']:5.2f}/step  "
              f"{f['function']}")


# --------------------------------------------------------------------------- main
RK_02 = ["--set", "vehicle.integration_step_s=0.02"]
WHATIF_ROWS = {
    "w_batched": ("   what-if: sim sends 1 datagram/step (bare ctl)", {"launcher": ("-c", BATCHED_SIM)}),
    "w_rk02": ("   what-if: integration_step_s 0.02 (bare ctl)", {"extra": RK_02}),
    "w_both": ("   what-if: both (bare controller)", {"launcher": ("-c", BATCHED_SIM), "extra": RK_02}),
    "w_batched_cpu": ("   what-if CPU only: 1 datagram/step", {}),
    "w_rk02_cpu": ("   what-if CPU only: integration_step_s 0.02", {}),
    "w_both_cpu": ("   what-if CPU only: both", {}),
}


def measure(pinned: bool, steps: int, repeats: int, warmup: int, whatif: bool = False) -> dict:
    """Every row once per repeat (interleaved); a row that fails is reported, not fatal."""
    rows: dict[str, dict] = {}
    made = []
    tlog = Path(tempfile.gettempdir()) / f"bench-lockstep-{os.getpid()}.tlog"
    factories = [("a", EchoRow), ("a_batched", lambda: EchoRow(batched=True)),
                 ("b", lambda: SimLinkRow("b", "")), ("b_tlog", lambda: SimLinkRow("b_tlog", str(tlog))),
                 ("b_bare", SimBareRow)]
    if whatif:
        factories += [(name, lambda name=name, kw=kw: SimBareRow(name=name, **kw))
                      for name, (_, kw) in WHATIF_ROWS.items() if kw]
    try:
        for name, factory in factories:
            try:
                made.append(factory())
            except Exception as err:  # e.g. a VehicleLink that does not talk to this simulator
                rows[name] = {"steps_per_s": None, "error": repr(err)}
                print(f"row {name} failed to start: {err!r}", file=sys.stderr)
        rates: dict[str, list[float]] = {r.name: [] for r in made}
        failed: set[str] = set()
        for _ in range(repeats):  # interleaved, so drifting load hits every row alike
            for row in made:
                if row.name in failed:
                    continue
                try:
                    with Pinning(pinned, *row.pids):
                        rates[row.name].append(row.run(steps, warmup))
                except Exception as err:
                    failed.add(row.name)
                    rows[row.name] = {"steps_per_s": None, "error": repr(err)}
                    print(f"row {row.name} failed: {err!r}", file=sys.stderr)
        for name, values in rates.items():
            if name not in failed:
                rows[name] = {"steps_per_s": statistics.median(values), "all": [round(v, 1) for v in values]}
        for row in made:
            if row.name in failed:
                continue
            if isinstance(row, SimBareRow):
                rows[row.name]["datagrams_per_step"] = round(row.datagrams_per_step, 3)
            elif isinstance(row, EchoRow):
                row.ctl.datagrams = 0
                row.run(200, 0)
                rows[row.name]["datagrams_per_step"] = round(row.ctl.datagrams / 200, 3)
    finally:
        for row in made:
            row.close()
        tlog.unlink(missing_ok=True)
    with Pinning(pinned):
        for name, rate in bench_cpu_round_trips(steps, repeats, whatif).items():
            rows[name] = {"steps_per_s": rate}
        rows["c"] = {"steps_per_s": bench_world(steps * 5, repeats)}
        rows["c_endpoint"] = {"steps_per_s": bench_endpoint(steps * 2, repeats)}
    return rows


def ratio(rows: dict, num: str, den: str) -> float | None:
    n, d = rows.get(num, {}).get("steps_per_s"), rows.get(den, {}).get("steps_per_s")
    return n / d if n and d else None


def pct(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.0%}"


LABELS = {
    "a": "a  ping-pong ceiling (bare pymavlink, 2 procs)",
    "a_batched": "   ... one datagram per step (frames batched)",
    "b": "b  sim --lockstep + VehicleLink.step",
    "b_tlog": "   ... with the sim's tlog on",
    "b_bare": "   sim --lockstep + bare controller",
    "a_cpu": "   CPU only: a's round trip in one process",
    "b_cpu": "   CPU only: b_bare's round trip in one process",
    "c": "c  World.step in-process",
    "c_endpoint": "   VehicleEndpoint.step in-process (no rx)",
}


def print_table(results: dict, period_s: float) -> None:
    modes = list(results)
    labels = dict(LABELS)
    if "w_batched" in results[modes[0]]:
        labels.update({k: label for k, (label, _) in WHATIF_ROWS.items()})
    header = f"{'row':<50}" + "".join(f"{m + ' steps/s':>18}{'RTF':>7}" for m in modes)
    print(header)
    print("-" * len(header))
    for key, label in labels.items():
        line = f"{label:<50}"
        for m in modes:
            v = results[m].get(key, {}).get("steps_per_s")
            line += f"{'n/a':>18}{'':>7}" if v is None else f"{v:18.0f}{v * period_s:7.0f}"
        print(line)
    print(f"RTF = simulated s per wall s at a {period_s:g} s control period")
    for m in modes:
        r = results[m]
        print(f"[{m}] b/a = {pct(ratio(r, 'b', 'a'))} (target >= 60%); b_tlog/a = {pct(ratio(r, 'b_tlog', 'a'))}; "
              f"b_bare/a = {pct(ratio(r, 'b_bare', 'a'))}; b_cpu/a_cpu = {pct(ratio(r, 'b_cpu', 'a_cpu'))}; "
              f"datagrams/step: a {r['a'].get('datagrams_per_step')}, sim {r['b_bare'].get('datagrams_per_step')}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="timed steps per repeat (default 3000)")
    parser.add_argument("--repeats", type=int, default=5, help="repeats; medians are reported (default 5)")
    parser.add_argument("--warmup", type=int, default=200, help="untimed steps before each repeat")
    parser.add_argument("--pin", choices=["off", "on", "both"], default="both",
                        help="pin both processes of a row to one core (default: measure both ways)")
    parser.add_argument("--profile", action="store_true", help="also cProfile the simulator's lockstep path")
    parser.add_argument("--whatif", action="store_true",
                        help="also measure the simulator with one datagram per step and/or "
                             "vehicle.integration_step_s=0.02 (benchmark-side patches, rows w_*)")
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"JSON results (default {RESULTS})")
    parser.add_argument("--set", dest="overrides", metavar="K=V", action="append", default=[],
                        help="config override for the simulator and in-process rows (what-if runs)")
    parser.add_argument("--_echo-server", choices=["single", "batched"], help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args._echo_server:
        echo_server_main(args._echo_server == "batched")
        return 0
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")
    OVERRIDES.extend(args.overrides)
    period_s = sim_config().sim.control_period_s
    modes = {"off": ["unpinned"], "on": ["pinned"], "both": ["unpinned", "pinned"]}[args.pin]
    started = datetime.datetime.now().astimezone()
    results = {m: measure(m == "pinned", args.steps, args.repeats, args.warmup, args.whatif) for m in modes}
    print_table(results, period_s)
    report = {
        "benchmark": "lockstep", "date": started.isoformat(timespec="seconds"), "machine": _machine(with_load=False),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "steps": args.steps, "repeats": args.repeats, "warmup": args.warmup, "overrides": args.overrides,
        "control_period_s": period_s, "results": {},
        "rows": {**LABELS, **({k: v[0].strip() for k, v in WHATIF_ROWS.items()} if args.whatif else {})},
    }
    for m, rows in results.items():
        b = rows.get("b", {}).get("steps_per_s")
        report["results"][m] = {
            **rows,
            "ratio_b_over_a": ratio(rows, "b", "a"),
            "ratio_b_tlog_over_a": ratio(rows, "b_tlog", "a"),
            "ratio_b_bare_over_a": ratio(rows, "b_bare", "a"),
            "ratio_b_cpu_over_a_cpu": ratio(rows, "b_cpu", "a_cpu"),
            "real_time_factor_b": b * period_s if b else None,
        }
    if args.profile:
        with Pinning(args.pin != "off"):
            prof = profile_in_process(args.steps)
        print_profile(prof)
        report["profile"] = prof
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
