"""`auv-sil experiment --evaluate SWEEP [SWEEP ...] --firmware ARDUROVER`: a sweep's kept policies judged
through real autopilot firmware.

For each task of the sweep: our physics under ArduPilot SITL (as `up --firmware` starts them),
then, one after another on that firmware, LOS+PID from the learner's evaluation starts
(`follow --eval-starts`) and each kept policy of the first `seeds` seeds (exported to a policy
file, flown by `auv-sil fly`, which is what a companion computer runs). Every flight is its own
process on the firmware's MAVLink port, as a companion's would be; the vehicle drives itself back
to each start (a real vehicle has no reset). Beside each policy's firmware figures: the same
policy on our simulator from the same starts (its run's eval.csv row for that network) and
LOS+PID's through the same firmware.

Writes `<out>/firmware.csv` (a row per flight), `<out>/firmware.md` (the table), the policy files
under `<out>/policies/` and each flight's run directory (episodes.csv, tlog, log) under
`<out>/<task>/`.
"""

from __future__ import annotations

import csv
import json
import logging
import re
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from auv_sil.config import load_config
from auv_sil.errors import RuntimeFailure
from auv_sil_cli.launcher import Firmware, Stack, last_json

log = logging.getLogger("auv_sil.firmware_eval")

RUN_NAME = re.compile(r"^(?P<task>line|sinusoid)__(?P<agent>dqne|dqnh|dqnhe)__seed(?P<seed>\d+)$")
PROFILE = ["--set", "profile.name=ardupilot-rover"]
FLIGHT_TIMEOUT_S = 1800.0
"""Wall-clock bound of one flight (two episodes and the drives back), whatever the speedup."""

ROWS = ["task", "agent", "seed", "run", "flown_on", "mean_abs_d_m", "rms_cross_track_m", "rudder_travel_deg_s",
        "rudder_reversals_per_min", "terminations", "takeovers", "sim_mean_abs_d_m", "sim_rms_cross_track_m",
        "sim_rudder_travel_deg_s", "wall_time_s"]


class NothingToEvaluate(ValueError):
    """The sweep directory has no finished run of what was asked (one line, exit 2)."""


@dataclass(frozen=True)
class SweepRun:
    task: str
    agent: str
    seed: int
    path: Path


def sweep_runs(sweeps: list[Path], seeds: int, tasks: list[str], agents: list[str]) -> list[SweepRun]:
    """The finished runs (a checkpoint and done.json) of the first `seeds` seeds of each task and
    agent asked for, in task, agent, seed order, from one sweep or several (e.g. one per agent;
    a run found in two is an error)."""
    found: dict[tuple[str, str], list[SweepRun]] = {}
    for sweep in sweeps:
        runs_dir = sweep / "runs"
        if not runs_dir.is_dir():
            raise NothingToEvaluate(f"--evaluate {sweep}: no runs/ directory there (not an `auv-sil experiment` --out)")
        for d in sorted(runs_dir.iterdir()):
            m = RUN_NAME.match(d.name)
            if m and m["task"] in tasks and m["agent"] in agents and (d / "checkpoint.pt").is_file() \
                    and (d / "done.json").is_file():
                cell = found.setdefault((m["task"], m["agent"]), [])
                twin = next((r for r in cell if r.seed == int(m["seed"])), None)
                if twin is not None:
                    raise NothingToEvaluate(f"--evaluate: {d.name} is in {twin.path.parent.parent} and in {sweep}: "
                                            "name each run once")
                cell.append(SweepRun(m["task"], m["agent"], int(m["seed"]), d))
    if not found:
        raise NothingToEvaluate(f"--evaluate {' '.join(map(str, sweeps))}: no finished run of "
                                f"{'/'.join(tasks)} x {'/'.join(agents)} there")
    chosen = []
    for key in sorted(found, key=lambda k: (tasks.index(k[0]), agents.index(k[1]))):
        chosen += sorted(found[key], key=lambda r: r.seed)[:seeds]
    return chosen


def export_policies(runs: list[SweepRun], out: Path) -> dict[str, Path]:
    """Each run's kept policy as a policy file (what `auv-sil export RUN_DIR` writes)."""
    from auv_sil.policy_file import write
    from learner.export import policy_from_checkpoint, run_files

    files = {}
    for run in runs:
        policy, _ = policy_from_checkpoint(*run_files(run.path))
        files[run.path.name] = out / "policies" / f"{run.path.name}.npz"
        files[run.path.name].parent.mkdir(parents=True, exist_ok=True)
        write(files[run.path.name], policy)
    return files


