"""`auv-sil netem`, and lockstep through it: loss, duplication, reordering and corruption between
the simulator and the learner must not change a single number of a run.

The pipeline is the one a user builds: `auv-sil sim --lockstep --out udpout:127.0.0.1:A`, then
`auv-sil netem --listen 127.0.0.1:A --forward 127.0.0.1:B ...`, then `auv-sil follow|learn
--master udpin:127.0.0.1:B`; the clean run is the same without netem (the sim sends to B).

The link can only check that a step's telemetry arrived complete because the simulator numbers
its frames (MAVLink sequence numbers; `test_the_simulator_numbers_its_frames`) and re-sends a
step's frames byte for byte when the step is asked for again (autopilot_bridge/link.py); with
signing on, re-signed (same frames and sequence numbers, fresh signature timestamps).

The lockstep failsafe watches the controller's heartbeats on the wall clock (3 s): two heartbeats
lost in a row at 20 % loss can trip it inside a step, which then runs with the rudder inactive
(reported as a simulator issue). The runs here set `sim.failsafe_timeout_s=60` (both of them).
"""

from __future__ import annotations

import csv
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from auv_sil.mav import MAV_CMD_SIM_STEP
from conftest import CONFIGS, Proc, client, free_udp_port, wait_for

FAULTS = ["--loss", "0.2", "--duplicate", "0.1", "--reorder", "0.1", "--corrupt", "0.01"]
SIM_SETTINGS = ["--set", "sim.failsafe_timeout_s=60"]


# --------------------------------------------------------------------------- netem on its own
class Netem(Proc):
    def __init__(self, listen: int, forward: int, *faults: str, cwd: Path):
        super().__init__(["netem", "--listen", f"127.0.0.1:{listen}", "--forward",
                          f"127.0.0.1:{forward}", *faults], cwd=cwd)


def udp(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.2)
    return s


def receive_all(sock: socket.socket, quiet_s: float = 0.5, limit_s: float = 10.0) -> list[bytes]:
    got, deadline, last = [], time.monotonic() + limit_s, time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - last < quiet_s:
        try:
            got.append(sock.recvfrom(65535)[0])
            last = time.monotonic()
        except socket.timeout:
            pass
    return got


def send_and_collect(sender: socket.socket, to: tuple, tag: bytes, count: int,
                     receiver: socket.socket) -> list[bytes]:
    """Send `count` numbered datagrams while reading what arrives (no receive buffer overflows)."""
    got = []
    receiver.setblocking(False)
    for i in range(count):
        sender.sendto(tag + b"%05d" % i + bytes(40), to)
        time.sleep(0.0003)
        while True:
            try:
                got.append(receiver.recvfrom(65535)[0])
            except BlockingIOError:
                break
    receiver.settimeout(0.2)
    return got + receive_all(receiver)


def relay_pair(tmp_path: Path, *faults: str, count: int = 300) -> tuple[list[bytes], list[bytes], dict]:
    """`count` datagrams A -> B, then `count` B -> A through netem: (arrived at B, at A, summary)."""
    listen, peer_b = free_udp_port(), udp()
    proc = Netem(listen, peer_b.getsockname()[1], *faults, cwd=tmp_path)
    peer_a = udp()
    try:
        deadline = time.monotonic() + 20
        while True:  # netem is up once a probe comes through (probes are not counted below)
            peer_a.sendto(b"probe", ("127.0.0.1", listen))
            try:
                data, netem_side = peer_b.recvfrom(65535)
                if data == b"probe":
                    break
            except socket.timeout:
                assert time.monotonic() < deadline, "netem did not come up"
        receive_all(peer_b, quiet_s=0.2)  # probes that were held or duplicated
        at_b = send_and_collect(peer_a, ("127.0.0.1", listen), b"a", count, peer_b)
        at_a = send_and_collect(peer_b, netem_side, b"b", count, peer_a)
    finally:
        code = proc.stop()
        peer_a.close()
        peer_b.close()
    assert code == 0, proc.stderr
    return [d for d in at_b if d != b"probe"], at_a, proc.summary()


def test_netem_without_faults_relays_both_ways_in_order(tmp_path):
    at_b, at_a, summary = relay_pair(tmp_path)
    assert at_b == [b"a%05d" % i + bytes(40) for i in range(300)]
    assert at_a == [b"b%05d" % i + bytes(40) for i in range(300)]
    c = summary["counters"]
    assert c["to_listen"]["received"] == c["to_listen"]["sent"] == 300
    assert c["to_forward"]["sent"] == c["to_forward"]["received"] >= 301
    assert summary["command"] == "netem" and summary["peer"] is not None


