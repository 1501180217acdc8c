#!/usr/bin/env python
"""The long fuzz run: --count random and mutated datagrams into the simulator's two UDP endpoints
(and --station-count into the learner's station endpoint), with the generator and checks of
tests/test_fuzz.py (tests/fuzz_frames.py). Writes benchmarks/results/fuzz.json.

What is checked: the simulator still answers (a REQUEST_MESSAGE round trip every --sync-every
datagrams), exits 0 on SIGINT with no traceback, counts every bad frame that read_messages finds in
the datagrams (summary counters and SYS_STATUS errors_count1), and acks every command addressed to
it, with no datagram dropped by the kernel at a full receive buffer (`kernel_drops`, Linux
/proc/net/udp). When it stops answering, `stalled_in` says where it sleeps in the kernel. The
simulator's stdout/stderr go to files (a pipe nobody reads fills after ~35 s of its log and blocks
it: that, not the simulator, ended the first one-simulator run). `--chunk N` restarts the simulator every N datagrams (writes fuzz_chunked.json), to fuzz
past a crash that ends a single run. `--with-known-bugs` also lets the generator send what the test suite keeps out of the random
stream (huge SET_MESSAGE_INTERVAL intervals, a known crash).

    /tmp/venv/bin/python benchmarks/fuzz_endpoints.py --count 100000
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "benchmarks"))

from fuzz_frames import FrameFuzzer, SimFuzz  # noqa: E402
from machine_info import machine  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "fuzz.json"


def station_run(count: int, seed: int) -> dict:
    from test_fuzz import fuzz_station

    with tempfile.TemporaryDirectory() as tmp:
        started = time.monotonic()
        try:
            station, expected = fuzz_station(Path(tmp), count, seed)
        except Exception as err:  # a crash of the endpoint is the finding
            return {"datagrams": count, "crashed": f"{type(err).__name__}: {err}"}
        return {"datagrams": count, "crashed": None, "wall_s": round(time.monotonic() - started, 2),
                "bad_frames_in_datagrams": expected["bad"],
                "bad_frames_counted": getattr(station, "bad_frames", None),
                "foreign_rewards_sent": expected["rewards_from_others"], "refused": station.refused,
                "pending_rewards": len(station.pending)}


def gcs_run(count: int, seed: int) -> dict:
    """The ground station's endpoint (its link to the learner), in-process: tests/test_fuzz.py."""
    from test_fuzz import fuzz_ground_station

    started = time.monotonic()
    try:
        station, bad = fuzz_ground_station(count, seed)
    except Exception as err:
        return {"datagrams": count, "crashed": f"{type(err).__name__}: {err}"}
    counted = station.summary()["bad_frames"]
    return {"datagrams": count, "crashed": None, "wall_s": round(time.monotonic() - started, 2),
            "bad_frames_in_datagrams": bad, "bad_frames_counted": counted, "ok": counted == bad}