def _flight(stack: Stack, name: str, args: list[str]) -> dict[str, Any]:
    """One flight as its own process on the firmware; its summary (the last JSON line it printed)."""
    child = stack.start(name, args)
    deadline = time.monotonic() + FLIGHT_TIMEOUT_S
    while child.proc.poll() is None:
        for other in (stack.child("sim"), stack.child("firmware")):  # the vehicle, not the flights before
            if other is not None and other.proc.poll() is not None:
                child.proc.kill()
                raise RuntimeFailure(f"{other.name} died during the flight {name}: exit {other.proc.returncode}\n"
                                     f"{other.tail()}")
        if time.monotonic() > deadline:
            child.proc.kill()
            raise RuntimeFailure(f"{name}: not done within {FLIGHT_TIMEOUT_S:g} s (its log: {child.log_path})")
        time.sleep(0.2)
    summary = last_json(child.log_text())
    if child.proc.returncode != 0 or summary is None or summary.get("error"):
        raise RuntimeFailure(f"{name} failed (exit {child.proc.returncode}): "
                             f"{(summary or {}).get('error') or child.tail(5)} (its log: {child.log_path})")
    return summary


def _row(task: str, agent: str, seed: Any, run: str, summary: dict[str, Any], sim: dict[str, Any]) -> dict[str, Any]:
    episodes = summary.get("per_episode") or []
    takeovers = (summary.get("envelope") or {}).get("takeovers", "")
    return {"task": task, "agent": agent, "seed": seed, "run": run, "flown_on": "firmware",
            "mean_abs_d_m": summary.get("mean_abs_d_m"), "rms_cross_track_m": summary.get("rms_cross_track_m"),
            "rudder_travel_deg_s": summary.get("rudder_travel_deg_s"),
            "rudder_reversals_per_min": summary.get("rudder_reversals_per_min"),
            "terminations": " ".join(str(e.get("termination")) for e in episodes), "takeovers": takeovers,
            "sim_mean_abs_d_m": sim.get("mean_abs_d_m"), "sim_rms_cross_track_m": sim.get("rms_cross_track_m"),
            "sim_rudder_travel_deg_s": sim.get("rudder_travel_deg_s"), "wall_time_s": summary.get("wall_time_s")}


def _sim_figures_of_policy(policy_file: Path) -> dict[str, Any]:
    """The policy on our simulator from the same starts: its run's eval.csv row (the provenance
    the export wrote)."""
    from auv_sil.policy_file import read

    evaluation = read(policy_file).provenance.get("evaluation") or {}
    get = lambda k: float(evaluation[k]) if evaluation.get(k) not in (None, "") else None  # noqa: E731
    return {"mean_abs_d_m": get("eval_mean_abs_d_m"), "rms_cross_track_m": get("eval_rms_cross_track_m"),
            "rudder_travel_deg_s": get("eval_rudder_travel_deg_s")}


def _baseline_on_sim(sweeps: list[Path], task: str) -> dict[str, Any]:
    """LOS+PID on our simulator from the evaluation starts: the first sweep's baseline that has it."""
    for sweep in sweeps:
        path = sweep / "baseline" / f"{task}_eval_starts.json"
        if path.is_file():
            return json.loads(path.read_text())
    return {}


