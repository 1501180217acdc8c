"""The learner against real ArduPilot firmware (SITL builds of ArduRover as a motorboat, and
ArduSub), driven exactly as a user would: `auv-sil follow` / `auv-sil learn` with nothing added
but `--master tcp:127.0.0.1:5760` and the profile name.

Needs an ArduPilot tree with SITL binaries, built by the user outside this repository
(`./waf configure --board sitl && ./waf rover sub`): AUV_SIL_ARDUPILOT=<tree> with
build/sitl/bin/ardurover and build/sitl/bin/ardusub. Without it these tests skip and say so.

SITL serves MAVLink on every interface, so each test runs the firmware and auv-sil together inside
a private network namespace (`unshare -n`, loopback only), bounded by timeouts; the firmware's
files go to the test's own directory.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

TREE = os.environ.get("AUV_SIL_ARDUPILOT", "")
SPEEDUP = int(os.environ.get("AUV_SIL_ARDUPILOT_SPEEDUP", "5"))  # firmware --speedup in these tests

FIRMWARE = {  # profile -> (binary, SITL model, default parameter files under Tools/autotest/default_params)
    "ardupilot-rover": ("ardurover", "motorboat", ("rover.parm", "motorboat.parm")),
    "ardusub": ("ardusub", "vectored", ("sub.parm",)),
}


def _binary(profile: str) -> Path:
    if not TREE:
        pytest.skip("AUV_SIL_ARDUPILOT is not set: no ArduPilot SITL firmware to test against "
                    "(build it outside the repository; see this module's docstring)")
    binary = Path(TREE) / "build" / "sitl" / "bin" / FIRMWARE[profile][0]
    if not binary.is_file():
        pytest.skip(f"no {binary} (AUV_SIL_ARDUPILOT={TREE}): build it with ./waf {FIRMWARE[profile][0][4:]}")
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.skip("needs unshare and ip (util-linux, iproute2) for a private network namespace")
    probe = subprocess.run(["unshare", "-n", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot make a network namespace here: {probe.stderr.decode().strip()}")
    return binary


def run_with_firmware(profile: str, auv_sil_args: list[str], workdir: Path, timeout_s: float,
                      extra_params: dict[str, float] | None = None) -> subprocess.CompletedProcess:
    """Boot the firmware and run one auv-sil command against it, both in one namespace."""
    binary = _binary(profile)
    _, model, parm_files = FIRMWARE[profile]
    defaults = [str(Path(TREE) / "Tools" / "autotest" / "default_params" / f) for f in parm_files]
    if extra_params:
        extra = workdir / "extra.parm"
        extra.write_text("".join(f"{k} {v}\n" for k, v in extra_params.items()))
        defaults.append(str(extra))
    sitl = [str(binary), "--model", model, "--speedup", str(SPEEDUP), "--defaults", ",".join(defaults), "-I0"]
    command = [sys.executable, "-m", "auv_sil", *auv_sil_args, "--master", "tcp:127.0.0.1:5760",
               "--set", f"profile.name={profile}"]
    script = (f"ip link set lo up && cd {shlex.quote(str(workdir))} && "
              f"({shlex.join(sitl)} > sitl.log 2>&1 & echo $! > sitl.pid) && sleep 1 && "
              f"timeout {int(timeout_s)} {shlex.join(command)}; rc=$?; "
              f"kill $(cat sitl.pid) 2>/dev/null; wait; exit $rc")
    return subprocess.run(["unshare", "-n", "bash", "-c", script], capture_output=True, text=True,
                          timeout=timeout_s + 30, cwd=workdir)


def summary_of(result: subprocess.CompletedProcess) -> dict:
    lines = [line for line in result.stdout.splitlines() if line.startswith("{")]
    assert lines, f"no JSON summary; stderr:\n{result.stderr[-3000:]}"
    return json.loads(lines[-1])


def one_line_error(result: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    errors = [line for line in result.stderr.splitlines() if line.startswith("auv-sil ")]
    assert len(errors) == 1, result.stderr[-3000:]
    return errors[0]


@pytest.mark.parametrize("profile", ["ardupilot-rover", "ardusub"])
def test_follow_takes_control_and_follows_the_line_on_real_firmware(profile, tmp_path):
    """The issue's command as shipped: waits until the vehicle is ready, sets its mode, arms,
    thrusts and steers; mean |d| < 2.5 m; its navigation data are not gated away; ArduPilot's
    own messages are parsed (unknown ones counted apart, none counted as bad)."""
    result = run_with_firmware(profile, ["follow", "--controller", "los-pid"], tmp_path, timeout_s=400)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = summary_of(result)
    assert summary["real_vehicle"] and not summary["lockstep"]
    assert summary["episodes"] == 1
    # the sub's ~1 m/s may reach the 1500-step cap a few metres before the end of the 150 m line
    assert summary["per_episode"][0]["termination"] in ("path_end", "step_limit"), summary["per_episode"]
    assert summary["mean_abs_d_m"] < 2.5, summary
    estimator = summary["estimator"]
    assert estimator.get("heading_gated_pct", 0) < 5 and estimator.get("position_gated_pct", 0) < 5, estimator
    assert summary["link"]["bad_data"] == 0, summary["link"]
    assert summary["vehicle"]["if_learner_dies"], summary["vehicle"]


def test_learn_dqne_three_episodes_on_ardurover_resets_by_driving_back(tmp_path):
    """`learn --agent dqne --episodes 3` on the boat: every episode starts by driving back to the
    start (no SIM_RESET on firmware), and checkpoints are written."""
    run_dir = tmp_path / "run"
    result = run_with_firmware("ardupilot-rover", ["learn", "--agent", "dqne", "--episodes", "3",
                                                   "--run-dir", str(run_dir)], tmp_path, timeout_s=900)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = summary_of(result)
    assert summary["episodes_done"] == 3 and summary["real_vehicle"], summary
    assert (run_dir / "checkpoint.pt").is_file()
    assert len((run_dir / "metrics.csv").read_text().splitlines()) == 4


def test_a_vehicle_that_ignores_our_system_id_is_refused_naming_the_parameter(tmp_path):
    result = run_with_firmware("ardupilot-rover", ["follow", "--set", "link.system_id=254"], tmp_path,
                               timeout_s=120)
    assert result.returncode == 1
    line = one_line_error(result)
    assert "MAV_GCS_SYSID=255" in line and "link.system_id=255" in line, line
    assert summary_of(result)["episodes"] == 0


def test_a_rover_that_would_keep_going_without_the_learner_is_refused(tmp_path):
    """RC_OVERRIDE_TIME=-1 (overrides never lapse) and no GCS failsafe: losing the learner would
    leave the boat running on its last throttle."""
    result = run_with_firmware("ardupilot-rover", ["follow"], tmp_path, timeout_s=120,
                               extra_params={"RC_OVERRIDE_TIME": -1, "FS_GCS_ENABLE": 0})
    assert result.returncode == 1
    line = one_line_error(result)
    assert "RC_OVERRIDE_TIME=-1" in line and "allow_unsafe_failsafe" in line, line


def test_a_vehicle_that_never_gets_ready_is_reported_with_its_reason(tmp_path):
    """No GPS: no EKF origin, arming never possible; the wait is bounded and the one line says why."""
    result = run_with_firmware("ardupilot-rover", ["follow", "--set", "link.ready_timeout_s=25"], tmp_path,
                               timeout_s=120, extra_params={"SIM_GPS1_TYPE": 0})
    assert result.returncode == 1
    line = one_line_error(result)
    assert "not ready to arm" in line, line
    assert "waiting for ArduRover to be ready to arm" in result.stderr  # progress on the way
