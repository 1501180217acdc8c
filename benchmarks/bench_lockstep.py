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
`--profile` additionally runs the simulator under cProfile while the bare controller steps it and
prints where its time goes.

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

os.environ.setdefault("MAVLINK20", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from auv_sil.config import load_config  # noqa: E402
from auv_sil.mav import MAV_CMD_SIM_STEP, mavlink  # noqa: E402

CONFIG = REPO / "configs" / "line.yaml"
RESULTS = REPO / "benchmarks" / "results" / "lockstep.json"
ACK_ID = mavlink.MAVLINK_MSG_ID_COMMAND_ACK


# --------------------------------------------------------------------------- helpers
def machine() -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"nproc": os.cpu_count(), "cpu_model": model, "python": platform.python_version(),
            "platform": platform.platform()}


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


# --------------------------------------------------------------------------- row a: echo server
def echo_server_main() -> None:
    """Child process of row a: answers each COMMAND_LONG like a lockstep simulator would."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    print(sock.getsockname()[1], flush=True)
    signal.signal(signal.SIGINT, lambda *_: sys.exit(0))
    mav = codec(1, 1)
    schedule = telemetry_schedule(0.1)
    step = 0
    while True:
        data, addr = sock.recvfrom(4096)
        for msg in mav.parse_buffer(data) or []:
            if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
                continue
            frame = int(msg.param1)
            if frame == step + 1:
                step = frame
            if frame >= 0:
                for kind, every in schedule:
                    if step % every == 0:
                        sock.sendto(build(kind, step).pack(mav), addr)
            ack = mavlink.MAVLink_command_ack_message(msg.command, 0, 0, step, msg.get_srcSystem(),
                                                      msg.get_srcComponent())
            sock.sendto(ack.pack(mav), addr)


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
        self.sock.sendto(msg.pack(self.mav), self.peer)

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
    name = "a"

    def __init__(self):
        self.proc = subprocess.Popen([sys.executable, __file__, "--_echo-server"], stdout=subprocess.PIPE,
                                     text=True)
        port = int(self.proc.stdout.readline())
        self.ctl = BareController(peer=("127.0.0.1", port))
        self.ctl.frame = 0
        self.pids = [self.proc.pid]

    def run(self, steps: int, warmup: int) -> float:
        return time_steps(lambda i: self.ctl.step(rudder_of(i)), steps, warmup)

    def close(self) -> None:
        self.ctl.close()
        stop_process(self.proc)


def start_sim(port: int, tlog: str, extra: list[str] = (), wrapper: list[str] = ()) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, *wrapper, "-m", "auv_sil", "sim", "--config", str(CONFIG), "--lockstep",
         "--out", f"udpout:127.0.0.1:{port}", "--tlog", tlog, "--log-level", "WARNING", *extra],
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
    """The simulator stepped by the bare controller (row b_bare)."""

    name = "b_bare"

    def __init__(self, tlog: str = "", wrapper: list[str] = ()):
        self.ctl = BareController()
        self.proc = start_sim(self.ctl.port, tlog, wrapper=wrapper)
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


def bench_world(steps: int, repeats: int) -> float:
    from vehicle_sim.world import World

    world = World(load_config(CONFIG), 0)
    rates = []
    for _ in range(repeats):
        def step(i: int) -> None:
            world.set_rudder(rudder_of(i))
            world.step(True)
        rates.append(time_steps(step, steps, 100))
    return statistics.median(rates)


def bench_endpoint(steps: int, repeats: int) -> float:
    from vehicle_sim.endpoint import VehicleEndpoint

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # bound, never read: the kernel drops
    sink.bind(("127.0.0.1", 0))
    config = load_config(CONFIG, ["sim.clock=lockstep", "sim.tlog=''"])
    endpoint = VehicleEndpoint(config, outputs=[f"udpout:127.0.0.1:{sink.getsockname()[1]}"])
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


# --------------------------------------------------------------------------- profiling
def profile_sim(steps: int, pin: bool, top: int = 25) -> dict:
    """Run the simulator under cProfile while the bare controller steps it; top functions."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "sim.prof"
        row = SimBareRow(wrapper=["-m", "cProfile", "-o", str(out)])
        try:
            with Pinning(pin, *row.pids):
                rate = row.run(steps, 200)
        finally:
            row.close()
        stats = pstats.Stats(str(out))
    total = stats.total_tt
    rows = []
    for (filename, line, func), (cc, nc, tt, ct, _) in stats.stats.items():
        rows.append({"function": f"{Path(filename).name}:{line}({func})", "calls": nc,
                     "tottime_us_per_step": tt / (steps + 200) * 1e6,
                     "cumtime_us_per_step": ct / (steps + 200) * 1e6})
    by_tot = sorted(rows, key=lambda r: -r["tottime_us_per_step"])[:top]
    wanted = ("endpoint.py", "mav.py", "mavutil.py", "world.py", "telemetry.py", "tlog.py",
              "dynamics.py", "sensors.py", "mavlink", "select", "socket", "recvfrom", "sendto")
    by_cum = sorted((r for r in rows if any(w in r["function"] for w in wanted)),
                    key=lambda r: -r["cumtime_us_per_step"])[:top]
    return {"steps_per_s_under_profiler": rate, "profiled_total_s": total,
            "top_tottime": by_tot, "top_cumtime": by_cum}


