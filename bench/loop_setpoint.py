"""The loop family on random first-order plants with dead time, K/(Ts + 1)·e^{-Ls} (K 0.1-10,
T 1-100, L 0.1-3.2, log-uniform), PI or PID, the IAE of a set-point step (three in four) or
of a load step, Ms 1.2-2 (derandomised by the seed), each tuned cold at the default time
budget: how many answers are optimal, infeasible, failed or timed out, and the times. A
lag-dominant plant's set-point optimum often cancels its pole with the controller's zero.

    .venv/bin/python -m bench.loop_setpoint [--examples N] [--seed S]
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from typing import Any

import numpy as np

from bench.statuses import tally


def drawn(examples: int, seed: int) -> Iterator[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    for _ in range(examples):
        T = float(10 ** rng.uniform(0, 2))
        L = float(10 ** rng.uniform(-1, 0.5))
        K = float(10 ** rng.uniform(-1, 1))
        form = str(rng.choice(["pi", "pid"]))
        Ms = float(rng.choice([1.2, 1.4, 1.6, 2.0]))
        step = str(rng.choice(["setpoint", "load"], p=[0.75, 0.25]))
        yield {
            "system": {
                "type": "loop",
                "plant": {"num": [K], "den": [T, 1.0], "delay": L},
                "controller": {"form": form},
            },
            "objective": {"name": "iae", "input": step},
            "constraints": {"Ms": Ms},
            "options": {"series": False},
        }


def describe(request: dict[str, Any]) -> str:
    plant = request["system"]["plant"]
    K, (T, _), L = plant["num"][0], plant["den"], plant["delay"]
    return (
        f"{request['system']['controller']['form']:3} {request['objective']['input']:8} "
        f"K {K:.3g} T {T:.3g} L {L:.3g} Ms {request['constraints']['Ms']:g}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=16, help="how many requests")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    tally(drawn(args.examples, args.seed), describe, "cold tunes")


if __name__ == "__main__":
    main()
