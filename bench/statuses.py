"""The statuses of a family's tunes over a sweep of requests, one line per tune and the
counts at the end (bench.loop_properties, bench.unstable_properties)."""

from __future__ import annotations

import collections
import statistics
import time
from collections.abc import Callable, Iterable
from typing import Any

import tuner


def tally(
    requests: Iterable[dict[str, Any]], describe: Callable[[dict[str, Any]], str], tunes: str
) -> None:
    """Tune each request at its own budget and print what came of it; ``tunes`` names them
    in the summary."""
    counts: collections.Counter[str] = collections.Counter()
    times = []
    for request in requests:
        start = time.perf_counter()
        try:
            result = tuner.tune(request)
        except ValueError:  # out of the validated ranges (the tests count these too)
            counts["rejected"] += 1
            continue
        except Exception as e:  # a crash: counted, so that a sweep shows it
            counts["error"] += 1
            print(f"error      {type(e).__name__}: {e}", flush=True)
            continue
        times.append(time.perf_counter() - start)
        counts[result.status] += 1
        print(
            f"{result.status:10} {times[-1]:6.2f} s  {describe(request)}"
            + ("" if result.status == "optimal" else f": {result.message}"),
            flush=True,
        )
    print(
        f"{dict(counts)}; {tunes} at the default budget: median "
        f"{statistics.median(times):.2f} s, max {max(times):.2f} s"
    )
