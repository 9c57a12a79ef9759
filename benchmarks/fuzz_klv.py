"""Documented fuzz run of the ST 0601 decoder (issue #6): N mutated streams built from the Truck packets.

Mutations: up to 8 random byte overwrites, a random cut (bytes removed), random garbage inserted, and
length bytes set to random values.  Asserts: no exception escapes, no hang (each stream is timed), every
rejected packet is reported with a byte offset inside the stream.  Prints counts.

Run:  python benchmarks/fuzz_klv.py [--n 100000] [--data ../shared/data]
"""

from __future__ import annotations

import argparse
from pathlib import Path
import time

import numpy as np

from boresight.klv.st0601 import decode_stream


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--seed", type=int, default=6)
    args = ap.parse_args()
    base = (Path(args.data) / "misb0601_sitrec" / "Truck.klv").read_bytes()[: 259 * 6]
    rng = np.random.default_rng(args.seed)
    worst = 0.0
    n_packets = n_problems = n_streams_with_problems = 0
    t0 = time.perf_counter()
    for _ in range(args.n):
        data = bytearray(base)
        for _ in range(rng.integers(0, 9)):
            data[rng.integers(0, len(data))] = int(rng.integers(0, 256))
        if rng.random() < 0.5:
            a, b = sorted(rng.integers(0, len(data), 2))
            del data[a:b]
        if rng.random() < 0.3:
            at = int(rng.integers(0, len(data) + 1))
            data[at:at] = bytes(rng.integers(0, 256, int(rng.integers(1, 64))).astype(np.uint8))
        if rng.random() < 0.3 and len(data) > 17:
            data[16] = int(rng.integers(0, 256))  # the first packet's BER length
        data = bytes(data)
        t = time.perf_counter()
        packets, problems = decode_stream(data)  # any exception here fails the run
        worst = max(worst, time.perf_counter() - t)
        for p in problems:
            assert 0 <= p.offset < max(len(data), 1), p
        n_packets += len(packets)
        n_problems += len(problems)
        n_streams_with_problems += bool(problems)
    print(
        f"{args.n} mutated streams in {time.perf_counter() - t0:.0f} s: no exception; slowest stream "
        f"{worst * 1e3:.1f} ms; {n_packets} packets decoded, {n_problems} problems reported "
        f"(in {n_streams_with_problems} streams), every one with an offset inside its stream"
    )


if __name__ == "__main__":
    main()
