"""Benchmarks with baselines in the same run: prints a table, writes bench/results.json.

    .venv/bin/python -m bench.run [--quick]

- in-process tune latency per system, warm (median, p95 over random problems) and cold (the
  first tune in a fresh process), with the verification's share;
- the drive against two baselines on the same problems: SciPy SLSQP with finite-difference
  gradients on the same formulation (log-variables, Liénard–Chipart rows, M on a fixed grid
  of 200 frequencies) from the same start, and the zoomed brute-force grid of the tests;
- POST /v1/tune over loopback HTTP (uvicorn), one client and four at once, and /v1/health
  while the workers are saturated;
- batch throughput with the local workers and with a Dask LocalCluster;
- the tracking system's tune time for l = 10 ... 300.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from scipy.optimize import minimize

import tuner
from tests import independent as ref
from tuner.criteria import lienard_chipart, peak_gain, poly_shift
from tuner.models import DriveSystem
from tuner.systems import drive

OUT = Path(__file__).with_name("results.json")


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def random_drive(rng: random.Random) -> dict[str, Any]:
    return {
        "system": {
            "type": "drive",
            "tau": math.exp(rng.uniform(math.log(0.005), math.log(0.2))),
            "tau_m": math.exp(rng.uniform(math.log(0.02), 0.0)),
            "r_over_s": math.exp(rng.uniform(math.log(0.1), math.log(10.0))),
        },
        "objective": {"name": "efficiency", "omega": math.exp(rng.uniform(0.0, math.log(50.0)))},
        "constraints": {"M_d": rng.uniform(1.1, 1.6), "eta": rng.uniform(0.0, 2.0)},
        "options": {"series": False},
    }


UNSTABLE = {
    "system": {
        "type": "unstable_object",
        "a0": 5e-8,
        "a1": 1e-5,
        "a2": -0.005,
        "k_oy": 5e-6,
        "k_oc": 1e4,
        "loops": 2,
    },
    "objective": {"name": "ise"},
    "constraints": {"M_d": 1.2, "eta": 100.0},
    "bounds": {"k_nd": [1, 32], "k_n": [1, 32]},
    "options": {"series": False},
}


def tracking(l: int, feedforward: str = "velocity") -> dict[str, Any]:
    return {
        "system": {
            "type": "digital_tracking",
            "T1": 0.1,
            "T2": 0.02,
            "T": 0.02,
            "l": l,
            "feedforward": feedforward,
        },
        "objective": {
            "name": "tracking_error",
            "reference": {"type": "ramp", "rate": 30},
            "measure": "max",
        },
        "constraints": {"sigma_d": 0.2},
        "options": {"series": False},
    }


def timed_tune(body: dict[str, Any]) -> tuple[float, tuner.TuneResult]:
    request = tuner.TuneRequest.model_validate(body)
    t = time.perf_counter()
    result = tuner.tune(request)
    return time.perf_counter() - t, result


def latency(bodies: list[dict[str, Any]]) -> dict[str, float]:
    timed_tune(bodies[0])  # warm the solver cache
    runs = [timed_tune(b) for b in bodies]
    total = [t for t, _ in runs]
    verify = [r.solver.verify_time for _, r in runs]
    return {
        "n": len(runs),
        "median_s": statistics.median(total),
        "p95_s": percentile(total, 95),
        "verify_median_s": statistics.median(verify),
        "optimisation_median_s": statistics.median([t - r.solver.verify_time for t, r in runs]),
    }


COLD = """
import json, sys, time, tuner
request = tuner.TuneRequest.model_validate(json.loads(sys.argv[1]))
t = time.perf_counter(); tuner.tune(request); print(time.perf_counter() - t)
"""


def cold(body: dict[str, Any]) -> float:
    out = subprocess.run(
        [sys.executable, "-c", COLD, json.dumps(body)], capture_output=True, text=True, check=True
    )
    return float(out.stdout.strip().splitlines()[-1])


def slsqp_drive(body: dict[str, Any]) -> tuple[float, float, bool]:
    """(time, K_E, feasible by the exact check) of SLSQP on the same formulation."""
    system = DriveSystem.model_validate(body["system"])
    sc = drive.scaled(system)
    omega = body["objective"]["omega"] * system.tau
    eta = body["constraints"]["eta"] * system.tau + 1e-5
    M_d = body["constraints"]["M_d"]
    grid = np.logspace(-3, 3, 200)
    a0, b0 = drive.triple_pole_start(sc, (1e-9, -0.999999), (1e9, 1e9))
    x0 = np.log([a0, 1.0 + b0])

    def loop(x: np.ndarray) -> drive.ClosedLoop:
        return sc.loop(math.exp(x[0]), math.exp(x[1]) - 1.0)

    def objective(x: np.ndarray) -> float:
        c = loop(x)
        return float(math.log(peak_gain(c.efficiency_num, c.den, omega, omega)[0]))

    def constraints(x: np.ndarray) -> np.ndarray:
        c = loop(x)
        rows = [float(v) for v in lienard_chipart(poly_shift(c.den, eta))]
        s = 1j * grid
        gain = np.abs(np.polyval(c.num, s) / np.polyval(c.den, s)) / abs(c.num[-1] / c.den[-1])
        return np.concatenate([rows, M_d - gain])

    t = time.perf_counter()
    res = minimize(
        objective,
        x0,
        method="SLSQP",
        bounds=[(-25.0, 25.0)] * 2,  # the tuner's box is far inside: exp(25) ~ 7e10
        constraints=[{"type": "ineq", "fun": constraints}],
        options={"maxiter": 300, "ftol": 1e-12},
    )
    elapsed = time.perf_counter() - t
    c = loop(res.x)
    degree = -float(np.max(np.roots(c.den).real))
    M = peak_gain(c.num, c.den)[0] / abs(c.num[-1] / c.den[-1])
    feasible = bool(res.success) and degree > eta - 1e-5 and M <= M_d * (1 + 1e-6)
    return elapsed, math.exp(float(res.fun)), feasible


def grid_drive(body: dict[str, Any]) -> tuple[float, float]:
    s = body["system"]
    system = DriveSystem.model_validate(s)
    lo_hi = drive.default_bounds(system)
    t = time.perf_counter()
    value, _ = ref.brute_force(
        s["tau"],
        s["tau_m"],
        0.0,
        s["r_over_s"],
        body["objective"]["omega"],
        body["constraints"]["M_d"],
        body["constraints"]["eta"],
        lo_hi["k"],
        lo_hi["k1"],
    )
    return time.perf_counter() - t, value


def baselines(bodies: list[dict[str, Any]]) -> dict[str, Any]:
    rows = []
    for body in bodies:
        t_ours, ours = timed_tune(body)
        if ours.status != "optimal":
            continue
        ke = ours.objective.value
        t_slsqp, ke_slsqp, feasible = slsqp_drive(body)
        t_grid, ke_grid = grid_drive(body)
        rows.append(
            {
                "tuner_s": t_ours,
                "slsqp_s": t_slsqp,
                "grid_s": t_grid,
                "slsqp_over_tuner_K_E": ke_slsqp / ke if feasible else None,
                "grid_over_tuner_K_E": ke_grid / ke,
                "slsqp_feasible": feasible,
            }
        )
    ok = [r for r in rows if r["slsqp_over_tuner_K_E"] is not None]
    return {
        "problems": len(rows),
        "tuner_median_s": statistics.median(r["tuner_s"] for r in rows),
        "slsqp_median_s": statistics.median(r["slsqp_s"] for r in rows),
        "grid_median_s": statistics.median(r["grid_s"] for r in rows),
        "slsqp_time_ratio_median": statistics.median(r["slsqp_s"] / r["tuner_s"] for r in rows),
        "grid_time_ratio_median": statistics.median(r["grid_s"] / r["tuner_s"] for r in rows),
        "slsqp_feasible": len(ok),
        "slsqp_K_E_ratio_min": min((r["slsqp_over_tuner_K_E"] for r in ok), default=None),
        "slsqp_K_E_ratio_median": statistics.median(r["slsqp_over_tuner_K_E"] for r in ok)
        if ok
        else None,
        "grid_K_E_ratio_min": min(r["grid_over_tuner_K_E"] for r in rows),
    }


def http(bodies: list[dict[str, Any]], workers: int) -> dict[str, Any]:
    from api.app import create_app
    from tests.api.servers import serving

    out: dict[str, Any] = {}
    with (
        tempfile.TemporaryDirectory() as d,
        serving(create_app(Path(d), workers)) as url,
        httpx.Client(base_url=url, timeout=120) as c,
    ):
        c.post("/v1/tune", json=bodies[0])

        def call(body: dict[str, Any]) -> tuple[float, int]:
            t = time.perf_counter()
            status = httpx.post(f"{url}/v1/tune", json=body, timeout=120).status_code
            return time.perf_counter() - t, status

        for clients in (1, 4):
            with ThreadPoolExecutor(clients) as pool:
                runs = list(pool.map(call, bodies))
            times = [t for t, _ in runs]
            out[f"tune_{clients}_clients"] = {
                "p50_s": percentile(times, 50),
                "p99_s": percentile(times, 99),
                "errors": sum(s != 200 for _, s in runs),
                "n": len(runs),
            }
        job = c.post("/v1/jobs", json={"requests": bodies * 3}).json()
        health = []
        while c.get(f"/v1/jobs/{job['id']}").json()["state"] != "done":
            t = time.perf_counter()
            c.get("/v1/health")
            health.append(time.perf_counter() - t)
            time.sleep(0.02)
        out["health_while_saturated"] = {
            "p50_s": percentile(health, 50),
            "p99_s": percentile(health, 99),
            "n": len(health),
        }
    return out


def throughput(bodies: list[dict[str, Any]], dask: bool) -> dict[str, float]:
    from api.app import create_app
    from tests.api.servers import serving

    def finish(url: str, requests: list[dict[str, Any]]) -> None:
        job = httpx.post(f"{url}/v1/jobs", json={"requests": requests}, timeout=60).json()
        while httpx.get(f"{url}/v1/jobs/{job['id']}").json()["state"] != "done":
            time.sleep(0.05)

    def run(app_factory: Any) -> float:
        with tempfile.TemporaryDirectory() as d, serving(app_factory(Path(d))) as url:
            finish(url, bodies[:8])  # workers started and their solver caches warm
            t = time.perf_counter()
            finish(url, bodies)
            return len(bodies) / (time.perf_counter() - t)

    out = {"local_workers_per_s": run(lambda d: create_app(d, workers=2))}
    if dask:
        from distributed import LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True) as cluster:
            out["dask_per_s"] = run(lambda d: create_app(d, dask=cluster.scheduler_address))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer problems")
    args = parser.parse_args()
    n = 8 if args.quick else 20
    rng = random.Random(5)
    drives = [random_drive(rng) for _ in range(n)]
    small = [b | {"options": {"series": False, "verify": False, "starts": 1}} for b in drives]
    results: dict[str, Any] = {"machine": {"python": sys.version.split()[0], "cpus": 2}}
    results["latency"] = {
        "drive": latency(drives),
        "unstable_object": latency([UNSTABLE] * max(3, n // 4)),
        "digital_tracking_l30": latency([tracking(30)] * max(3, n // 4)),
    }
    results["cold_s"] = {
        "drive": cold(drives[0]),
        "unstable_object": cold(UNSTABLE),
        "digital_tracking": cold(tracking(30)),
    }
    results["drive_baselines"] = baselines(drives)
    results["tracking_scaling_s"] = {str(l): timed_tune(tracking(l))[0] for l in (10, 30, 100, 300)}
    results["http"] = http(drives[: max(8, n // 2)], workers=2)
    results["throughput"] = throughput(small * (5 if args.quick else 10), dask=True)
    OUT.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