def test_netem_faults_happen_at_their_rates_and_are_counted(tmp_path):
    n = 2000
    at_b, at_a, summary = relay_pair(tmp_path, "--loss", "0.2", "--duplicate", "0.1", "--reorder", "0.1",
                                     "--corrupt", "0.05", "--seed", "3", count=n)
    c = summary["counters"]["to_listen"]  # exactly n datagrams went this way (no probes)
    assert c["received"] == n
    assert c["dropped"] + c["sent"] - c["duplicated"] == n
    # counters are binomial: 6 sigma bounds around the configured rates
    for key, p, base in (("dropped", 0.2, n), ("corrupted", 0.05, n - c["dropped"]),
                         ("duplicated", 0.1, n - c["dropped"])):
        sigma = (base * p * (1 - p)) ** 0.5
        assert abs(c[key] - base * p) < 6 * sigma, (key, c)
    assert c["reordered"] > 0
    assert len(at_a) == c["sent"]
    intact = [d for d in at_a if d[:1] == b"b" and d[6:] == bytes(40)]
    assert len(at_a) - len(intact) <= c["corrupted"] * 2  # a corrupted datagram may also be duplicated
    order = [int(d[1:6]) for d in intact if d[1:6].isdigit()]
    assert order != sorted(order)  # reordered
    assert len(set(order)) < len(order)  # duplicated


def test_netem_fault_pattern_depends_only_on_the_seed(tmp_path):
    runs = [relay_pair(tmp_path, "--loss", "0.3", "--seed", seed, count=400)[1] for seed in ("5", "5", "6")]
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


@pytest.mark.parametrize("args, message", [
    (["--loss", "1.5"], "--loss"),
    (["--duplicate", "-0.1"], "--duplicate"),
    (["--delay-ms", "-1"], "--delay-ms"),
    (["--forward", "127.0.0.1"], "HOST:PORT"),
])
def test_netem_bad_arguments_exit_2(tmp_path, args, message):
    base = {"--listen": f"127.0.0.1:{free_udp_port()}", "--forward": f"127.0.0.1:{free_udp_port()}"}
    for key, value in zip(args[::2], args[1::2]):
        base[key] = value
    argv = [a for kv in base.items() for a in kv]
    done = subprocess.run([sys.executable, "-m", "auv_sil", "netem", *argv], capture_output=True,
                          text=True, timeout=30)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and "Traceback" not in done.stderr


# --------------------------------------------------------------------------- lockstep through netem
def sim_numbers_its_frames(tmp_path: Path) -> bool:
    port = free_udp_port()
    conn = client(port)
    sim = Proc(["sim", "--config", str(CONFIGS / "line.yaml"), "--lockstep", "--out",
                f"udpout:127.0.0.1:{port}", "--tlog", ""], cwd=tmp_path)
    try:
        wait_for(conn, "HEARTBEAT", 20.0)
        seqs = []
        for _ in range(3):
            conn.mav.command_long_send(1, 1, MAV_CMD_SIM_STEP, 0, -1, float("nan"), 0, 0, 0, 0, 0)
            seqs.append(wait_for(conn, "COMMAND_ACK", 5.0).get_seq())
        return len(set(seqs)) > 1
    finally:
        sim.stop()
        conn.close()


def test_the_simulator_numbers_its_frames(tmp_path):
    assert sim_numbers_its_frames(tmp_path)


def run_pipeline(tmp_path: Path, faults: list[str] | None, client_args: list[str],
                 timeout: float = 300) -> tuple[dict, dict | None, dict]:
    """sim (-> netem) -> client command; returns (client summary, netem summary, sim summary)."""
    return run_pipeline_logged(tmp_path, faults, client_args, timeout)[:3]


def run_pipeline_logged(tmp_path: Path, faults: list[str] | None, client_args: list[str],
                        timeout: float = 300, sim_args: tuple[str, ...] = ()) -> tuple[dict, dict | None, dict, str]:
    """run_pipeline, with extra simulator arguments, also returning the client's stderr."""
    master = free_udp_port()
    netem = None
    out = master
    if faults is not None:
        out = free_udp_port()
        netem = Netem(out, master, *faults, cwd=tmp_path)
    sim = Proc(["sim", "--config", str(CONFIGS / "line.yaml"), "--lockstep", "--out",
                f"udpout:127.0.0.1:{out}", "--tlog", "", *SIM_SETTINGS, *sim_args], cwd=tmp_path)
    try:
        done = subprocess.run([sys.executable, "-m", "auv_sil", *client_args, "--config",
                               str(CONFIGS / "line.yaml"), "--master", f"udpin:127.0.0.1:{master}"],
                              cwd=tmp_path, capture_output=True, text=True, timeout=timeout)
    finally:
        sim.stop()
        if netem is not None:
            netem.stop()
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    return summary, netem.summary() if netem else None, sim.summary(), done.stderr


def assert_faults_happened(netem: dict) -> None:
    for direction in ("to_forward", "to_listen"):
        c = netem["counters"][direction]
        assert c["dropped"] > 0 and c["duplicated"] > 0 and c["reordered"] > 0, c
    assert netem["counters"]["to_forward"]["corrupted"] > 0


FOLLOW = ["follow", "--controller", "los-pid", "--episodes", "2", "--set", "path.length_m=40"]


