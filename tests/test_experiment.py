"""`auv-sil experiment --quick`: the whole pipeline end to end, every artefact produced."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

from auv_sil.config import load_config
from learner.experiment import (ABLATIONS, ablation_names, ablation_plan, config_file, episodes_to_converge,
                                kept_by, run_figures, without_selection)
from processes import command_of, descendants


@pytest.mark.timeout(1200)  # the subprocess's own limit: 6 lockstep runs take ~3 min alone, more on shared cores
def test_quick_experiment_produces_every_artefact(tmp_path):
    out = tmp_path / "exp"
    done = subprocess.run([sys.executable, "-m", "auv_sil", "experiment", "--quick", "--out", str(out),
                           "--progress-every", "2"], cwd=tmp_path, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "/24 episodes (" in done.stderr and "episodes/min, eta" in done.stderr  # 6 jobs x 4
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["jobs"] == 6
    training_steps = selection_steps = 0
    for task in ("line", "sinusoid"):
        for figure in ("trajectories", "tracking_error", "cumulative_reward"):
            png = out / f"{figure}_{task}.png"
            assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        for agent in ("dqne", "dqnh", "dqnhe"):
            run = out / "runs" / f"{task}__{agent}__seed0"
            assert (run / "done.json").exists()
            with open(run / "metrics.csv") as f:
                episodes = list(csv.DictReader(f))
            assert len(episodes) == 4
            training_steps += sum(int(r["steps"]) for r in episodes)
            with open(run / "eval.csv") as f:
                evals = list(csv.DictReader(f))
            assert [r["episode"] for r in evals] == ["2", "4"]
            assert all(int(r["eval_steps"]) >= len(r["eval_terminations"].split()) for r in evals)
            # how much the greedy policy moved since the previous evaluation: none at the first
            assert evals[0]["policy_change"] == "" and 0 <= float(evals[1]["policy_change"]) <= 1
            selection_steps += sum(int(r["selection_steps"]) for r in evals)
            assert (run / "trajectories" / "episode_0001.csv").exists()
    # the sweep's cost: every step of every run, and the CPU of the runs' processes
    assert summary["steps"]["training"] == training_steps and summary["steps"]["evaluation"] > 0
    assert summary["steps"]["selection"] == selection_steps > 0  # the improved preset selects its policy
    assert summary["cpu_s"] > 0
    rows = json.loads((out / "summary.json").read_text())
    assert {r["agent"] for r in rows} == {"dqne", "dqnh", "dqnhe", "los-pid (baseline)", "los-pid (evaluation starts)"}
    assert "| line | los-pid (baseline) |" in (out / "summary.md").read_text()
    # the final greedy RMS is compared with LOS+PID flown from the evaluation's own starts
    for r in rows:
        if r["agent"] in ("dqne", "dqnh", "dqnhe"):
            assert r["rms_vs_los_pid"] > 0 and 0 <= r["seeds_lost_start_last3"] <= 1
    assert len(RrdReader(out / "experiment.rrd").blueprints()) == 1  # it opens in its layout
    entities = {chunk.entity_path: chunk.num_rows for chunk in RrdReader(out / "experiment.rrd").stream()}
    for task in ("line", "sinusoid"):
        for agent in ("dqne", "dqnh", "dqnhe"):
            assert entities.get(f"/{task}/tracking_error/{agent}/mean") == 4  # one row per episode
            assert f"/{task}/trajectories/{agent}/episode_1" in entities
        assert f"/{task}/cumulative_reward/dqnhe/ci95_high" in entities
        assert f"/{task}/trajectories/path" in entities
    # what a run's kept policy picks, read from its checkpoint (docs/policy_actions.py)
    tool = Path(__file__).resolve().parents[1] / "docs" / "policy_actions.py"
    shown = subprocess.run([sys.executable, str(tool), str(out / "runs" / "sinusoid__dqnh__seed0")],
                           capture_output=True, text=True, timeout=120)
    assert shown.returncode == 0, shown.stderr[-3000:]
    assert shown.stdout.startswith("sinusoid__dqnh__seed0 full (+-20 deg) 0.") and "runner-up turns the same way" in shown.stdout
    missing = subprocess.run([sys.executable, str(tool), str(out / "runs" / "no_such_run")],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2 and missing.stderr.count("\n") == 1 and "no_such_run" in missing.stderr
    # a second run finds every job done and redoes nothing
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/metrics.csv")}
    again = subprocess.run([sys.executable, "-m", "auv_sil", "experiment", "--quick", "--out", str(out)],
                           cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert json.loads(again.stdout.strip().splitlines()[-1])["steps"] == summary["steps"]
    assert {p: p.stat().st_mtime_ns for p in out.glob("runs/*/metrics.csv")} == stamps


def test_episodes_to_converge_is_the_first_evaluation_that_stays_near_the_final_level():
    assert episodes_to_converge([(5, 9.0), (10, 2.0), (15, 4.0), (20, 1.6), (25, 1.5), (30, 1.7)]) == 20
    assert episodes_to_converge([(5, 1.0), (10, 1.1), (15, 1.2)]) == 5
    assert episodes_to_converge([(5, 12.0), (10, 11.0), (15, 10.0)]) is None  # never good enough
    assert episodes_to_converge([(5, 1.0)]) is None


def test_a_run_with_policy_selection_also_gives_its_figures_without_it():
    def row(episode, d, terminations, newest_d="", newest_terminations=""):
        return {"episode": str(episode), "eval_mean_abs_d_m": str(d), "eval_rms_cross_track_m": str(d + 1),
                "eval_terminations": terminations, "newest_mean_abs_d_m": str(newest_d),
                "newest_rms_cross_track_m": str(newest_d + 1) if newest_d != "" else "",
                "newest_terminations": newest_terminations}
    # episode 30's newest network lost a start; selection kept episode 25's, which the evaluation flew
    rows = [row(20, 1.5, "path_end path_end"), row(25, 1.4, "path_end path_end"),
            row(30, 1.4, "path_end path_end", 11.0, "corridor path_end")]
    selected, newest = run_figures(rows), run_figures(without_selection(rows))
    assert selected["lost_last3"] is False and selected["converged"] == 20
    assert newest["lost_last3"] is True and newest["converged"] is None  # final level (1.4 + 11) / 2 > 5 m
    assert without_selection(rows)[:2] == rows[:2]


def test_a_run_keeping_one_rule_gives_its_evaluations_under_the_other():
    def row(episode, policy_episode, d, selection_d, selection_terminations="path_end path_end", newest_d=""):
        return {"episode": str(episode), "policy_episode": str(policy_episode), "eval_mean_abs_d_m": str(d),
                "eval_rms_cross_track_m": str(d + 1), "eval_terminations": "path_end path_end",
                "selection_mean_abs_d_m": str(selection_d), "selection_terminations": selection_terminations,
                "newest_mean_abs_d_m": str(newest_d), "newest_rms_cross_track_m": str(newest_d + 1) if newest_d != "" else "",
                "newest_terminations": "path_end path_end" if newest_d != "" else ""}
    # kept by newest: episode 10 passes with a worse selection |d| than 5's and becomes the policy;
    # 15 loses a selection start (the policy stays 10's)
    newest = [row(5, 5, 2.0, 1.5), row(10, 10, 3.0, 2.5), row(15, 10, 3.0, 9.0, "corridor path_end", 4.0)]
    best = kept_by(newest, "best")
    assert [(r["policy_episode"], r["eval_mean_abs_d_m"]) for r in best] == [("5", "2.0"), ("5", "2.0"), ("5", "2.0")]
    assert best[1]["newest_mean_abs_d_m"] == "3.0"  # the newest network's evaluation, as the run would record it
    assert [r["eval_mean_abs_d_m"] for r in kept_by(best, "newest")] == ["2.0", "3.0", "3.0"]
    assert kept_by(newest, "newest")[2]["eval_mean_abs_d_m"] == "3.0"


def test_a_greedy_rule_chosen_after_the_last_episode_keeps_its_recorded_evaluation_when_rejudged():
    def row(episode, policy_episode, d, rule, newest_d="", selection_d=1.5):
        return {"episode": str(episode), "policy_episode": str(policy_episode), "eval_mean_abs_d_m": str(d),
                "eval_rms_cross_track_m": str(d + 1), "eval_terminations": "path_end path_end",
                "selection_mean_abs_d_m": str(selection_d), "selection_terminations": "path_end path_end",
                "newest_mean_abs_d_m": str(newest_d), "newest_rms_cross_track_m": str(newest_d + 1) if newest_d != "" else "",
                "newest_terminations": "path_end path_end" if newest_d != "" else "", "eval_greedy_rule": rule}
    # episode 10's network kept from then on; after episode 15 its rule was chosen: blend, 1.8 m
    rows = [row(5, 5, 2.0, "hysteresis=0.15"), row(10, 10, 1.6, "hysteresis=0.15"),
            row(15, 10, 1.8, "blend=0.2", newest_d=1.9, selection_d=2.5)]
    assert kept_by(rows, "best")[2]["eval_mean_abs_d_m"] == "1.8"  # its own flights, not episode 10's 1.6
    assert [r["eval_mean_abs_d_m"] for r in kept_by(rows, "newest")] == ["2.0", "1.6", "1.9"]  # another network


def test_quick_ablation_gives_a_table_row_and_a_dot_per_level_with_the_sweeps_overrides(tmp_path):
    out = tmp_path / "ablation"
    done = subprocess.run([sys.executable, "-m", "auv_sil", "experiment", "--quick", "--ablation", "current",
                           "--set", "agent.human_credit=window", "--out", str(out)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    rows = json.loads((out / "summary.json").read_text())
    assert [(r["agent"], r["variant"]) for r in rows] == [("dqnhe", f"current={v}") for v in ABLATIONS["current"][1]]
    for level in ABLATIONS["current"][1]:  # the level and --set reached the run: its config has them
        config = (out / "runs" / f"line__dqnhe__seed0__current={level}" / "config.yaml").read_text()
        assert f"speed: {level}" in config and "human_credit: window" in config
    assert (out / "ablation_current.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(done.stdout.strip().splitlines()[-1])["overrides"] == ["agent.human_credit=window"]


def test_a_killed_sweep_leaves_no_process_of_its_runs_or_its_baseline_behind(tmp_path):
    # the LOS+PID baselines (a sim and `follow` each) first, then the run (up, its sim and
    # learner), in one pool: SIGKILL the sweep once the run has started after a baseline, and
    # nothing it started may be left
    sweep = subprocess.Popen([sys.executable, "-m", "auv_sil", "experiment", "--tasks", "line", "--agents", "dqne",
                              "--seeds", "1", "--episodes-line", "1", "--out", str(tmp_path / "sweep")],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        seen: dict[int, str] = {}
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and sweep.poll() is None and not all(
                f" {command} " in " ".join(seen.values()) for command in ("up", "follow", "learn")):
            seen.update({p: command_of(p) for p in descendants(sweep.pid) if p not in seen})
            time.sleep(0.1)
        started = " ".join(seen.values())
        assert " up " in started and " follow " in started and sweep.poll() is None, started
        sweep.kill()  # SIGKILL: the sweep cannot stop anything itself
        sweep.wait(10)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and any(os.path.exists(f"/proc/{p}") for p in seen):
            time.sleep(0.2)
        assert [command_of(p) for p in seen if os.path.exists(f"/proc/{p}")] == []
    finally:
        if sweep.poll() is None:
            sweep.kill()


def test_experiment_refuses_a_wrong_override_before_any_run_starts(tmp_path):
    done = subprocess.run([sys.executable, "-m", "auv_sil", "experiment", "--quick", "--set", "agent.human_credit=windo",
                           "--out", str(tmp_path / "x")], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "agent.human_credit: must be one of 'step', 'window', got 'windo'" in done.stderr
    assert not (tmp_path / "x").exists()


def test_ablation_all_runs_every_level_of_every_ablation_in_one_plan(tmp_path):
    plan = ablation_plan(tmp_path, "all", seeds=2, episodes=30, eval_every=5)
    expected = {(f"{name}={v}", f"{key}={v}") for name, (key, values) in ABLATIONS.items() for v in values}
    assert {(j.label, j.overrides[0]) for j in plan.jobs} == expected
    assert len(plan.jobs) == 2 * len(expected) and len({j.name for j in plan.jobs}) == len(plan.jobs)
    assert ablation_names(plan) == sorted(ABLATIONS)


@pytest.mark.parametrize("name", sorted(ABLATIONS))
def test_every_ablation_level_is_a_valid_config_that_changes_its_key(name):
    key, values = ABLATIONS[name]
    section, field = key.split(".")
    loaded = [getattr(getattr(load_config(config_file("line"), [f"{key}={v}"]), section), field) for v in values]
    assert loaded == values


@pytest.mark.slow  # a Ray cluster's start and stop: ~50 s quiet, 100 s on shared cores (CI's budget)
def test_the_sweep_runs_on_a_ray_cluster(tmp_path):
    """`--backend ray`: each job (its own three-process stack) runs on a worker of a local Ray
    instance that this test starts (in its own process group) and stops by that group."""
    # Ray >= 2.61 turns token authentication on by default; this throwaway cluster on 127.0.0.1
    # (and the client that joins it) runs without, rather than writing a token to ~/.ray
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled"}
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # AF_UNIX paths must stay under 108 bytes
    head, port = start_ray_head(temp, env)
    try:
        out = tmp_path / "exp"
        done = subprocess.run([sys.executable, "-m", "auv_sil", "experiment", "--quick", "--tasks", "line",
                               "--agents", "dqne", "dqnhe", "--backend", "ray", "--address", f"127.0.0.1:{port}",
                               "--out", str(out)], cwd=tmp_path, capture_output=True, text=True,
                              timeout=900, env=env)
        assert done.returncode == 0, done.stderr[-3000:]
        summary = json.loads(done.stdout.strip().splitlines()[-1])
        assert summary["backend"] == "ray" and summary["jobs"] == 2
        for agent in ("dqne", "dqnhe"):
            assert (out / "runs" / f"line__{agent}__seed0" / "done.json").exists()
    finally:
        stop_process_group(head)
        shutil.rmtree(temp, ignore_errors=True)


def start_ray_head(temp: str, env: dict) -> tuple[subprocess.Popen, int]:
    """A local Ray head in its own process group, and its GCS port. Tried twice: on a loaded
    2-core machine `ray start` can give up on its own start-up timeouts."""
    log = Path(temp) / "ray-start.log"
    for attempt in range(2):
        port = free_tcp_port()
        with open(log, "w") as out:
            head = subprocess.Popen(
                [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", f"--port={port}",
                 "--num-cpus=2", "--include-dashboard=false", f"--temp-dir={temp}"],
                stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        deadline = time.monotonic() + 120
        while head.poll() is None and not port_open(port) and time.monotonic() < deadline:
            time.sleep(0.5)
        if head.poll() is None and port_open(port):
            return head, port
        stop_process_group(head)
    raise AssertionError(f"ray head did not start twice; its output:\n{log.read_text()[-3000:]}")


def stop_process_group(proc: subprocess.Popen) -> None:
    """SIGTERM the process group `proc` leads (the head and the raylets it started, nothing else)."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:  # the group is gone already
        return
    try:
        proc.wait(60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def port_open(port: int) -> bool:
    import socket

    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
