"""Robust tuning of the digital tracking system with the optimised filter and the largest
error over random requests (a ramp or a parabola, l 5-30, one or two variations of T1, T2
or l, M_d or σ_d, with and without an overshoot limit, the worst, mean or nominal aggregate;
derandomised by the seed), each tuned at the default time budget: how many answers are
optimal, infeasible, failed or timed out, and the times.

    .venv/bin/python -m bench.robust_tracking [--examples N] [--seed S]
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
        T1, T2 = float(rng.choice([0.05, 0.1, 0.2])), float(rng.choice([0.0, 0.01, 0.02]))
        l = int(rng.choice([5, 10, 30]))
        kind = str(rng.choice(["ramp", "parabola"]))
        reference = {"type": kind, ("rate" if kind == "ramp" else "acceleration"): 30.0}
        limits: dict[str, float] = (
            {"sigma_d": 0.2} if rng.random() < 0.5 else {"M_d": float(rng.choice([1.1, 1.3, 1.6]))}
        )
        if rng.random() < 0.5:
            limits["overshoot_max"] = float(rng.choice([5.0, 20.0]))
        system = {"type": "digital_tracking", "T1": T1, "T2": T2, "T": 0.02, "l": l}
        system["feedforward"] = "optimised"
        scenarios = []
        for _ in range(int(rng.integers(1, 3))):
            varied = str(rng.choice(["T1", "T2", "l"]))
            if varied == "l":
                scenarios.append(system | {"l": l + int(rng.integers(1, 4))})
            else:
                scenarios.append(system | {varied: 1.2 * T1 if varied == "T1" else T2 + 0.01})
        yield {
            "system": system,
            "scenarios": scenarios,
            "objective": {
                "name": "tracking_error",
                "reference": reference,
                "measure": "max",
                "aggregate": str(rng.choice(["worst", "worst", "mean", "nominal"])),
            },
            "constraints": limits,
            "options": {"series": False},
        }


def describe(request: dict[str, Any]) -> str:
    s, o = request["system"], request["objective"]
    varied = [
        ", ".join(f"{k} {v:g}" for k, v in scenario.items() if s[k] != v)
        for scenario in request["scenarios"]
    ]
    return (
        f"{o['aggregate']:7} {o['reference']['type']:8} T1 {s['T1']:g} T2 {s['T2']:g} "
        f"l {s['l']} over [{'; '.join(varied)}] {request['constraints']}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=12, help="how many requests")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    tally(drawn(args.examples, args.seed), describe, "robust tunes")


if __name__ == "__main__":
    main()