def print_profile(prof: dict) -> None:
    print(f"\ncProfile of the simulator (bare controller, {prof['steps_per_s_under_profiler']:.0f} steps/s "
          f"under the profiler), microseconds per step:")
    print(f"{'tottime':>9} {'cumtime':>9}  function")
    for r in prof["top_cumtime"]:
        print(f"{r['tottime_us_per_step']:9.1f} {r['cumtime_us_per_step']:9.1f}  {r['function']}")
    print("top by own time:")
    for r in prof["top_tottime"][:15]:
        print(f"{r['tottime_us_per_step']:9.1f} {r['cumtime_us_per_step']:9.1f}  {r['function']}")


# --------------------------------------------------------------------------- main
def measure(pinned: bool, steps: int, repeats: int, warmup: int) -> dict:
    rows = {}
    made = []
    try:
        made = [EchoRow(), SimLinkRow("b", ""), SimLinkRow("b_tlog", str(Path(tempfile.gettempdir()) /
                                                                         f"bench-lockstep-{os.getpid()}.tlog")),
                SimBareRow()]
        rates: dict[str, list[float]] = {r.name: [] for r in made}
        for _ in range(repeats):  # interleaved, so drifting load hits every row alike
            for row in made:
                with Pinning(pinned, *row.pids):
                    rates[row.name].append(row.run(steps, warmup))
        for name, values in rates.items():
            rows[name] = {"steps_per_s": statistics.median(values), "all": [round(v, 1) for v in values]}
        rows["b_bare"]["datagrams_per_step"] = round(made[-1].datagrams_per_step, 3)
        made[0].ctl.datagrams = 0
        made[0].run(200, 0)
        rows["a"]["datagrams_per_step"] = round(made[0].ctl.datagrams / 200, 3)
    finally:
        for row in made:
            row.close()
        tlog = Path(tempfile.gettempdir()) / f"bench-lockstep-{os.getpid()}.tlog"
        tlog.unlink(missing_ok=True)
    with Pinning(pinned):
        rows["c"] = {"steps_per_s": bench_world(steps * 5, repeats)}
        rows["c_endpoint"] = {"steps_per_s": bench_endpoint(steps * 2, repeats)}
    return rows


LABELS = {
    "a": "a  ping-pong ceiling (bare pymavlink, 2 procs)",
    "b": "b  sim --lockstep + VehicleLink.step",
    "b_tlog": "   ... with the sim's tlog on",
    "b_bare": "   sim --lockstep + bare controller",
    "c": "c  World.step in-process",
    "c_endpoint": "   VehicleEndpoint.step in-process (no rx)",
}


def print_table(results: dict, period_s: float) -> None:
    modes = list(results)
    header = f"{'row':<48}" + "".join(f"{m + ' steps/s':>18}{'RTF':>8}" for m in modes)
    print(header)
    print("-" * len(header))
    for key, label in LABELS.items():
        line = f"{label:<48}"
        for m in modes:
            v = results[m][key]["steps_per_s"]
            line += f"{v:18.0f}{v * period_s:8.0f}"
        print(line)
    for m in modes:
        r = results[m]
        print(f"[{m}] b/a = {r['b']['steps_per_s'] / r['a']['steps_per_s']:.0%} (target >= 60%), "
              f"b_tlog/a = {r['b_tlog']['steps_per_s'] / r['a']['steps_per_s']:.0%}, "
              f"b_bare/a = {r['b_bare']['steps_per_s'] / r['a']['steps_per_s']:.0%}; "
              f"datagrams/step a {r['a']['datagrams_per_step']} vs sim {r['b_bare']['datagrams_per_step']}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="timed steps per repeat (default 3000)")
    parser.add_argument("--repeats", type=int, default=5, help="repeats; medians are reported (default 5)")
    parser.add_argument("--warmup", type=int, default=200, help="untimed steps before each repeat")
    parser.add_argument("--pin", choices=["off", "on", "both"], default="both",
                        help="pin both processes of a row to one core (default: measure both ways)")
    parser.add_argument("--profile", action="store_true", help="also cProfile the simulator's lockstep path")
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"JSON results (default {RESULTS})")
    parser.add_argument("--_echo-server", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args._echo_server:
        echo_server_main()
        return 0
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")
    period_s = load_config(CONFIG).sim.control_period_s
    modes = {"off": ["unpinned"], "on": ["pinned"], "both": ["unpinned", "pinned"]}[args.pin]
    started = datetime.datetime.now().astimezone()
    results = {m: measure(m == "pinned", args.steps, args.repeats, args.warmup) for m in modes}
    print_table(results, period_s)
    report = {
        "benchmark": "lockstep", "date": started.isoformat(timespec="seconds"), "machine": machine(),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "steps": args.steps, "repeats": args.repeats, "warmup": args.warmup,
        "control_period_s": period_s, "rows": LABELS, "results": {},
    }
    for m, rows in results.items():
        a = rows["a"]["steps_per_s"]
        report["results"][m] = {
            **rows,
            "ratio_b_over_a": rows["b"]["steps_per_s"] / a,
            "ratio_b_tlog_over_a": rows["b_tlog"]["steps_per_s"] / a,
            "ratio_b_bare_over_a": rows["b_bare"]["steps_per_s"] / a,
            "real_time_factor_b": rows["b"]["steps_per_s"] * period_s,
        }
    if args.profile:
        prof = profile_sim(args.steps, pin=args.pin != "off")
        print_profile(prof)
        report["profile"] = prof
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
