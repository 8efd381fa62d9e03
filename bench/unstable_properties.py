"""The unstable object over random objects drawn from tests/test_unstable_search.py's
strategy (the bearing's scales stretched by up to 1e±3, two and three loops, ISE and ITAE;
derandomised: the same ones on every run), each tuned at the default time budget: how many
answers are optimal, infeasible, failed or timed out, and the times.

    .venv/bin/python -m bench.unstable_properties [--examples N]
"""

from __future__ import annotations

import argparse
from typing import Any

from bench.statuses import tally
from tests.test_unstable_search import drawn


def describe(request: dict[str, Any]) -> str:
    system, c = request["system"], request["constraints"]
    return (
        f"{system['loops']} loops {request['objective']['name']} M_d {c['M_d']:.3g} "
        f"eta {c['eta']:.3g} k in {request['bounds']['k_nd']}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=30, help="how many problems")
    args = parser.parse_args()
    tally(drawn(args.examples), describe, "tunes")


if __name__ == "__main__":
    main()
