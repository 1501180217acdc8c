#!/usr/bin/env python
"""The long fuzz run: --count random and mutated datagrams into the simulator's two UDP endpoints
(and --station-count into the learner's station endpoint), with the generator and checks of
tests/test_fuzz.py (tests/fuzz_frames.py). Writes benchmarks/results/fuzz.json.

What is checked: the simulator still answers (a REQUEST_MESSAGE round trip every --sync-every
datagrams), exits 0 on SIGINT with no traceback, counts every bad frame that read_messages finds in
the datagrams (summary counters and SYS_STATUS errors_count1), and acks every command addressed to
it. `--with-known-bugs` also lets the generator send what the test suite keeps out of the random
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

from fuzz_frames import FrameFuzzer, SimFuzz  # noqa: E402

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100_000)
    parser.add_argument("--station-count", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--sync-every", type=int, default=250)
    parser.add_argument("--with-known-bugs", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        fuzz = SimFuzz(Path(tmp))
        sim = fuzz.run(FrameFuzzer(args.seed, known_bugs_avoided=not args.with_known_bugs), args.count,
                       sync_every=args.sync_every)
    sim["ok"] = bool(sim["still_answering"] and sim["exit_code"] == 0 and not sim["traceback"]
                     and sim["counted_bad_frames"] == sim["expected_bad_frames"]
                     and sim["acks"] == sim["expected_acks"])
    station = station_run(args.station_count, args.seed) if args.station_count else None
    record = {"benchmark": "fuzz", "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "command": "python benchmarks/fuzz_endpoints.py " + " ".join(sys.argv[1:]),
              "simulator": sim, "station": station}
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(record, indent=2, default=str) + "\n")
    print(json.dumps({k: v for k, v in sim.items() if k not in ("stderr_tail",)}, default=str))
    if sim["stderr_tail"]:
        print(sim["stderr_tail"])
    print(json.dumps(station))
    print(f"wrote {RESULTS.relative_to(REPO)}")


if __name__ == "__main__":
    main()
