#!/usr/bin/env python
"""What a greedy rule (auv_sil/greedy.py: hysteresis, blend, low-pass) does to runs' kept
policies, without retraining (docs/results, "The rudder" and "The greedy rule").

For each run directory and each rule: the run's kept policy, exported as `auv-sil export`
writes it, flown by that rule from the learner's evaluation starts (and with --selection also
from its policy-selection starts), each with its noise seed, on a lockstep `auv-sil sim` of the
run's own config, envelope off (as the learner's greedy flights fly). Prints, per rule and task,
the mean over the runs of mean |d|, RMS and rudder travel as ratios to LOS+PID's from the
evaluation starts (`--los-pid TASK=D,RMS,TRAVEL`; default: the report seeds' baseline) and the
runs that lost a start; writes one row per run, rule and set of starts as CSV.

    python docs/probe_greedy_rules.py --rules "hysteresis=0.15" "hysteresis=0.15 lowpass=0.5" \\
        --selection --csv probe.csv SWEEP/runs/*__dqnhe__seed*
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from auv_sil.config import load_config  # noqa: E402
from auv_sil.greedy import GreedyRule  # noqa: E402
from auv_sil.processes import free_udp_port  # noqa: E402
from autopilot_bridge.bridge import Bridge  # noqa: E402
from autopilot_bridge.episodes import (EVAL_NOISE_SEED, SELECTION_NOISE_SEED, fixed_start_poses,  # noqa: E402
                                       fly_episode, lost_start, selection_start_poses)
from learner.export import policy_from_checkpoint, run_files  # noqa: E402

LOS_PID = {"line": (1.4305, 2.9951, 1.929), "sinusoid": (2.1675, 3.0543, 1.7986)}
"""LOS+PID from the evaluation starts of the report configs (mean |d| m, RMS m, travel deg/s)."""


def fly_rules(run: Path, rules: list[GreedyRule], selection: bool) -> list[dict[str, object]]:
    policy, _ = policy_from_checkpoint(*run_files(run))
    config = load_config(run / "config.yaml", ["envelope.enabled=false"])
    port = free_udp_port()
    sim = subprocess.Popen([sys.executable, "-m", "auv_sil", "sim", "--config", str(run / "config.yaml"),
                            "--lockstep", "--out", f"udpout:127.0.0.1:{port}", "--tlog", ""],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           env={**os.environ, "PYTHONUNBUFFERED": "1"})
    rows = []
    try:
        bridge = Bridge(config, f"udpin:127.0.0.1:{port}")
        bridge.connect()
        starts = [("evaluation", fixed_start_poses(bridge.path, config.episode, config.episode.eval_starts),
                   EVAL_NOISE_SEED)]
        if selection:
            starts.append(("selection", selection_start_poses(bridge.path, config.episode,
                                                              config.agent.policy_selection_starts or 4),
                           SELECTION_NOISE_SEED))
        for rule in rules:
            flown = dataclasses.replace(policy, greedy_rule=rule)
            for name, poses, noise_seed in starts:
                episodes = []
                for i, pose in enumerate(poses, start=1):
                    pilot = flown.pilot()
                    episodes.append(fly_episode(bridge, lambda obs: pilot(obs.state), pose, config.episode,
                                                noise_seed + i))
                terminations = " ".join(e["termination"] for e in episodes)
                d = float(np.mean([e["mean_abs_d_m"] for e in episodes]))
                rows.append({"run": run.name, "task": config.path.task, "rule": str(rule), "starts": name,
                             "mean_abs_d_m": round(d, 4),
                             "rms_cross_track_m": round(float(np.mean([e["rms_cross_track_m"] for e in episodes])), 4),
                             "rudder_travel_deg_s": round(float(np.mean([e["rudder_travel_deg_s"] for e in episodes])), 4),
                             "terminations": terminations, "lost": int(lost_start(terminations, d))})
                print(rows[-1], file=sys.stderr, flush=True)
        bridge.close()
    finally:
        sim.terminate()
        sim.wait(10)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (config.yaml, checkpoint.pt)")
    parser.add_argument("--rules", nargs="+", default=["argmax", "hysteresis=0.15"],
                        help="greedy rules as auv_sil/greedy.py writes them")
    parser.add_argument("--selection", action="store_true", help="also fly the policy-selection starts")
    parser.add_argument("--csv", type=Path, help="per-run rows")
    args = parser.parse_args()
    try:
        rules = [GreedyRule.parse(text) for text in args.rules]
    except ValueError as err:
        parser.error(str(err))
    rows = [row for run in args.runs for row in fly_rules(run, rules, args.selection)]
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    groups: dict[tuple[str, str], list[dict[str, object]]] = defaultdict(list)
    for row in rows:
        if row["starts"] == "evaluation":
            groups[(str(row["task"]), str(row["rule"]))].append(row)
    print("| task | rule | runs | RMS / LOS+PID's | rudder travel / LOS+PID's | mean \\|d\\| (m) | runs with a lost start |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for (task, rule), got in groups.items():
        _, rms, travel = LOS_PID[task]
        print(f"| {task} | {rule} | {len(got)} | {np.mean([r['rms_cross_track_m'] for r in got]) / rms:.2f} | "
              f"{np.mean([r['rudder_travel_deg_s'] for r in got]) / travel:.2f} | "
              f"{np.mean([r['mean_abs_d_m'] for r in got]):.2f} | {sum(int(r['lost']) for r in got)} |")


if __name__ == "__main__":
    main()
