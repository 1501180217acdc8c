#!/usr/bin/env python
"""Lockstep throughput through `auv-sil netem`: clean vs faulty, and whether the run stays exact.

Rows (each: a fresh `auv-sil sim --lockstep` subprocess, tlog off, stepped by
autopilot_bridge.link.VehicleLink.step after a SIM_RESET; medians over --repeats):

  direct          the link listens where the simulator sends (no relay)
  relay           through netem with no faults (the relay's own cost)
  faulty          through netem with --loss 0.2 --duplicate 0.1 --reorder 0.1 --corrupt 0.01
  faulty_jitter   ... and --delay-ms 1 --jitter-ms 1

`identical` says whether the telemetry the link handed to its listeners (the payloads of every
ATTITUDE, position, SERVO_OUTPUT_RAW and SIM_STATE frame of every step, in order) is byte for byte
that of the direct run of the same repeat; the link stats say what it took (resends, repeats of
a step whose telemetry had a gap, gaps presumed to be non-telemetry, duplicates dropped).

    /tmp/venv/bin/python benchmarks/bench_netem.py [--steps 1000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import math
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from auv_sil.config import load_config  # noqa: E402
from autopilot_bridge.link import VehicleLink  # noqa: E402

CONFIG = REPO / "configs" / "line.yaml"
RESULTS = REPO / "benchmarks" / "results" / "netem.json"
FAULTS = ["--loss", "0.2", "--duplicate", "0.1", "--reorder", "0.1", "--corrupt", "0.01"]
ROWS = {
    "direct": None,
    "relay": [],
    "faulty": FAULTS,
    "faulty_jitter": FAULTS + ["--delay-ms", "1", "--jitter-ms", "1"],
}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen) -> dict | None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    return json.loads(lines[-1]) if lines else None


def run_row(faults: list[str] | None, steps: int, seed: int) -> dict:
    master = free_port()
    out = master if faults is None else free_port()
    procs = []
    if faults is not None:
        procs.append(start(["-m", "auv_sil", "netem", "--listen", f"127.0.0.1:{out}", "--forward",
                            f"127.0.0.1:{master}", *faults, "--seed", str(seed)]))
    sim = start(["-m", "auv_sil", "sim", "--config", str(CONFIG), "--lockstep", "--out",
                 f"udpout:127.0.0.1:{out}", "--tlog", "", "--set", "sim.failsafe_timeout_s=600"])
    config = load_config(str(CONFIG), [])
    link = VehicleLink(config.link, f"udpin:127.0.0.1:{master}")
    digest = hashlib.sha256()
    frames = 0

    def listen(msg) -> None:
        nonlocal frames
        if msg.get_type() in ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "SIM_STATE",
                              "SERVO_OUTPUT_RAW"):
            digest.update(msg.get_msgbuf()[10:-2])  # a v2 frame's payload (the header and crc hold the seq)
            frames += 1

    try:
        link.wait_vehicle(30)
        link.sync_frame()
        link.request_streams()
        link.arm(True)
        link.reset(0.0, 5.0, 0.0, 1.5, 1 + seed)
        link.listeners.append(listen)
        started = time.perf_counter()
        for i in range(steps):
            link.step(0.5 * math.sin(i / 20.0))
        wall = time.perf_counter() - started
    finally:
        link.close()
        sim_summary = stop(sim)
        netem_summary = stop(procs[0]) if procs else None
    stats = link.stats
    return {
        "steps_per_s": round(steps / wall, 1),
        "telemetry_frames": frames,
        "telemetry_sha256": digest.hexdigest(),
        "numbered_detected": link._numbered,
        "link": {"step_resends": stats.step_resends, "step_replays": stats.step_replays,
                 "presumed_gaps": stats.presumed_gaps, "duplicates": stats.duplicates,
                 "stale": stats.stale, "bad_data": stats.bad_data, "command_retries": stats.command_retries},
        "sim_counters": (sim_summary or {}).get("counters"),
        "netem_counters": (netem_summary or {}).get("counters"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    rows: dict[str, list] = {}
    for repeat in range(args.repeats):
        for row, faults in ROWS.items():
            r = run_row(faults, args.steps, args.seed + repeat)
            rows.setdefault(row, []).append(r)
            print(f"repeat {repeat + 1} {row:14s} {r['steps_per_s']:8.1f} steps/s  "
                  f"resends {r['link']['step_resends']:4d} replays {r['link']['step_replays']:5d} "
                  f"presumed {r['link']['presumed_gaps']:3d}", flush=True)
    table: dict[str, dict] = {}
    for row, runs in rows.items():
        # the direct run of the same repeat is the reference for `identical`
        same = [r["telemetry_sha256"] == ref["telemetry_sha256"] for r, ref in zip(runs, rows["direct"])]
        table[row] = {
            "steps_per_s": statistics.median(r["steps_per_s"] for r in runs),
            "all": [r["steps_per_s"] for r in runs],
            "identical_to_direct": all(same),
            "identical_runs": f"{sum(same)}/{len(same)}",
            "last": runs[-1],
        }
    direct = table["direct"]["steps_per_s"]
    for row in ROWS:
        table[row]["ratio_to_direct"] = round(table[row]["steps_per_s"] / direct, 3)
    record = {
        "benchmark": "netem",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": "python benchmarks/bench_netem.py " + " ".join(sys.argv[1:]),
        "steps": args.steps, "repeats": args.repeats, "nproc": os.cpu_count(),
        "faults": {row: f for row, f in ROWS.items()},
        "results": table,
    }
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(record, indent=2) + "\n")
    print(f"\n{'row':14s} {'steps/s':>9s} {'x direct':>9s}  identical")
    for row in ROWS:
        t = table[row]
        print(f"{row:14s} {t['steps_per_s']:9.1f} {t['ratio_to_direct']:9.3f}  {t['identical_runs']}")
    print(f"wrote {RESULTS.relative_to(REPO)}")


if __name__ == "__main__":
    main()
