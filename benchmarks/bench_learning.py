#!/usr/bin/env python
"""DQNE learning speed on the line task: episodes to converge, `paper` vs `improved` agent preset.

Every run is what a user runs: `auv-sil sim --lockstep` (tlog off) in a subprocess and
`auv-sil learn --agent dqne --seed S --set agent.preset=P` against it over MAVLink, on
configs/line.yaml (150 m line, start 5-15 m either side, 40 m corridor, 1500-step cap), with
the learner's periodic greedy evaluation switched on (`episode.eval_every=K`,
`episode.eval_starts=3`): after every K-th training episode, 3 greedy episodes (no exploration,
no learning) from the same fixed starts (+-5 m, +10 / -10 m... `episodes.fixed_start_poses`)
with the same simulator noise seeds every time. Everything else is the config's defaults
(learn from step 200, one update per step, batch 64, episode-based
epsilon 1 -> 0.05 over 20 episodes, gamma 0.95, target copy every 200 updates).

Convergence, precisely (one rule for every run):

  e_k        the evaluation points (training episodes K, 2K, ..., E);
  m(e)       mean over the 3 greedy episodes of mean |d| (the paper's distance, estimated), m;
  L          the run's final level: the median of m over the last 3 evaluation points;
  tol        max(0.10 * L, 0.5 m);
  converged  "episodes to converge" = the first e_k such that |m(e_j) - L| <= tol for every
             j >= k (it gets within tolerance of the final level and stays there).

A run whose final level is bad still "converges" (to something bad), and a run whose last
evaluation is off its final level does not converge at all (None: "not within E episodes"): read
the episodes together with the final figures. Secondary figure: the first evaluation point whose
m is within 0.5 m of LOS+PID's on the same fixed starts ("first good greedy policy"). Final figures: the greedy evaluation at the last episode E: mean |d| and
the RMS of the true cross-track error (simulator ground truth; mean over the 3 starts of each
episode's RMS). Baselines on the same task: `auv-sil follow --controller los-pid --episodes 5`
(its own random starts from episode.seed 0, the number the CLI gives) and LOS+PID from the
evaluation's own 3 fixed starts and noise seeds (`los_pid_fixed`, apples to apples).

Results go to benchmarks/results/learning.json. Runs accumulate: a second invocation with the same
--episodes/--eval-every/--set adds its (preset, seed) runs to the file (so a long benchmark can run
in parts, one at a time), --fresh starts over.

    /tmp/venv/bin/python benchmarks/bench_learning.py --seeds 0 1 2 3 4 --episodes 50   # full
    /tmp/venv/bin/python benchmarks/bench_learning.py --presets paper --seeds 0 1 2 3 4  # a half
    /tmp/venv/bin/python benchmarks/bench_learning.py --quick                           # smoke test
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import os
import platform
import shutil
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
CONFIG = REPO / "configs" / "line.yaml"
RESULTS = REPO / "benchmarks" / "results" / "learning.json"
EVAL_STARTS = 3



def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Sim:
    """`auv-sil sim --lockstep` on a fresh port, stopped by its PID."""

    def __init__(self, overrides: list[str], cwd: Path):
        self.port = free_udp_port()
        cmd = [sys.executable, "-m", "auv_sil", "sim", "--config", str(CONFIG), "--lockstep",
               "--out", f"udpout:127.0.0.1:{self.port}", "--tlog", "", "--log-level", "WARNING"]
        for o in overrides:
            cmd += ["--set", o]
        self.proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    @property
    def master(self) -> str:
        return f"udpin:127.0.0.1:{self.port}"

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait()


def cli(args: list[str], cwd: Path, timeout: float) -> dict:
    done = subprocess.run([sys.executable, "-m", "auv_sil", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)
    if done.returncode != 0:
        raise RuntimeError(f"auv-sil {args[0]} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def sets(overrides: list[str]) -> list[str]:
    out = []
    for o in overrides:
        out += ["--set", o]
    return out


# --------------------------------------------------------------------------- convergence
def convergence(points: list[tuple[int, float]], rel: float = 0.10, abs_m: float = 0.5) -> dict:
    """Episodes to converge by the module docstring's rule, from (episode, mean |d|) points."""
    if not points:
        return {"episodes_to_converge": None, "final_level_m": None, "tolerance_m": None}
    values = [m for _, m in points]
    level = statistics.median(values[-3:])
    tol = max(rel * level, abs_m)
    first = None
    for k in range(len(points)):
        if all(abs(m - level) <= tol for _, m in points[k:]):
            first = points[k][0]
            break
    return {"episodes_to_converge": first, "final_level_m": round(level, 4), "tolerance_m": round(tol, 4)}


