"""`auv-sil experiment --evaluate SWEEP --firmware ARDUROVER`: a sweep's kept policies judged
through the firmware. The table from known flights, the command's refusals, and (where an
ArduPilot SITL build is named by AUV_SIL_ARDUPILOT) the whole path through the real firmware."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from auv_sil_cli.firmware_eval import firmware_table
from conftest import REPO
from test_firmware_in_the_loop import FIRMWARE, _skip_reason


def _cli(*args: str, cwd: Path = REPO, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "auv_sil", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def _flight(task, agent, seed, d, travel, sim_d=None, sim_travel=None, terminations="path_end path_end", takeovers=0):
    return {"task": task, "agent": agent, "seed": seed, "mean_abs_d_m": d, "rudder_travel_deg_s": travel,
            "terminations": terminations, "takeovers": takeovers, "sim_mean_abs_d_m": sim_d,
            "sim_rudder_travel_deg_s": sim_travel, "rms_cross_track_m": 2 * d, "sim_rms_cross_track_m": None}


def test_the_firmware_table_gives_each_agent_its_seed_means_as_ratios_to_los_pid_through_the_firmware():
    rows = [_flight("line", "los-pid", "", 2.0, 2.0, 1.5, 1.9),
            _flight("line", "dqne", 0, 1.8, 3.0, 1.4, 2.0),
            _flight("line", "dqne", 1, 2.6, 5.0, 1.6, 2.2, terminations="path_end corridor", takeovers=3)]
    lines = firmware_table(rows).splitlines()
    assert len(lines) == 4
    los, dqne = (line.split("|")[1:-1] for line in lines[2:])
    cells = [c.strip() for c in dqne]
    # task, agent, seeds, |d| firmware, |d| simulator, ratio, RMS firmware, RMS simulator, travel firmware,
    # travel simulator, ratio, ends, takeovers
    assert cells == ["line", "dqne", "2", "2.20", "1.50", "1.10", "4.40", "", "4.00", "2.10", "2.00", "3/4", "3"]
    assert [c.strip() for c in los][5] == "1.00" and [c.strip() for c in los][10] == "1.00"


@pytest.mark.parametrize("args, said", [
    (["--evaluate", "{sweep}"], "--evaluate SWEEP and --firmware ARDUROVER go together"),
    (["--evaluate", "{sweep}", "--firmware", "/bin/true", "--speed", "0"], "--speed must be in (0, 100]"),
    (["--evaluate", "{sweep}", "--firmware", "{sweep}/nothing"], "not an executable file"),
    (["--evaluate", "{sweep}", "--firmware", "/bin/true", "--firmware-rate-hz", "10"],
     "--firmware-rate-hz must be in [50, 2000]"),
    (["--evaluate", "{sweep}", "--firmware", "/bin/true", "--set", "agent.kind=dqne"], "drop --quick, --ablation and --set"),
])
def test_experiment_evaluate_refuses_what_it_cannot_fly_in_one_line_before_anything_starts(tmp_path, args, said):
    sweep = tmp_path / "sweep"
    (sweep / "runs").mkdir(parents=True)
    out = tmp_path / "out"
    result = _cli("experiment", *[a.format(sweep=sweep) for a in args], "--out", str(out))
    assert result.returncode == 2, result.stderr
    assert said in result.stderr and "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_experiment_evaluate_of_a_directory_without_finished_runs_says_so(tmp_path):
    (tmp_path / "sweep" / "runs" / "line__dqne__seed0").mkdir(parents=True)  # no checkpoint: not finished
    firmware = tmp_path / "ardurover"
    firmware.write_text("#!/bin/sh\n")
    firmware.chmod(0o755)
    (tmp_path / "Tools/autotest/default_params").mkdir(parents=True)
    params = ",".join(str(tmp_path / "Tools/autotest/default_params" / f) for f in ("a.parm",))
    (tmp_path / "Tools/autotest/default_params/a.parm").write_text("")
    result = _cli("experiment", "--evaluate", str(tmp_path / "sweep"), "--firmware", str(firmware),
                  "--firmware-defaults", params, "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and "no finished run of line/sinusoid x dqne/dqnh/dqnhe" in result.stderr, result.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
@pytest.mark.skipif(_skip_reason() is not None, reason=_skip_reason() or "")
def test_a_sweeps_kept_policy_and_los_pid_fly_through_real_ardurover_into_one_table(tmp_path):
    """A one-seed quick sweep on the line, then `experiment --evaluate` through ArduRover SITL on our
    REMUS physics: LOS+PID and the kept DQNE policy each fly the two evaluation starts as their own
    processes on the firmware; the CSV and the table hold both, with the simulator's figures beside."""
    sweep, out = tmp_path / "sweep", tmp_path / "judged"
    trained = _cli("experiment", "--quick", "--tasks", "line", "--agents", "dqne", "--workers", "1",
                   "--out", str(sweep), timeout=900)
    assert trained.returncode == 0, trained.stderr[-2000:]
    script = "ip link set lo up && exec timeout 1500 " + " ".join([
        sys.executable, "-m", "auv_sil", "experiment", "--evaluate", str(sweep), "--firmware", str(FIRMWARE),
        "--tasks", "line", "--agents", "dqne", "--seeds", "1", "--speed", "10", "--firmware-rate-hz", "400",
        "--out", str(out)])
    result = subprocess.run(["timeout", "1560", "unshare", "-n", "sh", "-c", script], cwd=tmp_path,
                            capture_output=True, text=True, timeout=1600)
    lines = [ln for ln in result.stdout.splitlines() if ln.startswith("{")]
    assert result.returncode == 0 and lines, result.stdout[-2000:] + result.stderr[-3000:]
    summary = json.loads(lines[-1])
    assert summary["flights"] == 2 and summary["firmware"] == str(FIRMWARE.resolve())
    with open(out / "firmware.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["agent"] for r in rows] == ["los-pid", "dqne"]
    for row in rows:
        assert len(row["terminations"].split()) == 2 and float(row["mean_abs_d_m"]) > 0
        assert float(row["rudder_travel_deg_s"]) > 0 and row["sim_mean_abs_d_m"]
    table = (out / "firmware.md").read_text()
    assert "| line | dqne | 1 |" in table and "| line | los-pid |" in table
    assert (out / "policies" / "line__dqne__seed0.npz").is_file()
    assert (out / "line" / "line__dqne__seed0" / "fly.tlog").stat().st_size > 0
    assert (out / "line" / "firmware" / "eeprom.bin").exists()  # the firmware ran in its own directory
    assert "SIM_RATE_HZ 400" in (out / "line" / "firmware" / "auv-sil-vehicle.parm").read_text()
    sim = json.loads((out / "line" / "logs" / "sim.log").read_text().splitlines()[-1])
    assert sim["frame_rate_hz"] == 400 and sim["gaps"] == 0 and sim["resets"] == 0


def test_sweeps_that_both_hold_a_run_are_refused_and_the_first_seeds_of_each_cell_are_chosen(tmp_path):
    from auv_sil_cli.firmware_eval import NothingToEvaluate, sweep_runs

    def finished(sweep: str, name: str) -> None:
        run = tmp_path / sweep / "runs" / name
        run.mkdir(parents=True)
        (run / "checkpoint.pt").write_bytes(b"")
        (run / "done.json").write_text("{}")

    for seed in (3, 0, 11, 1):
        finished("a", f"line__dqne__seed{seed}")
    finished("b", "sinusoid__dqnhe__seed0")
    finished("b", "line__dqnh__seed7")
    runs = sweep_runs([tmp_path / "a", tmp_path / "b"], 2, ["line", "sinusoid"], ["dqne", "dqnhe"])
    assert [(r.task, r.agent, r.seed) for r in runs] == [("line", "dqne", 0), ("line", "dqne", 1),
                                                         ("sinusoid", "dqnhe", 0)]
    finished("b", "line__dqne__seed1")
    with pytest.raises(NothingToEvaluate, match="line__dqne__seed1 is in .* and in"):
        sweep_runs([tmp_path / "a", tmp_path / "b"], 2, ["line"], ["dqne"])


def test_the_firmware_is_told_its_vehicle_parameters_by_an_absolute_path_and_its_physics_rate(tmp_path, monkeypatch):
    """The firmware runs in its own working directory: a relative run directory (`up`'s default
    runs/...) once gave it `--defaults ...,runs/x/firmware/auv-sil-vehicle.parm`, and it PANICked."""
    from auv_sil_cli.launcher import Firmware

    monkeypatch.chdir(tmp_path)
    workdir = Path("runs/x/firmware")
    workdir.mkdir(parents=True)
    command = Firmware(Path("/ap/ardurover"), "/ap/rover.parm", 60.0, cruise=(1.5, 75.0),
                       physics_rate_hz=400).command(10.0, workdir)
    defaults = command[command.index("--defaults") + 1].split(",")
    assert defaults[0] == "/ap/rover.parm" and Path(defaults[-1]).is_absolute()
    assert Path(defaults[-1]).read_text().splitlines() == ["CRUISE_SPEED 1.5", "CRUISE_THROTTLE 75", "SIM_RATE_HZ 400"]
    assert command[command.index("--speedup") + 1] == "10"
    plain = Firmware(Path("/ap/ardurover"), "/ap/rover.parm", 60.0).command(1.0, workdir)
    assert plain[plain.index("--defaults") + 1] == "/ap/rover.parm"  # nothing of ours to add


def test_a_firmware_that_dies_while_starting_is_named_with_its_last_words_and_no_traceback(tmp_path):
    """`up --firmware` with a binary that exits at once: exit 1, which child failed and its log's
    tail, no traceback (the simulator it started first is stopped)."""
    broken = tmp_path / "ardurover"
    broken.write_text("#!/bin/sh\necho 'PANIC: no such board' >&2\nexit 3\n")
    broken.chmod(0o755)
    (tmp_path / "a.parm").write_text("")
    up = [sys.executable, "-m", "auv_sil", "up", "--firmware", str(broken), "--firmware-defaults",
          str(tmp_path / "a.parm"), "--speed", "3", "--run-dir", str(tmp_path / "run"), "--trainer", "none",
          "--agent", "dqne", "--episodes", "1"]
    private = subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode == 0
    command = ["unshare", "-n", "sh", "-c", "ip link set lo up && exec " + " ".join(up)] if private else up
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode == 1, result.stderr[-2000:]
    assert "auv-sil up: firmware: exited with code 3 while starting" in result.stderr
    assert "PANIC: no such board" in result.stderr and "Traceback" not in result.stderr
