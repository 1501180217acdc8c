#!/usr/bin/env python
"""What batching over seeds would buy the DQN update (issue 34's fleet): the Q-network's forward
pass on a minibatch, one seed's network alone against N seeds' networks stacked (numpy matmul
over a leading seed axis), per seed, and whether the stacked pass gives each seed's bits.

    python benchmarks/bench_batched_forward.py [--seeds 1,4,10] [--batch 64] [--repeats 5] [--no-write]

The networks are the default agent's (state 4 -> 64 -> 64 -> 7 actions, float32), drawn by
`learner.dqn.initial_params`; the rows take turns inside each repeat, and the figure is the
median over repeats of the fastest of 2000 calls. Writes results/batched_forward.json.
"""

from __future__ import annotations

import argparse
import datetime
import json
import statistics
import sys
import timeit
from pathlib import Path

import numpy as np

from machine_info import machine  # noqa: E402  (benchmarks/ is sys.path[0])

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
RESULTS = REPO / "benchmarks" / "results" / "batched_forward.json"

from auv_sil.mlp import forward  # noqa: E402
from learner.dqn import initial_params  # noqa: E402

SIZES = [4, 64, 64, 7]


def stacked_forward(weights: list[np.ndarray], biases: list[np.ndarray], x: np.ndarray) -> np.ndarray:
    """auv_sil.mlp.forward over a leading seed axis: x (N, batch, in), weights (N, in, out)."""
    for W, b in zip(weights[:-1], biases[:-1]):
        x = np.maximum(x @ W + b, 0.0)
    return x @ weights[-1] + biases[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,4,10", help="stack sizes N to time")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    counts = [int(n) for n in args.seeds.split(",")]
    rng = np.random.default_rng(0)
    nets = [initial_params(seed, SIZES) for seed in range(max(counts))]
    states = rng.standard_normal((max(counts), args.batch, SIZES[0])).astype(np.float32)

    exact = {}
    for n in counts:
        weights = [np.stack([nets[s][layer][0] for s in range(n)]) for layer in range(len(SIZES) - 1)]
        biases = [np.stack([nets[s][layer][1] for s in range(n)])[:, None, :] for layer in range(len(SIZES) - 1)]
        together = stacked_forward(weights, biases, states[:n])
        exact[n] = all(np.array_equal(together[s], forward(nets[s], states[s])) for s in range(n))

    times: dict[str, list[float]] = {"alone": []} | {f"stacked_{n}": [] for n in counts}
    for _ in range(args.repeats):
        times["alone"].append(min(timeit.repeat(lambda: forward(nets[0], states[0]), number=2000, repeat=3)) / 2000)
        for n in counts:
            weights = [np.stack([nets[s][layer][0] for s in range(n)]) for layer in range(len(SIZES) - 1)]
            biases = [np.stack([nets[s][layer][1] for s in range(n)])[:, None, :] for layer in range(len(SIZES) - 1)]
            x = states[:n]
            times[f"stacked_{n}"].append(
                min(timeit.repeat(lambda: stacked_forward(weights, biases, x), number=2000, repeat=3)) / 2000 / n)
    alone_us = 1e6 * statistics.median(times["alone"])
    rows = [{"seeds": n, "us_per_seed": round(1e6 * statistics.median(times[f"stacked_{n}"]), 2),
             "speedup_vs_alone": round(alone_us / (1e6 * statistics.median(times[f"stacked_{n}"])), 2),
             "bit_identical_per_seed": exact[n]} for n in counts]
    print(f"forward pass of a {args.batch}-row minibatch, network {SIZES}: alone {alone_us:.1f} us")
    for row in rows:
        print(f"  stacked over {row['seeds']:3d} seeds: {row['us_per_seed']:6.1f} us a seed "
              f"({row['speedup_vs_alone']:.2f}x), each seed's bits: {row['bit_identical_per_seed']}")
    result = {"benchmark": "batched_forward",
              "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "machine": machine(), "command": " ".join(["python", "benchmarks/bench_batched_forward.py", *sys.argv[1:]]),
              "batch": args.batch, "sizes": SIZES, "alone_us": round(alone_us, 2), "rows": rows}
    if not args.no_write:
        RESULTS.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
