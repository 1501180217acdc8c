#!/usr/bin/env python
"""What a fleet would buy the lockstep wire (issue 34): N vehicles served by one simulator process
and stepped by one controller process, against today's one process pair per run.

    python benchmarks/bench_fleet_wire.py [--fleets 2,4,8] [--steps 4000] [--repeats 3] [--no-write]

Rows, taking turns inside each repeat (medians over repeats):

  separate 2 x 1   two runs as today: two `sim --lockstep`-like processes, each stepped by its own
                   controller process (one vehicle each): what a 2-worker sweep does on the wire.
  fleet 1 x N      one simulator process holding N `VehicleEndpoint`s (one UDP socket each, one
                   select over all of them) and one controller process holding N
                   `VehicleLink`s, each stepping in its own greenlet; a hub greenlet makes one
                   select over every link waiting and resumes the ones whose datagram came. The
                   learner's code would run unchanged this way: every wait of VehicleLink is a
                   select, patched here (benchmark side only) to hand over to the hub.

Both sides are the product's classes (VehicleEndpoint.drain / heartbeat, VehicleLink.step with its
frame accounting); only the process layout differs. Each vehicle still sends and receives its own
datagrams: this measures what sharing processes buys (fewer wake-ups, no extra interpreters), not
one datagram for N vehicles (row a_batched of bench_lockstep.py sizes that: ~2-3 us a datagram).
Figures: vehicle-steps per second over all vehicles (wall), and the CPU of every process of the
row (/proc, between the start signal and the last vehicle's end) per vehicle-step. Needs greenlet
(in the dev extras). Writes results/fleet_wire.json.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import select
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
RESULTS = REPO / "benchmarks" / "results" / "fleet_wire.json"
CONFIG = REPO / "configs" / "line.yaml"
WARMUP = 200


def rudder_of(step: int) -> float:
    return 0.3 if (step // 50) % 2 else -0.3


# ---- the simulator side: N endpoints, one select -------------------------------------------

def serve(ports: list[int]) -> None:
    from auv_sil.config import load_config
    from vehicle_sim.endpoint import VehicleEndpoint

    config = load_config(CONFIG, ["sim.clock=lockstep", "sim.tlog=''", "recording.enabled=false"])
    endpoints = [VehicleEndpoint(config, outputs=[f"udpout:127.0.0.1:{port}"]) for port in ports]
    by_fd = {endpoint.links[0].fd: endpoint for endpoint in endpoints}
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    next_heartbeat = 0.0
    while not stopping:
        now = time.monotonic()
        if now >= next_heartbeat:
            for endpoint in endpoints:
                endpoint.heartbeat()
            next_heartbeat = now + 1.0
        try:
            ready, _, _ = select.select(list(by_fd), [], [], 0.1)
        except InterruptedError:
            continue
        for fd in ready:
            by_fd[fd].drain(by_fd[fd].links[0])


# ---- the controller side: N links, each in a greenlet, one hub select ------------------------

class _Hub:
    """Stands in for the `select` module inside autopilot_bridge.link: a greenlet's select
    parks it here and switches to the hub, which selects once for everyone."""

    def __init__(self, greenlet_module):
        self.greenlet = greenlet_module
        self.main = greenlet_module.getcurrent()
        self.waiting: dict = {}  # greenlet -> (fds, deadline)

    def select(self, rlist, wlist, xlist, timeout):
        me = self.greenlet.getcurrent()
        if me is self.main:
            return select.select(rlist, wlist, xlist, timeout)
        self.waiting[me] = (rlist, time.monotonic() + timeout)
        return self.main.switch()

    def run_until_parked(self) -> None:
        """Serve selects until no greenlet waits (each finished or parked at a barrier)."""
        while self.waiting:
            owner = {fd: g for g, (fds, _) in self.waiting.items() for fd in fds}
            deadline = min(d for _, d in self.waiting.values())
            ready, _, _ = select.select(list(owner), [], [], max(0.0, deadline - time.monotonic()))
            now = time.monotonic()
            due = {owner[fd] for fd in ready} | {g for g, (_, d) in self.waiting.items() if d <= now}
            for g in due:
                fds = self.waiting.pop(g)[0]
                g.switch([fd for fd in fds if fd in ready], [], [])


def control(ports: list[int], steps: int) -> None:
    import greenlet

    import autopilot_bridge.link as link_module
    from autopilot_bridge.link import VehicleLink
    from auv_sil.sections.link import LinkConfig

    hub = _Hub(greenlet)
    link_module.select = hub  # benchmark side only: VehicleLink's waits go through the hub
    links = [VehicleLink(LinkConfig(master=f"udpin:127.0.0.1:{port}")) for port in ports]
    for link in links:
        link.wait_vehicle(30)
        link.sync_frame()
        link.arm()

    def fly(link) -> None:
        for i in range(WARMUP):
            link.step(rudder_of(i))
        hub.main.switch()  # the barrier: all warmed up before the clock starts
        for i in range(steps):
            link.step(rudder_of(i))

    flights = [greenlet.greenlet(lambda link=link: fly(link)) for link in links]
    for flight in flights:
        flight.switch()
    hub.run_until_parked()
    print("ready", flush=True)
    sys.stdin.readline()  # the driver's start signal: every process of the row starts together
    for flight in flights:
        flight.switch()
    hub.run_until_parked()
    print("done", flush=True)
    for link in links:
        link.close()


# ---- the driver ----------------------------------------------------------------------------

def free_ports(count: int) -> list[int]:
    sockets = []
    for _ in range(count):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        sockets.append(s)
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(groups: list[int], steps: int) -> tuple[float, float]:
    """(vehicle-steps/s, CPU us per vehicle-step) of one row: `groups` lists the vehicles of
    each simulator + controller process pair."""
    pairs = []
    try:
        for count in groups:
            ports = ",".join(map(str, free_ports(count)))
            controller = subprocess.Popen([sys.executable, __file__, "--role", "control", ports, str(steps)],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            sim = subprocess.Popen([sys.executable, __file__, "--role", "serve", ports])
            pairs.append((controller, sim))
        for controller, _ in pairs:
            if controller.stdout.readline().strip() != "ready":
                raise RuntimeError("a controller did not get ready")
        pids = [p.pid for pair in pairs for p in pair]
        cpu_before, start = sum(map(cpu_s, pids)), time.perf_counter()
        for controller, _ in pairs:
            controller.stdin.write("go\n")
            controller.stdin.flush()
        for controller, _ in pairs:
            controller.stdout.readline()
        wall, cpu = time.perf_counter() - start, sum(map(cpu_s, pids)) - cpu_before
    finally:
        for controller, sim in pairs:
            sim.terminate()
            sim.wait(10)
            controller.wait(10)
    vehicle_steps = sum(groups) * steps
    return vehicle_steps / wall, 1e6 * cpu / vehicle_steps


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--role":
        ports = [int(p) for p in sys.argv[3].split(",")]
        serve(ports) if sys.argv[2] == "serve" else control(ports, int(sys.argv[4]))
        return
    from machine_info import machine  # benchmarks/ is sys.path[0]

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fleets", default="2,4,8", help="vehicles per process pair to time")
    ap.add_argument("--steps", type=int, default=4000, help="timed vehicle-steps per row (split over its vehicles)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    try:
        import greenlet  # noqa: F401
    except ImportError:
        sys.exit("bench_fleet_wire.py needs greenlet (pip install greenlet; it is in the dev extras)")
    rows = {"separate 2 x 1": [1, 1]} | {f"fleet 1 x {n}": [n] for n in map(int, args.fleets.split(","))}
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name in rows}
    for _ in range(args.repeats):
        for name, groups in rows.items():
            runs[name].append(measure(groups, max(1, args.steps // sum(groups))))
    base = statistics.median(r for r, _ in runs["separate 2 x 1"]), statistics.median(c for _, c in runs["separate 2 x 1"])
    result_rows = []
    print(f"{'row':16s} {'vehicle-steps/s':>16s} {'CPU us/vehicle-step':>20s}   vs separate (rate, CPU)")
    for name in rows:
        rate, cpu = statistics.median(r for r, _ in runs[name]), statistics.median(c for _, c in runs[name])
        result_rows.append({"row": name, "vehicle_steps_per_s": round(rate), "cpu_us_per_vehicle_step": round(cpu, 1),
                            "rate_vs_separate": round(rate / base[0], 3), "cpu_vs_separate": round(cpu / base[1], 3),
                            "all": [[round(r), round(c, 1)] for r, c in runs[name]]})
        print(f"{name:16s} {rate:16.0f} {cpu:20.1f}   {rate / base[0]:.2f}x, {cpu / base[1]:.2f}x")
    result = {"benchmark": "fleet_wire",
              "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "machine": machine(), "command": " ".join(["python", "benchmarks/bench_fleet_wire.py", *sys.argv[1:]]),
              "steps": args.steps, "repeats": args.repeats, "warmup": WARMUP, "rows": result_rows}
    if not args.no_write:
        RESULTS.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