def learner_vehicle_run(count: int, seed: int, per_step: int = 10) -> dict:
    """The learner's vehicle endpoint (VehicleLink, udpin) stepping a live `sim --lockstep` while
    fuzz datagrams arrive from another address, `per_step` before each step."""
    import socket
    import subprocess

    from auv_sil.config import load_config
    from autopilot_bridge.link import VehicleLink
    from conftest import free_udp_port
    from fuzz_frames import ReferenceConn, reference_parse

    port = free_udp_port()
    with tempfile.TemporaryDirectory() as tmp:
        with open(Path(tmp) / "sim.log", "w") as sim_log:
            sim = subprocess.Popen([sys.executable, "-m", "auv_sil", "sim", "--config", str(REPO / "configs" / "line.yaml"),
                                    "--lockstep", "--out", f"udpout:127.0.0.1:{port}", "--tlog", ""],
                                   stdout=sim_log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        link = VehicleLink(load_config(None).link, master=f"udpin:127.0.0.1:{port}")
        fuzzer, ref, bad, steps, error = FrameFuzzer(seed), ReferenceConn(), 0, 0, None
        started = time.monotonic()
        try:
            link.wait_vehicle(timeout_s=30)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                for i in range(count):
                    datagram = fuzzer.datagram()[1]
                    bad += reference_parse(ref, datagram)[1]
                    sock.sendto(datagram, ("127.0.0.1", port))
                    if i % per_step == per_step - 1:
                        link.step(0.1 * ((steps % 20) - 10) / 10)
                        steps += 1
            for _ in range(20):  # what is still queued
                link.step(0.0)
                steps += 1
        except Exception as err:  # a crash of the endpoint is the finding
            error = f"{type(err).__name__}: {err}"
        finally:
            link.close()
            sim.send_signal(2)
            sim.wait(timeout=20)
        return {"datagrams": count, "crashed": error, "steps": steps, "wall_s": round(time.monotonic() - started, 2),
                "bad_frames_in_datagrams": bad, "bad_frames_counted": link.stats.bad_data,
                "link": link.summary(), "ok": error is None and link.stats.bad_data == bad}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100_000)
    parser.add_argument("--station-count", type=int, default=100_000,
                        help="datagrams into the learner's station endpoint (0: skip)")
    parser.add_argument("--gcs-count", type=int, default=100_000,
                        help="datagrams into the ground station's endpoint (0: skip)")
    parser.add_argument("--learner-count", type=int, default=100_000,
                        help="datagrams into the learner's vehicle endpoint while it steps a live simulator (0: skip)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--sync-every", type=int, default=250)
    parser.add_argument("--with-known-bugs", action="store_true")
    parser.add_argument("--chunk", type=int, default=0, metavar="N",
                        help="a fresh simulator every N datagrams (0: one simulator for all)")
    args = parser.parse_args()
    chunk = args.chunk or args.count
    started, started_s, info = datetime.datetime.now(datetime.timezone.utc), time.monotonic(), machine()
    runs = []
    for start in range(0, args.count, chunk):
        with tempfile.TemporaryDirectory() as tmp:
            fuzz = SimFuzz(Path(tmp))
            seed = args.seed + start
            run = fuzz.run(FrameFuzzer(seed, known_bugs_avoided=not args.with_known_bugs),
                           min(chunk, args.count - start), sync_every=args.sync_every)
        run["seed"] = seed
        run["ok"] = bool(run["still_answering"] and run["exit_code"] == 0 and not run["traceback"]
                         and run["counted_bad_frames"] == run["expected_bad_frames"]
                         and run["acks"] == run["expected_acks"] and not any(run["kernel_drops"].values()))
        runs.append(run)
        print(json.dumps({k: v for k, v in run.items() if k not in ("stderr_tail", "sim_counters", "kinds")},
                         default=str), flush=True)
    sim = runs[0] if len(runs) == 1 else {
        "chunks": len(runs), "chunk": chunk, "ok": all(r["ok"] for r in runs),
        "datagrams_sent": sum(r["datagrams_sent"] for r in runs),
        "expected_bad_frames": sum(r["expected_bad_frames"] for r in runs),
        "counted_bad_frames": sum(r["counted_bad_frames"] or 0 for r in runs),
        "expected_acks": sum(r["expected_acks"] for r in runs), "acks": sum(r["acks"] for r in runs),
        "kernel_drops": {k: sum(r["kernel_drops"][k] for r in runs) for k in ("simulator", "harness")},
        "fuzz_wall_s": round(sum(r["fuzz_wall_s"] for r in runs), 2), "runs": runs,
        "stderr_tail": "".join(r["stderr_tail"] for r in runs)}
    station = station_run(args.station_count, args.seed) if args.station_count else None
    gcs = gcs_run(args.gcs_count, args.seed) if args.gcs_count else None
    learner = learner_vehicle_run(args.learner_count, args.seed) if args.learner_count else None
    for name, part in (("ground station", gcs), ("learner vehicle endpoint", learner)):
        if part:
            print(name, json.dumps(part), flush=True)
    record = {"benchmark": "fuzz", "date": started.isoformat(timespec="seconds"), "machine": info,
              "command": "python benchmarks/fuzz_endpoints.py " + " ".join(sys.argv[1:]),
              "wall_s": round(time.monotonic() - started_s, 1),
              "simulator": sim, "station": station, "ground_station": gcs, "learner_vehicle": learner}
    RESULTS.parent.mkdir(exist_ok=True)
    out = RESULTS if not args.chunk else RESULTS.with_name("fuzz_chunked.json")
    out.write_text(json.dumps(record, indent=2, default=str) + "\n")
    if sim["stderr_tail"]:
        print(sim["stderr_tail"])
    print(json.dumps(station))
    print(f"wrote {out.relative_to(REPO)}")


if __name__ == "__main__":
    main()
