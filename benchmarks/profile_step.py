#!/usr/bin/env python
"""Where a lockstep training step's CPU goes: the learner's parts, the simulator, the station.

Runs what one experiment job runs (`auv-sil up --lockstep`, recording off), with the learner in
this process so that its parts can be timed: `auv-sil sim --lockstep` and `auv-sil station
--trainer simulated` are real subprocesses on UDP 127.0.0.1, and `learner.training.Learner` talks
to them as `auv-sil learn` does. Each timed part (a method of the learner's classes) is wrapped
with a thread-CPU clock (time.thread_time_ns), so waiting in select() costs nothing and another
process's work is never counted. Parts nest (link.step contains link.poll), so rows do not add
up; `learner: all` is the whole episode loop. The simulator's and the station's CPU is read from
/proc/PID/stat between the first step and the last, so their start-up is left out.

The wrapper costs ~1 us per timed call (a few per step), included in the figures.

    python benchmarks/profile_step.py [--task line] [--agent dqnhe] [--episodes 6] [--set K=V]...
                                      [--cprofile N]

--cprofile N: run the simulator and the station under cProfile and the learner's loop too, and
print each process's N functions of most own time, in us per step (cProfile's overhead inflates
small calls: read these for where the time goes, the table above for how much there is).
"""

from __future__ import annotations

import argparse
import collections
import cProfile
import pstats
import datetime
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from machine_info import machine  # noqa: E402  (benchmarks/ is sys.path[0])

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
RESULTS = REPO / "benchmarks" / "results" / "step_profile.json"

from auv_sil.config import load_config  # noqa: E402
from auv_sil_cli.launcher import Stack, free_udp_port  # noqa: E402
from autopilot_bridge.bridge import Bridge  # noqa: E402
from autopilot_bridge.intake import TelemetryIntake  # noqa: E402
from autopilot_bridge.link import VehicleLink  # noqa: E402
from learner.dqn import DQNAgent  # noqa: E402
from learner.station_link import StationLink  # noqa: E402
from learner.training import Learner  # noqa: E402

# (label, class, method): what is timed. Listeners registered before wrapping (the bridge's
# telemetry handler) run inside link.step.
PARTS = [
    ("learner: all (episode loop)", Learner, "run_episode"),
    ("bridge.step (link.step + observe)", Bridge, "step"),
    ("  link.step (lockstep exchange, parse, EKF)", VehicleLink, "step"),
    ("    link.poll (select, recv, pymavlink parse)", VehicleLink, "poll"),
    ("    link._send_step (pack + sendto)", VehicleLink, "_send_step"),
    ("    intake.feed (plausibility checks, EKF updates)", TelemetryIntake, "feed"),
    ("  bridge.observe (guidance, state, reward)", Bridge, "observe"),
    ("agent.update_if_due (DQN gradient step)", DQNAgent, "update_if_due"),
    ("agent.act", DQNAgent, "act"),
    ("agent.observe (replay add)", DQNAgent, "observe"),
    ("station exchange (_talk_to_station)", Learner, "_talk_to_station"),
    ("  station.status (pack + sendto)", StationLink, "status"),
    ("  station.wait_verdict (select, recv, parse)", StationLink, "wait_verdict"),
]


class Meter:
    def __init__(self) -> None:
        self.ns: collections.Counter[str] = collections.Counter()
        self.calls: collections.Counter[str] = collections.Counter()

    def wrap(self, label: str, cls: type, name: str) -> None:
        original = getattr(cls, name)
        ns, calls, clock = self.ns, self.calls, time.thread_time_ns

        def timed(*args, **kwargs):
            started = clock()
            try:
                return original(*args, **kwargs)
            finally:
                ns[label] += clock() - started
                calls[label] += 1

        setattr(cls, name, timed)


def proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def print_top(path: Path, name: str, steps: int, count: int) -> None:
    """A process's `count` functions of most own time, us per step (start-up included for the
    children: it is small beside thousands of steps, and the hot loop is what stands out)."""
    stats = pstats.Stats(str(path)).stats
    rows = sorted(((tt, ct, nc, f"{Path(f).name}:{line}({fn})") for (f, line, fn), (_, nc, tt, ct, _) in stats.items()),
                  reverse=True)[:count]
    print(f"cProfile, {name}: own us/step, cumulative us/step, calls/step, function")
    for tt, ct, nc, where in rows:
        print(f"  {1e6 * tt / steps:8.1f} {1e6 * ct / steps:8.1f} {nc / steps:7.2f}  {where}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="line", choices=["line", "sinusoid"])
    ap.add_argument("--agent", default="dqnhe", choices=["dqne", "dqnh", "dqnhe"])
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V")
    ap.add_argument("--cprofile", type=int, default=0, metavar="N",
                    help="profile every process with cProfile and print its N top functions by own time")
    args = ap.parse_args()

    config_path = REPO / "configs" / f"{args.task}.yaml"
    trainer = "none" if args.agent == "dqne" else "simulated"
    common = ["--config", str(config_path), *[a for o in args.overrides for a in ("--set", o)]]
    overrides = [*args.overrides, f"agent.kind={args.agent}", f"trainer.kind={trainer}", "recording.enabled=false"]
    config = load_config(config_path, overrides)
    vehicle_port, station_port = free_udp_port(), free_udp_port()
    meter = Meter()
    with tempfile.TemporaryDirectory(prefix="profile-step-") as tmp:
        stack = Stack(Path(tmp))  # the launcher's: logs in tmp/logs, stopped by PID
        if args.cprofile:  # each child writes its profile when SIGINT ends it
            stack.start = lambda name, argv: stack.start_command(
                name, [sys.executable, "-m", "cProfile", "-o", str(Path(tmp) / f"{name}.prof"), "-m", "auv_sil", *argv])
        profiler = cProfile.Profile() if args.cprofile else None
        try:
            children = {"sim": stack.start("sim", ["sim", *common, "--lockstep", "--out", f"udpout:127.0.0.1:{vehicle_port}",
                                                    "--tlog", str(Path(tmp) / "sim.tlog")]).proc}
            learner = Learner(config, Path(tmp) / "run", f"udpin:127.0.0.1:{vehicle_port}",
                              f"udpin:127.0.0.1:{station_port}" if trainer != "none" else None)
            if trainer != "none":
                children["station"] = stack.start("station", ["station", *common, "--trainer", trainer,
                                                              "--learner", f"udpout:127.0.0.1:{station_port}"]).proc
            # the children's CPU from the learner's first step on (their start-up left out)
            at_first_step: dict[str, float] = {}
            original_run_episode = Learner.run_episode

            def run_episode(self, episode):
                if not at_first_step:
                    at_first_step.update({n: proc_cpu_s(p.pid) for n, p in children.items()})
                return original_run_episode(self, episode)

            Learner.run_episode = run_episode
            for label, cls, name in PARTS:
                meter.wrap(label, cls, name)
            wall0 = time.perf_counter()
            if profiler:
                profiler.enable()
            summary = learner.run(args.episodes)
            if profiler:
                profiler.disable()
            wall = time.perf_counter() - wall0
            children_cpu = {n: proc_cpu_s(p.pid) - at_first_step[n] for n, p in children.items()}
        finally:
            stack.stop()
        if profiler:
            profiler.dump_stats(str(Path(tmp) / "learner.prof"))
            for name in ("learner", *children):
                print_top(Path(tmp) / f"{name}.prof", name, summary["steps"], args.cprofile)
    steps = summary["steps"]
    rows = [{"part": label, "us_per_step": round(meter.ns[label] / 1e3 / steps, 1), "calls": meter.calls[label]}
            for label, _, _ in PARTS]
    rows += [{"part": f"{name} process (CPU from /proc, start-up excluded)",
              "us_per_step": round(1e6 * cpu / steps, 1), "calls": None} for name, cpu in children_cpu.items()]
    total = meter.ns[PARTS[0][0]] / 1e3 / steps + sum(1e6 * c / steps for c in children_cpu.values())
    result = {
        "benchmark": "profile_step", "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine(), "command": " ".join(["python", "benchmarks/profile_step.py", *sys.argv[1:]]),
        "task": args.task, "agent": args.agent, "episodes": args.episodes, "steps": steps,
        "wall_s": round(wall, 2), "rows": rows, "total_us_per_step": round(total, 1),
    }
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    print(f"{args.task} {args.agent}, {steps} steps in {wall:.1f} s, load {result['machine']['loadavg_at_start']}")
    print(f"{'part':58s} {'CPU us/step':>12s}")
    for row in rows:
        print(f"{row['part']:58s} {row['us_per_step']:12.1f}")
    print(f"{'all three processes':58s} {total:12.1f}")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