def test_follow_through_loss_duplication_reordering_and_corruption_is_bit_identical(tmp_path):
    clean, _, clean_sim = run_pipeline(tmp_path, None, FOLLOW)
    faulty, netem, faulty_sim = run_pipeline(tmp_path, FAULTS + ["--seed", "1"], FOLLOW)
    assert_faults_happened(netem)
    assert faulty["per_episode"] == clean["per_episode"]
    for key in ("episodes", "mean_abs_d_m", "rms_cross_track_m", "lockstep"):
        assert faulty[key] == clean[key], key
    assert faulty_sim["steps"] == clean_sim["steps"] == sum(e["steps"] for e in clean["per_episode"])
    assert faulty_sim["counters"]["step_resent"] > 0  # the link did ask for steps again
    assert faulty_sim["counters"].get("bad_datagram", 0) > 0  # corrupted frames were seen and counted


def link_summary(stderr: str) -> dict:
    """The counters the learner's vehicle link logs when it closes (autopilot_bridge/link.py)."""
    lines = [ln for ln in stderr.splitlines() if "link summary: " in ln]
    assert lines, stderr[-3000:]
    return json.loads(lines[-1].split("link summary: ", 1)[1])


def test_signed_follow_through_loss_duplication_and_reordering_is_bit_identical(tmp_path):
    """Signing on both ends of a lossy lockstep link: every resend is signed afresh (the
    learner's SIM_STEP and the simulator's repeat of a step's frames), so nothing genuine is
    refused as a replay; netem's duplicates are true replays, refused and counted on both sides."""
    from auv_sil.signing import create_key

    key = create_key(tmp_path / "vehicle.key")
    signed = ["follow", "--controller", "los-pid", "--episodes", "2", "--set", "path.length_m=30",
              "--set", f"link.signing_key_file={key}"]
    sim_args = ("--set", f"sim.signing_key_file={key}")
    clean, _, clean_sim, clean_log = run_pipeline_logged(tmp_path, None, signed, sim_args=sim_args)
    faulty, netem, faulty_sim, faulty_log = run_pipeline_logged(
        tmp_path, FAULTS + ["--seed", "1"], signed, sim_args=sim_args)
    assert_faults_happened(netem)
    assert faulty["per_episode"] == clean["per_episode"]
    for name in ("episodes", "mean_abs_d_m", "rms_cross_track_m", "lockstep"):
        assert faulty[name] == clean[name], name
    assert faulty_sim["steps"] == clean_sim["steps"] == sum(e["steps"] for e in clean["per_episode"])
    assert faulty_sim["counters"]["step_resent"] > 0  # steps were asked for again (and re-signed)
    clean_link, faulty_link = link_summary(clean_log), link_summary(faulty_log)
    # a clean link has nothing to refuse: every resend, either way, carries a fresh signature
    assert clean_sim["counters"]["signing_refused"] == 0, clean_sim["counters"]
    assert clean_link["replayed"] == clean_link["signing_refused"] == 0, clean_link
    # through netem: each duplicated datagram (and each one overtaken by a newer one) is refused
    # as a replay, both ways; only a corrupted copy fails its CRC before the signature is checked
    # (the simulator reports replays with the bad signatures: a replay's timestamp is stale)
    for direction, replays in (("to_forward", faulty_link["replayed"]),
                               ("to_listen", faulty_sim["counters"]["bad_signature"])):
        c = netem["counters"][direction]
        assert replays >= c["duplicated"] - c["corrupted"] > 0, (direction, replays, c)
    assert faulty_sim["counters"]["signing_refused"] > 0, faulty_sim["counters"]
    assert faulty_link["step_replays"] > 0 and faulty_link["duplicates"] > 0, faulty_link


def metrics_without_wall_time(run_dir: Path) -> list[dict]:
    with open(run_dir / "metrics.csv") as f:
        return [{k: v for k, v in row.items() if k not in ("wall_s", "steps_per_s")} for row in csv.DictReader(f)]


def test_learn_through_a_faulty_link_writes_the_same_metrics(tmp_path):
    runs = {}
    for name, faults in (("clean", None), ("faulty", FAULTS + ["--jitter-ms", "0.5", "--seed", "2"])):
        run_dir = tmp_path / name
        summary, netem, _ = run_pipeline(tmp_path, faults, [
            "learn", "--agent", "dqne", "--episodes", "2", "--seed", "3", "--run-dir", str(run_dir),
            "--set", "path.length_m=30", "--set", "agent.learning_starts=64"])
        if netem is not None:
            assert_faults_happened(netem)
        runs[name] = (summary, metrics_without_wall_time(run_dir))
    assert runs["faulty"][1] == runs["clean"][1]
    assert len(runs["clean"][1]) == 2
    for key in ("episodes_done", "final_mean_abs_d_m", "steps", "updates"):
        assert runs["faulty"][0][key] == runs["clean"][0][key], key


def test_netem_stops_on_sigint_with_its_summary(tmp_path):
    proc = Netem(free_udp_port(), free_udp_port(), "--loss", "0.5", cwd=tmp_path)
    time.sleep(1.0)
    proc.proc.send_signal(signal.SIGINT)
    assert proc.stop() == 0
    summary = proc.summary()
    assert summary["faults"]["loss"] == 0.5 and summary["counters"]["to_forward"]["received"] == 0
