#!/usr/bin/env python
"""CPU per lockstep step of the whole three-process stack (`auv-sil up`), and what that makes
of the full experiment sweep.

Runs `auv-sil up --config configs/line.yaml --agent dqnhe --trainer simulated --episodes N` (the
README's main job, shorter) once per code tree per repeat, trees taking turns, and measures the
wall time and the CPU time of `up` and all its children (getrusage RUSAGE_CHILDREN: the
simulator, learner and station are waited for by `up`, so their CPU is included), per step.
Process start-up (imports, ~2-5 s of CPU for the three) is included; that is what a sweep pays,
too. `--tree DIR` adds another checkout (e.g. `git worktree add /tmp/before <commit>`) to compare
side by side: the tree's code runs via PYTHONPATH, with this venv's packages.

The sweep projection: the full default sweep's step count (measured from a finished experiment's
metrics.csv files, or given with --sweep-steps) times CPU per step, over the cores.

    python benchmarks/bench_stack.py --episodes 6 --repeats 3 --tree /tmp/before
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine_info import machine  # noqa: E402  (benchmarks/ is sys.path[0])

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "stack.json"


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_up(tree: Path, episodes: int, seed: int) -> dict:
    """One `auv-sil up` from `tree`; its wall time, steps and CPU (all processes)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    with tempfile.TemporaryDirectory(prefix="bench-stack-") as tmp:
        cmd = [sys.executable, "-m", "auv_sil", "up", "--config", str(tree / "configs" / "line.yaml"),
               "--agent", "dqnhe", "--trainer", "simulated", "--episodes", str(episodes),
               "--set", f"agent.seed={seed}", "--run-dir", str(Path(tmp) / "run")]
        cpu0, t0 = children_cpu_s(), time.perf_counter()
        out = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True)
        wall, cpu = time.perf_counter() - t0, children_cpu_s() - cpu0
        if out.returncode != 0:
            raise SystemExit(f"{tree}: `up` failed ({out.returncode}):\n{out.stderr[-3000:]}")
        summary = json.loads(out.stdout.strip().splitlines()[-1])
    steps = summary["learner"]["steps"]
    return {"tree": str(tree), "steps": steps, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
            "cpu_ms_per_step": round(1000 * cpu / steps, 3), "steps_per_wall_s": round(steps / wall, 1),
            "final_mean_abs_d_m": summary["learner"]["final_mean_abs_d_m"]}


def sweep_steps(experiment_dir: Path) -> int:
    """Lockstep steps of a finished experiment: training (metrics.csv) plus greedy evaluation
    (eval.csv, eval_steps) episodes of every run."""
    import csv

    total = 0
    for name, column in (("metrics.csv", "steps"), ("eval.csv", "eval_steps")):
        for path in experiment_dir.rglob(name):
            with open(path) as f:
                total += sum(int(float(row[column])) for row in csv.DictReader(f))
    return total


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tree", action="append", type=Path, default=[],
                   help="another checkout to measure side by side (repeatable)")
    p.add_argument("--sweep-steps", type=int, default=0, help="steps of the full sweep, for the projection")
    p.add_argument("--sweep-from", type=Path, help="a finished experiment dir whose steps to count and scale")
    p.add_argument("--sweep-scale", type=float, default=1.0,
                   help="multiply --sweep-from's steps by this (e.g. 10/3 for 3 of 10 seeds)")
    p.add_argument("--no-write", action="store_true")
    args = p.parse_args()

    trees = [REPO, *[t.resolve() for t in args.tree]]
    runs: dict[str, list[dict]] = {str(t): [] for t in trees}
    started = datetime.datetime.now(datetime.timezone.utc)
    for r in range(args.repeats):
        for tree in trees if r % 2 == 0 else trees[::-1]:  # alternate: load drift hits all alike
            row = run_up(tree, args.episodes, args.seed)
            runs[str(tree)].append(row)
            print(json.dumps(row), flush=True)
    medians = {t: {k: statistics.median(row[k] for row in rows)
                   for k in ("cpu_ms_per_step", "steps_per_wall_s", "wall_s", "steps")}
               for t, rows in runs.items()}
    steps = args.sweep_steps or (round(sweep_steps(args.sweep_from) * args.sweep_scale) if args.sweep_from else 0)
    cores = len(os.sched_getaffinity(0))
    print(f"\n{'tree':<40} {'CPU ms/step':>12} {'steps/s (1 stack)':>18}")
    for t, m in medians.items():
        line = f"{t:<40} {m['cpu_ms_per_step']:>12.3f} {m['steps_per_wall_s']:>18.1f}"
        if steps:
            m["sweep_projection_min"] = round(steps * m["cpu_ms_per_step"] / 1000 / cores / 60, 1)
            line += f"   full sweep ({steps:,} steps on {cores} cores): {m['sweep_projection_min']} min"
        print(line)
    if len(trees) > 1:
        base = medians[str(REPO)]["cpu_ms_per_step"]
        for t in trees[1:]:
            print(f"CPU per step, this tree / {t}: {base / medians[str(t)]['cpu_ms_per_step']:.2f}")
    if not args.no_write:
        RESULTS.write_text(json.dumps({
            "command": " ".join(["python", "benchmarks/bench_stack.py", *sys.argv[1:]]),
            "started_utc": started.isoformat(timespec="seconds"), "machine": machine(),
            "load_avg_at_end": os.getloadavg(), "sweep_steps": steps, "medians": medians, "runs": runs,
        }, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