def evaluate_through_firmware(sweeps: list[Path], firmware: Firmware, out: Path, seeds: int, tasks: list[str],
                              agents: list[str], speedup: float, episodes: int = 2) -> dict[str, Any]:
    started = time.monotonic()
    out = out.resolve()  # the firmware runs in its own directory: every path it is given is absolute
    runs = sweep_runs([s.resolve() for s in sweeps], seeds, tasks, agents)
    policies = export_policies(runs, out)
    rows: list[dict[str, Any]] = []
    csv_path = out / "firmware.csv"
    with open(csv_path, "w", newline="", buffering=1) as f:
        writer = csv.DictWriter(f, ROWS)
        writer.writeheader()
        for task in [t for t in tasks if any(r.task == t for r in runs)]:
            task_runs = [r for r in runs if r.task == task]
            config_file = str(task_runs[0].path / "config.yaml")
            config = load_config(config_file)
            v = config.vehicle
            fw = replace(firmware, cruise=(v.cruise_speed, 100.0 * v.propeller_cruise_rpm / v.propeller_max_rpm))
            stack = Stack(out / task)
            try:
                stack.start("sim", ["sim", "--config", config_file, "--ardupilot-json", fw.json_address,
                                    "--tlog", str(out / task / "sim.tlog")])
                stack.wait_healthy(stack.child("sim"), "ArduPilot JSON physics up")
                workdir = out / task / "firmware"
                workdir.mkdir(parents=True, exist_ok=True)
                stack.wait_healthy(stack.start_command("firmware", fw.command(speedup, workdir), cwd=workdir),
                                   "Waiting for connection")
                log.info("%s: firmware up (%s, --speedup %g)", task, fw.binary, speedup)
                baseline = _flight(stack, f"los-pid_{task}", [
                    "follow", "--controller", "los-pid", "--eval-starts", "--episodes", str(episodes), "--config",
                    config_file, *PROFILE, "--master", fw.master, "--tlog", str(out / task / "los-pid.tlog")])
                row = _row(task, "los-pid", "", "", baseline, _baseline_on_sim(sweeps, task))
                writer.writerow(row)
                rows.append(row)
                for run in task_runs:
                    name = run.path.name
                    summary = _flight(stack, name, ["fly", "--policy", str(policies[name]), *PROFILE, "--master",
                                                    fw.master, "--episodes", str(episodes),
                                                    "--run-dir", str(out / task / name)])
                    row = _row(task, run.agent, run.seed, name, summary, _sim_figures_of_policy(policies[name]))
                    writer.writerow(row)
                    rows.append(row)
                    log.info("%s through the firmware: mean|d| %.2f m (simulator %s), rudder %.2f deg/s, %.0f s",
                             name, row["mean_abs_d_m"], row["sim_mean_abs_d_m"], row["rudder_travel_deg_s"],
                             row["wall_time_s"])
            finally:
                # the flight in the air first, while the firmware still answers it (its link would
                # otherwise wait for a firmware that is gone), then the vehicle
                flying = next((c.name for c in stack.children if c.name not in ("sim", "firmware")
                               and c.proc.poll() is None), None)
                stack.stop(first=flying)
    table = firmware_table(rows)
    (out / "firmware.md").write_text(table + "\n")
    print(table, flush=True)
    return {"command": "experiment --evaluate", "sweeps": [str(s) for s in sweeps], "firmware": str(firmware.binary),
            "speedup": speedup, "flights": len(rows), "csv": str(csv_path), "table": str(out / "firmware.md"),
            "wall_time_s": round(time.monotonic() - started, 1)}


def _mean(values: list[Any]) -> float | None:
    got = [float(v) for v in values if v not in (None, "")]
    return sum(got) / len(got) if got else None


def firmware_table(rows: list[dict[str, Any]]) -> str:
    """Per task and agent, means over the seeds flown: through the firmware beside the simulator,
    as ratios to LOS+PID's through the same firmware from the same starts. mean |d| is of the
    navigation the flight had (the firmware's EKF through the firmware, ours on the simulator);
    RMS is of the true track (the firmware's SIMSTATE, our SIM_STATE)."""
    def fmt(x: float | None, digits: int = 2) -> str:
        return "" if x is None else f"{x:.{digits}f}"

    lines = ["| task | agent | seeds | mean \\|d\\| firmware (m) | on our simulator (m) | / LOS+PID firmware | "
             "RMS firmware (m) | on our simulator (m) | rudder travel firmware (deg/s) | on our simulator (deg/s) | "
             "/ LOS+PID firmware | path ends | takeovers |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for task in dict.fromkeys(r["task"] for r in rows):
        base = next((r for r in rows if r["task"] == task and r["agent"] == "los-pid"), None)
        for agent in dict.fromkeys(r["agent"] for r in rows if r["task"] == task):
            cell = [r for r in rows if r["task"] == task and r["agent"] == agent]
            d, travel = _mean([r["mean_abs_d_m"] for r in cell]), _mean([r["rudder_travel_deg_s"] for r in cell])
            ratio = lambda x, key: x / float(base[key]) if base and x is not None and base[key] else None  # noqa: E731
            ends = sum(t == "path_end" for r in cell for t in r["terminations"].split())
            flights = sum(len(r["terminations"].split()) for r in cell)
            lines.append(f"| {task} | {agent} | {len(cell) if agent != 'los-pid' else ''} | {fmt(d)} | "
                         f"{fmt(_mean([r['sim_mean_abs_d_m'] for r in cell]))} | "
                         f"{fmt(ratio(d, 'mean_abs_d_m')) if agent != 'los-pid' else '1.00'} | "
                         f"{fmt(_mean([r['rms_cross_track_m'] for r in cell]))} | "
                         f"{fmt(_mean([r['sim_rms_cross_track_m'] for r in cell]))} | "
                         f"{fmt(travel)} | {fmt(_mean([r['sim_rudder_travel_deg_s'] for r in cell]))} | "
                         f"{fmt(ratio(travel, 'rudder_travel_deg_s')) if agent != 'los-pid' else '1.00'} | "
                         f"{ends}/{flights} | {sum(int(r['takeovers'] or 0) for r in cell)} |")
    return "\n".join(lines)
