#!/usr/bin/env python
"""The simulator's memory over a long lockstep run with its tlog on.

Starts `auv-sil sim --lockstep --tlog FILE` in a subprocess, steps it --steps times with the bare
controller of bench_lockstep.py (rudder varying every step, an episode reset every
--episode-steps), and samples the simulator's RSS (psutil) every --sample-every steps. Reports the
growth after the warm-up (from the first sample to the last) and per 1e5 steps, and writes
benchmarks/results/sim_memory.json.

    /tmp/venv/bin/python benchmarks/bench_sim_memory.py                 # 1e6 steps (~10 min)
    /tmp/venv/bin/python benchmarks/bench_sim_memory.py --steps 200000  # shorter
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine_info import machine  # noqa: E402
from bench_lockstep import (REPO, BareController, Pinning, rudder_of, start_sim,  # noqa: E402
                            stop_process)

RESULTS = REPO / "benchmarks" / "results" / "sim_memory.json"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="lockstep steps (default 1e6)")
    parser.add_argument("--sample-every", type=int, default=100_000, help="RSS sample period in steps")
    parser.add_argument("--episode-steps", type=int, default=1000,
                        help="SIM_RESET every this many steps, as a training run does (0: never)")
    parser.add_argument("--pin", action="store_true", help="pin both processes to one core (faster here)")
    parser.add_argument("--tlog", type=Path, help="tlog path (default: a temporary file, deleted)")
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"JSON results (default {RESULTS})")
    args = parser.parse_args(argv)
    if args.steps < args.sample_every or args.sample_every < 1:
        parser.error("need --steps >= --sample-every >= 1")

    tmp = tempfile.TemporaryDirectory()
    tlog = args.tlog or Path(tmp.name) / "sim.tlog"
    ctl = BareController()
    proc = start_sim(ctl.port, str(tlog))
    samples = []
    started = datetime.datetime.now().astimezone()
    try:
        sim = psutil.Process(proc.pid)
        ctl.wait_peer()
        ctl.sync()
        ctl.arm()
        t0 = time.perf_counter()
        samples.append({"step": 0, "rss_mb": sim.memory_info().rss / 2**20, "wall_s": 0.0,
                        "tlog_mb": tlog.stat().st_size / 2**20 if tlog.exists() else 0.0})
        print(f"{'step':>9} {'RSS MB':>8} {'tlog MB':>8} {'wall s':>8} {'steps/s':>8}", flush=True)
        reset_id = 0
        last_t, last_step = t0, 0
        with Pinning(args.pin, proc.pid):
            for i in range(1, args.steps + 1):
                ctl.step(rudder_of(i))
                if args.episode_steps and i % args.episode_steps == 0:
                    reset_id += 1
                    ctl.reset(reset_id)
                if i % args.sample_every == 0:
                    now = time.perf_counter()
                    sample = {"step": i, "rss_mb": sim.memory_info().rss / 2**20, "wall_s": now - t0,
                              "tlog_mb": tlog.stat().st_size / 2**20,
                              "steps_per_s": (i - last_step) / (now - last_t)}
                    last_t, last_step = now, i
                    samples.append(sample)
                    print(f"{i:9d} {sample['rss_mb']:8.1f} {sample['tlog_mb']:8.1f} {sample['wall_s']:8.0f} "
                          f"{sample['steps_per_s']:8.0f}", flush=True)
    finally:
        ctl.close()
        summary = stop_process(proc, timeout=30)
        tmp.cleanup()
    warm = samples[1]  # the first sample after the warm-up (sample_every steps)
    last = samples[-1]
    per_1e5 = (last["rss_mb"] - warm["rss_mb"]) / max(1, last["step"] - warm["step"]) * 1e5 \
        if last["step"] > warm["step"] else math.nan
    result = {
        "benchmark": "sim_memory", "date": started.isoformat(timespec="seconds"), "machine": machine(with_load=False),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "steps": args.steps, "sample_every": args.sample_every, "episode_steps": args.episode_steps,
        "pinned": args.pin, "samples": samples,
        "rss_start_mb": samples[0]["rss_mb"], "rss_after_warmup_mb": warm["rss_mb"],
        "rss_end_mb": last["rss_mb"], "rss_peak_sampled_mb": max(s["rss_mb"] for s in samples),
        "growth_after_warmup_mb": last["rss_mb"] - warm["rss_mb"],
        "growth_per_1e5_steps_mb": per_1e5,
        "tlog_mb": last["tlog_mb"], "tlog_bytes_per_step": last["tlog_mb"] * 2**20 / last["step"],
        "mean_steps_per_s": last["step"] / last["wall_s"],
        "resends": ctl.resends,
        "sim_summary": next((json.loads(ln) for ln in reversed(summary.splitlines()) if ln.startswith("{")), None),
    }
    print(f"RSS {result['rss_start_mb']:.1f} MB at start, {result['rss_after_warmup_mb']:.1f} MB after "
          f"{warm['step']} steps, {result['rss_end_mb']:.1f} MB after {last['step']}: growth after warm-up "
          f"{result['growth_after_warmup_mb']:+.2f} MB ({per_1e5:+.3f} MB per 1e5 steps); tlog "
          f"{result['tlog_mb']:.0f} MB ({result['tlog_bytes_per_step']:.0f} B/step); "
          f"{result['mean_steps_per_s']:.0f} steps/s; {ctl.resends} resends")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
