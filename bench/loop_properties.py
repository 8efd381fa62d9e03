"""The loop family over random well-posed problems drawn from tests/test_loop_properties.py's
strategy (derandomised: the same ones on every run), each tuned cold at the default time
budget: how many answers are optimal, infeasible, failed or timed out, and the times.

    .venv/bin/python -m bench.loop_properties [--examples N]
"""

from __future__ import annotations

import argparse
from typing import Any

from hypothesis import HealthCheck, Phase, given, settings

from bench.statuses import tally
from tests.test_loop_properties import loops


def examples(n: int) -> list[dict[str, Any]]:
    """The first n problems hypothesis draws from the strategy (derandomised)."""
    out: list[dict[str, Any]] = []

    # (the drawing is what it is: a loaded machine must not fail it as slow)
    @settings(
        max_examples=n,
        derandomize=True,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(loops())
    def collect(request: dict[str, Any]) -> None:
        out.append(request)

    collect()
    return out


def describe(request: dict[str, Any]) -> str:
    system = request["system"]
    return (
        f"{system['plant']} {system['controller']} {request['objective']['input']} "
        f"Ms {request['constraints']['Ms']:.3g}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=12, help="how many problems")
    args = parser.parse_args()
    tally(examples(args.examples), describe, "cold tunes")


if __name__ == "__main__":
    main()
