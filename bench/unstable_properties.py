"""The unstable object over random objects drawn from tests/test_unstable_search.py's
strategy (the bearing's scales stretched by up to 1e±3, two and three loops, ISE and ITAE;
derandomised: the same ones on every run), each tuned at the default time budget: how many
answers are optimal, infeasible, failed or timed out, and the times.

    .venv/bin/python -m bench.unstable_properties [--examples N]
"""

from __future__ import annotations

import argparse
import collections
import statistics
import time

import tuner
from tests.test_unstable_search import drawn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=30, help="how many problems")
    args = parser.parse_args()
    counts: collections.Counter[str] = collections.Counter()
    times = []
    for request in drawn(args.examples):
        start = time.perf_counter()
        try:
            result = tuner.tune(request)
        except ValueError:  # out of the validated ranges (the test counts these too)
            counts["rejected"] += 1
            continue
        except Exception as e:  # a crash: counted, so that a sweep shows it
            counts["error"] += 1
            print(f"error      {type(e).__name__}: {e}", flush=True)
            continue
        times.append(time.perf_counter() - start)
        counts[result.status] += 1
        system, c = request["system"], request["constraints"]
        print(
            f"{result.status:10} {times[-1]:6.2f} s  {system['loops']} loops "
            f"{request['objective']['name']} M_d {c['M_d']:.3g} eta {c['eta']:.3g} "
            f"k in {request['bounds']['k_nd']}"
            + ("" if result.status == "optimal" else f": {result.message}"),
            flush=True,
        )
    print(
        f"{dict(counts)}; tunes at the default budget: median "
        f"{statistics.median(times):.2f} s, max {max(times):.2f} s"
    )


if __name__ == "__main__":
    main()