# --------------------------------------------------------------------------- runs
def run_dqne(preset: str, seed: int, episodes: int, eval_every: int, overrides: list[str], work: Path) -> dict:
    run_dir = work / f"{preset}_{seed}"
    sim = Sim(overrides, work)
    t0 = time.monotonic()
    try:
        summary = cli(["learn", "--config", str(CONFIG), "--master", sim.master, "--agent", "dqne",
                       "--episodes", str(episodes), "--seed", str(seed), "--run-dir", str(run_dir),
                       "--log-level", "WARNING",
                       *sets([f"agent.preset={preset}", f"episode.eval_every={eval_every}",
                              f"episode.eval_starts={EVAL_STARTS}", "episode.checkpoint_every=1000",
                              *overrides])],
                      work, timeout=6 * 3600)
    finally:
        sim.stop()
    wall = time.monotonic() - t0
    with open(run_dir / "eval.csv") as f:
        evals = [{"episode": int(r["episode"]), "mean_abs_d_m": float(r["eval_mean_abs_d_m"]),
                  "rms_cross_track_m": float(r["eval_rms_cross_track_m"]),
                  "terminations": r["eval_terminations"].split()} for r in csv.DictReader(f)]
    with open(run_dir / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    conv = convergence([(e["episode"], e["mean_abs_d_m"]) for e in evals])
    last = evals[-1]
    best = min(evals, key=lambda e: e["mean_abs_d_m"])
    record = {
        "preset": preset, "seed": seed, "episodes": episodes, **conv,
        "final_eval_episode": last["episode"], "final_eval_mean_abs_d_m": last["mean_abs_d_m"],
        "final_eval_rms_cross_track_m": last["rms_cross_track_m"], "final_eval_terminations": last["terminations"],
        "best_eval_episode": best["episode"], "best_eval_mean_abs_d_m": best["mean_abs_d_m"],
        "evals": evals,
        "training": {"steps": summary["steps"], "updates": summary["updates"],
                     "terminations": {t: sum(r["termination"] == t for r in rows)
                                      for t in sorted({r["termination"] for r in rows})},
                     "mean_abs_d_m_per_episode": [float(r["mean_abs_d_m"]) for r in rows],
                     "median_train_steps_per_s": statistics.median(float(r["steps_per_s"]) for r in rows)},
        "wall_s": round(wall, 1),
    }
    shutil.rmtree(run_dir, ignore_errors=True)  # the tlog is large; the figures are in the record
    return record


def baseline_follow(overrides: list[str], work: Path) -> dict:
    sim = Sim(overrides, work)
    try:
        out = cli(["follow", "--config", str(CONFIG), "--master", sim.master, "--controller", "los-pid",
                   "--episodes", "5", "--log-level", "WARNING", *sets(overrides)], work, timeout=1800)
    finally:
        sim.stop()
    return {"command": "auv-sil follow --config configs/line.yaml --controller los-pid --episodes 5",
            "mean_abs_d_m": out["mean_abs_d_m"], "rms_cross_track_m": out["rms_cross_track_m"],
            "per_episode": out.get("per_episode")}


def baseline_fixed_starts(overrides: list[str], work: Path) -> dict:
    """LOS+PID from the greedy evaluation's fixed starts and noise seeds (in-process bridge)."""
    from auv_sil.config import load_config
    from autopilot_bridge.bridge import Bridge
    from autopilot_bridge.controllers import LosPid
    from autopilot_bridge.episodes import fixed_start_poses, termination
    from autopilot_bridge.episodes import EVAL_NOISE_SEED

    config = load_config(CONFIG, [f"episode.eval_starts={EVAL_STARTS}", *overrides])
    sim = Sim(overrides, work)
    bridge = Bridge(config, sim.master)
    g = config.guidance
    controller = LosPid(g.pid_kp, g.pid_ki, g.pid_kd, math.radians(config.safety.max_rudder_deg))
    results = []
    try:
        bridge.connect()
        dt = config.link.control_period_s
        for i, pose in enumerate(fixed_start_poses(bridge.path, config.episode, EVAL_STARTS), start=1):
            obs = bridge.begin_episode(pose.north, pose.east, pose.heading, pose.speed, EVAL_NOISE_SEED + i)
            controller.reset()
            abs_d, xte_sq, steps, reason = [], [], 0, None
            while reason is None:
                obs = bridge.step(controller(obs, dt))
                steps += 1
                abs_d.append(abs(obs.d))
                if obs.truth_cross_track is not None:
                    xte_sq.append(obs.truth_cross_track ** 2)
                reason = termination(obs.d, obs.finished, steps, config.episode, obs.breach)
            results.append({"start_offset_m": round(pose.offset_m, 3), "steps": steps, "termination": reason,
                            "mean_abs_d_m": round(sum(abs_d) / len(abs_d), 4),
                            "rms_cross_track_m": round(math.sqrt(sum(xte_sq) / len(xte_sq)), 4)})
    finally:
        bridge.close()
        sim.stop()
    return {"what": "LOS+PID from the 3 fixed evaluation starts and noise seeds",
            "mean_abs_d_m": round(statistics.mean(r["mean_abs_d_m"] for r in results), 4),
            "rms_cross_track_m": round(statistics.mean(r["rms_cross_track_m"] for r in results), 4),
            "per_episode": results}


# --------------------------------------------------------------------------- summary
def first_good(run: dict, good_m: float | None) -> int | None:
    """First evaluation point whose mean |d| is within 0.5 m of LOS+PID's on the same starts."""
    if good_m is None:
        return None
    return next((e["episode"] for e in run["evals"] if e["mean_abs_d_m"] <= good_m + 0.5), None)


def summarise(runs: list[dict], baseline: dict | None = None) -> dict:
    good_m = (baseline or {}).get("fixed_starts", {}).get("mean_abs_d_m")
    out = {}
    for preset in sorted({r["preset"] for r in runs}):
        rs = sorted((r for r in runs if r["preset"] == preset), key=lambda r: r["seed"])
        conv = [r["episodes_to_converge"] for r in rs if r["episodes_to_converge"] is not None]
        out[preset] = {
            "seeds": [r["seed"] for r in rs],
            "episodes_to_converge": [r["episodes_to_converge"] for r in rs],
            "converged_runs": f"{len(conv)}/{len(rs)}",
            "episodes_to_converge_median_of_converged": statistics.median(conv) if conv else None,
            "episodes_to_converge_range_of_converged": [min(conv), max(conv)] if conv else None,
            "final_level_m": [r["final_level_m"] for r in rs],
            "final_eval_mean_abs_d_m_median": round(statistics.median(r["final_eval_mean_abs_d_m"] for r in rs), 4),
            "final_eval_rms_cross_track_m": [r["final_eval_rms_cross_track_m"] for r in rs],
            "final_eval_rms_cross_track_m_median": round(statistics.median(r["final_eval_rms_cross_track_m"] for r in rs), 4),
            "final_evals_all_path_end": sum(all(t == "path_end" for t in r["final_eval_terminations"]) for r in rs),
            "best_eval_mean_abs_d_m_median": round(statistics.median(r["best_eval_mean_abs_d_m"] for r in rs), 4),
            "first_eval_within_0.5m_of_los_pid": [first_good(r, good_m) for r in rs],
            "wall_s_total": round(sum(r["wall_s"] for r in rs), 1),
        }
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="+", default=["paper", "improved"], choices=["paper", "improved"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--eval-every", type=int, default=5)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V",
                   help="config override for the simulator and the learner (e.g. path.length_m=60)")
    p.add_argument("--quick", action="store_true",
                   help="smoke test: seeds 0 1, 10 episodes, eval every 5, 40 m line")
    p.add_argument("--no-baseline", action="store_true", help="skip the LOS+PID baseline runs")
    p.add_argument("--fresh", action="store_true", help="discard runs already in the results file")
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--resummarise", action="store_true", help="only recompute the summary of the results file")
    args = p.parse_args()
    if args.resummarise:
        result = json.loads(args.out.read_text())
        result["summary"] = summarise(result["runs"], result.get("baseline"))
        args.out.write_text(json.dumps(result, indent=2) + "\n")
        print(json.dumps(result["summary"]))
        return 0
    if args.quick:
        if args.seeds == p.get_default("seeds"):
            args.seeds = [0, 1]
        args.episodes, args.eval_every = 10, 5
        args.overrides = ["path.length_m=40", *args.overrides]
        if args.out == RESULTS:
            args.out = RESULTS.with_name("learning_quick.json")

    key = {"episodes": args.episodes, "eval_every": args.eval_every, "eval_starts": EVAL_STARTS,
           "overrides": args.overrides, "config": str(CONFIG.relative_to(REPO))}
    previous = {}
    if args.out.exists() and not args.fresh:
        try:
            previous = json.loads(args.out.read_text())
        except json.JSONDecodeError:
            previous = {}
        if previous.get("setup") != key:
            print(f"{args.out}: different setup, starting over", file=sys.stderr)
            previous = {}
    runs = {f"{r['preset']}/{r['seed']}": r for r in previous.get("runs", [])}
    commands = previous.get("commands", [])
    commands.append("python benchmarks/bench_learning.py " + " ".join(sys.argv[1:]))
    work = Path(tempfile.mkdtemp(prefix="bench-learning-"))
    result = {"benchmark": "learning", "setup": key, "machine": _machine(with_load=False), "commands": commands,
              "convergence_rule": "first greedy-evaluation point e_k with |m(e_j) - L| <= max(0.1 L, 0.5 m) "
                                  "for all j >= k; m = mean over 3 fixed starts of mean |d|; "
                                  "L = median of m over the last 3 evaluation points"}
    try:
        if "baseline" in previous:  # same setup: the baseline does not change between parts
            result["baseline"] = previous["baseline"]
        elif not args.no_baseline:
            print("baseline: LOS+PID ...", file=sys.stderr, flush=True)
            result["baseline"] = {"follow": baseline_follow(args.overrides, work),
                                  "fixed_starts": baseline_fixed_starts(args.overrides, work)}
        for preset in args.presets:
            for seed in args.seeds:
                print(f"{datetime.datetime.now():%H:%M:%S} {preset} seed {seed}: {args.episodes} episodes ...",
                      file=sys.stderr, flush=True)
                rec = run_dqne(preset, seed, args.episodes, args.eval_every, args.overrides, work)
                runs[f"{preset}/{seed}"] = rec
                print(f"  converged at {rec['episodes_to_converge']} (final level {rec['final_level_m']} m), "
                      f"final greedy RMS {rec['final_eval_rms_cross_track_m']} m, {rec['wall_s']} s",
                      file=sys.stderr, flush=True)
                result["date"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
                result["runs"] = sorted(runs.values(), key=lambda r: (r["preset"], r["seed"]))
                result["summary"] = summarise(result["runs"], result.get("baseline"))
                args.out.parent.mkdir(parents=True, exist_ok=True)
                args.out.write_text(json.dumps(result, indent=2) + "\n")  # after every run: partial results survive
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if "runs" not in result:
        result["runs"] = sorted(runs.values(), key=lambda r: (r["preset"], r["seed"]))
        result["summary"] = summarise(result["runs"], result.get("baseline")) if runs else {}
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    base = result.get("baseline", {})
    print(json.dumps({"command": "bench_learning", "results": str(args.out),
                      "summary": {k: {kk: v[kk] for kk in ("episodes_to_converge", "converged_runs",
                                                            "final_eval_rms_cross_track_m_median")}
                                  for k, v in result["summary"].items()},
                      "los_pid_rms_follow": base.get("follow", {}).get("rms_cross_track_m"),
                      "los_pid_rms_fixed_starts": base.get("fixed_starts", {}).get("rms_cross_track_m")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
