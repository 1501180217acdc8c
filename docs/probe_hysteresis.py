#!/usr/bin/env python
"""What hysteresis on the greedy choice (agent.greedy_hysteresis) does to a run's kept policy,
without retraining (docs/results, "The rudder").

For each run directory and each margin: the run's kept policy, exported as `auv-sil export`
writes it, with that margin, flown by `auv-sil fly`'s code from the learner's two evaluation
starts (their noise seeds) on a lockstep `auv-sil sim` of the run's own config, envelope off (as
the learner's evaluations fly). Prints, per margin, the mean over the runs of mean |d|, rudder
travel and the starts lost, and writes the per-run rows as CSV.

    python docs/probe_hysteresis.py --margins 0 0.1 0.2 0.3 --csv probe.csv SWEEP/runs/line__dqnhe__seed*
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from auv_sil.config import load_config  # noqa: E402
from auv_sil.greedy import GreedyRule  # noqa: E402
from auv_sil.processes import free_udp_port  # noqa: E402
from autopilot_bridge.episodes import lost_start  # noqa: E402
from autopilot_bridge.fly import fly  # noqa: E402
from learner.export import policy_from_checkpoint, run_files  # noqa: E402


def fly_with_margin(run: Path, margin: float, work: Path) -> dict[str, float | str]:
    policy, _ = policy_from_checkpoint(*run_files(run))
    policy = dataclasses.replace(policy, greedy_rule=GreedyRule(hysteresis=margin))
    config = load_config(run / "config.yaml", ["envelope.enabled=false"])
    port = free_udp_port()
    sim_log = open(work / f"sim_{run.name}_{margin}.log", "w")
    sim = subprocess.Popen([sys.executable, "-m", "auv_sil", "sim", "--config", str(run / "config.yaml"),
                            "--lockstep", "--out", f"udpout:127.0.0.1:{port}"], stdout=sim_log, stderr=subprocess.STDOUT,
                           env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        summary = fly(config, policy, f"udpin:127.0.0.1:{port}", 2, work / f"{run.name}_{margin}")
    finally:
        sim.terminate()
        sim.wait(10)
        sim_log.close()
    terminations = " ".join(str(e["termination"]) for e in summary["per_episode"])
    return {"run": run.name, "margin": margin, "mean_abs_d_m": summary["mean_abs_d_m"],
            "rms_cross_track_m": summary["rms_cross_track_m"], "rudder_travel_deg_s": summary["rudder_travel_deg_s"],
            "terminations": terminations, "lost": int(lost_start(terminations, summary["mean_abs_d_m"]))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (config.yaml, checkpoint.pt)")
    parser.add_argument("--margins", nargs="+", type=float, default=[0.0, 0.1, 0.2, 0.3])
    parser.add_argument("--csv", type=Path, help="per-run rows")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for run in args.runs:
            for margin in args.margins:
                rows.append(fly_with_margin(run, margin, Path(tmp)))
                print(rows[-1], file=sys.stderr, flush=True)
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    print("| margin | runs | mean \\|d\\| (m) | RMS (m) | rudder travel (deg/s) | runs with a lost start |")
    print("|---:|---:|---:|---:|---:|---:|")
    for margin in args.margins:
        got = [r for r in rows if r["margin"] == margin]
        print(f"| {margin:g} | {len(got)} | {np.mean([r['mean_abs_d_m'] for r in got]):.3f} | "
              f"{np.mean([r['rms_cross_track_m'] for r in got]):.3f} | "
              f"{np.mean([r['rudder_travel_deg_s'] for r in got]):.3f} | {sum(r['lost'] for r in got)} |")


if __name__ == "__main__":
    main()
