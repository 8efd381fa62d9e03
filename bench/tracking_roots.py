"""The tracking system's closed-loop roots: delay_roots (Aberth-Ehrlich) against np.roots'
companion eigenvalues (the baseline: what the family used before), on random plants of the
property tests' ranges, then bench.run's tracking tune at l = 100, 300, 1000 with each
(interleaved in one process, medians of ``--repeats``).

    .venv/bin/python -m bench.tracking_roots [--plants N] [--repeats N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import tuner
from bench.run import tracking
from tests.test_tracking_roots import dense, newton_corrections, random_plants
from tuner.systems.tracking import roots


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plants", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    ours = theirs = 0.0
    worse = 0
    for plant, K in random_plants(seed=11, count=args.plants):
        N, D = plant.pulse_transfer()
        t = time.perf_counter()
        z = roots.delay_roots(D, N, plant.l, K)
        ours += time.perf_counter() - t
        t = time.perf_counter()
        reference = np.roots(dense(D, N, plant.l, K))
        theirs += time.perf_counter() - t
        c = dense(D, N, plant.l, K)
        worse += newton_corrections(c, z).max() > max(1e-9, newton_corrections(c, reference).max())
    print(
        f"{args.plants} plants (l 100-250): np.roots / delay_roots time {theirs / ours:.1f} "
        f"({theirs:.2f} s / {ours:.2f} s); less accurate than np.roots: {worse}"
    )
    default = roots.DIRECT_DEGREE
    for l in (100, 300, 1000):
        body = tracking(l)
        tuner.tune(body)  # warm
        times: dict[str, list[float]] = {"np.roots": [], "delay_roots": []}
        values: dict[str, list[float | None]] = {"np.roots": [], "delay_roots": []}
        for _ in range(args.repeats):
            for way in times:
                # (np.roots above every degree: the family's way before delay_roots)
                roots.DIRECT_DEGREE = 10**9 if way == "np.roots" else default
                t = time.perf_counter()
                result = tuner.tune(body)
                times[way].append(time.perf_counter() - t)
                values[way].append(result.objective.value if result.objective else None)
        roots.DIRECT_DEGREE = default
        a, b = statistics.median(times["np.roots"]), statistics.median(times["delay_roots"])
        same = values["np.roots"] == values["delay_roots"]
        print(
            f"tracking tune l = {l}: np.roots {a:.2f} s, delay_roots {b:.2f} s, ratio "
            f"{a / b:.2f}; objectives identical: {same}; {result.status}",
            flush=True,
        )


if __name__ == "__main__":
    main()
