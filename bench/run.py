"""Benchmarks with baselines in the same run: prints a table, writes bench/results.json.

    .venv/bin/python -m bench.run [--quick] [--drive]

(``--drive``: only the drive's latency, baselines and batch throughput, written to
bench/results_drive.json.)

- in-process tune latency per system, warm (median, p95 over random problems) and cold (the
  first tune in a fresh process), with the verification's share, and of the README's
  optimised feed-forward filter;
- the drive's default tune against the same tune with every one of its 6 starts solved (the
  strategy before issue 17), interleaved on the same problems;
- the drive against a plain CasADi/IPOPT solve of its own NLP with M on a fixed grid of 300
  frequencies (one solve from the triple-pole start: no exchange, no verification), and
  against SciPy SLSQP with finite-difference
  gradients on the same formulation (log-variables, Liénard–Chipart rows, M on a fixed grid
  of 200 frequencies) from the same start and from each of the tuner's own starts, and the
  zoomed brute-force grid of the tests;
  SLSQP likewise on the unstable object (ISE) and the tracking system (K);
- the drive's band objective on fixed grids of 10 ... 1000 frequencies against the exchange;
- POST /v1/tune over loopback HTTP (uvicorn), one client and four at once, /v1/health
  while the workers are saturated, and 16 concurrent clients on tune, analyze and jobs;
- POST /v1/tune throughput of two clients against one, the synchronous requests in threads
  (the baseline) and in worker processes, with /v1/health meanwhile;
- batch throughput with the local workers and with a Dask LocalCluster whose workers have
  tuner's heap thresholds (small problems: one start, no verification), and with the
  default options;
- the tracking system's tune time for l = 10 ... 300.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import random
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path
from typing import Any
from unittest import mock

import httpx
import numpy as np
from scipy.optimize import OptimizeResult, minimize

import tuner
from tests import independent as ref
from tests.api.load import run_load
from tests.examples import BEARING, RAMP_ERROR, TRACKING
from tuner import heap
from tuner.criteria import lienard_chipart, peak_gain, poly_shift
from tuner.solver import exchange, solve
from tuner.systems.drive import loop as drive
from tuner.systems.drive.formulation import DriveFormulation
from tuner.systems.drive.models import DriveSystem
from tuner.systems.drive.tuning import _DriveTuning
from tuner.systems.tracking import plant as tr
from tuner.systems.tracking import tuning as tracking_tuning
from tuner.systems.tracking.models import DigitalTrackingSystem, m_d_of
from tuner.systems.unstable import loops as u
from tuner.systems.unstable import tuning as unstable_tuning
from tuner.systems.unstable.models import UnstableObjectSystem

OUT = Path(__file__).with_name("results.json")
DRIVE_OUT = Path(__file__).with_name("results_drive.json")
CONCURRENCY_PASSES = 5  # of one client and of two, alternating
THROUGHPUT_PASSES = 3  # of each batch, after a warm one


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
    "system": BEARING | {"loops": 2},
    "objective": {"name": "ise"},
    "constraints": {"M_d": 1.2, "eta": 100.0},
    "bounds": {"k_nd": [1, 32], "k_n": [1, 32]},
    "options": {"series": False},
}


def unstable_problems(n: int) -> list[dict[str, Any]]:
    """The magnetic bearing, two and three loops, with a few M_d and gain ceilings."""
    out = []
    for i in range(max(n, 2)):
        body = json.loads(json.dumps(UNSTABLE))
        body["system"]["loops"] = 2 + i % 2
        body["constraints"]["M_d"] = (1.2, 1.3, 1.5)[i % 3]
        body["bounds"] = {"k_nd": [1, 16 * (1 + i % 2)], "k_n": [1, 16 * (1 + i % 2)]}
        out.append(body)
    return out


def tracking(l: int, feedforward: str = "velocity") -> dict[str, Any]:
    return {
        "system": TRACKING | {"l": l, "feedforward": feedforward},
        "objective": RAMP_ERROR,
        "constraints": {"sigma_d": 0.2},
        "options": {"series": False},
    }


# the README's optimised feed-forward filter: the parabola's largest error with the step
# overshoot limited (a convex problem in (c1, c2) at each K scanned)
OPTIMISED_FILTER: dict[str, Any] = {
    "system": TRACKING | {"feedforward": "optimised"},
    "objective": {
        "name": "tracking_error",
        "reference": {"type": "parabola", "acceleration": 30},
        "measure": "max",
    },
    "constraints": {"sigma_d": 0.2, "overshoot_max": 20},
    "options": {"series": False, "max_wall_time": 30},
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


def slsqp(
    objective: Any, constraints: Any, x0: np.ndarray, bounds: list[tuple[float, float]]
) -> tuple[float, OptimizeResult]:
    """(time, result) of SciPy SLSQP with finite-difference gradients."""
    t = time.perf_counter()
    res = minimize(
        objective,
        x0,
        method="SLSQP",
        bounds=bounds,
        constraints=[{"type": "ineq", "fun": constraints}],
        options={"maxiter": 300, "ftol": 1e-12},
    )
    return time.perf_counter() - t, res


def tuner_starts(body: dict[str, Any]) -> list[tuple[float, float]]:
    """The (tau*alpha, beta) points the tuner starts its local solves from."""
    request = tuner.TuneRequest.model_validate(body)
    assert isinstance(request.system, DriveSystem)
    tuning = _DriveTuning(request, request.system)
    form = tuning.formulation(tuning.kind)
    points = tuning.starts(form)[0]
    return [tuple(float(v) for v in form.ab(form.initial_x(*p.ab))) for p in points]  # type: ignore[misc]


def slsqp_drive(
    body: dict[str, Any], starts: list[tuple[float, float]] | None = None
) -> tuple[float, float, bool]:
    """(time, K_E, feasible by the exact check) of SLSQP on the same formulation: from the
    triple-pole start, or the best feasible end of runs from each of ``starts``."""
    system = DriveSystem.model_validate(body["system"])
    sc = drive.scaled(system)
    omega = body["objective"]["omega"] * system.tau
    eta = body["constraints"]["eta"] * system.tau + 1e-5
    M_d = body["constraints"]["M_d"]
    grid = np.logspace(-3, 3, 200)
    starts = starts or [drive.triple_pole_start(sc, (1e-9, -0.999999), (1e9, 1e9))]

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

    elapsed, ends = 0.0, []
    for a0, b0 in starts:
        # the tuner's box is far inside: exp(25) ~ 7e10
        t, res = slsqp(objective, constraints, np.log([a0, 1.0 + b0]), [(-25.0, 25.0)] * 2)
        elapsed += t
        c = loop(res.x)
        degree = -float(np.max(np.roots(c.den).real))
        M = peak_gain(c.num, c.den)[0] / abs(c.num[-1] / c.den[-1])
        feasible = bool(res.success) and degree > eta - 1e-5 and M <= M_d * (1 + 1e-6)
        ends.append((not feasible, math.exp(float(res.fun))))
    infeasible, value = min(ends)  # the best feasible end, if any
    return elapsed, value, not infeasible


PLAIN_POINTS = 300


def plain_ipopt_drive(body: dict[str, Any]) -> tuple[float, float, bool]:
    """(time, K_E, feasible by the exact check) of one IPOPT solve of the tuner's own NLP
    with M on a fixed grid of 300 frequencies over the tuner's M band, from the triple-pole
    start: the plain solve, without the exchange, the multi-start and the verification."""
    request = tuner.TuneRequest.model_validate(body)
    assert isinstance(request.system, DriveSystem)
    tuning = _DriveTuning(request, request.system)
    form = tuning.formulation(tuning.kind)
    band = form.m_grid()
    sizes = (PLAIN_POINTS, 0, 0)
    grid = [float(w) for w in np.geomspace(band[0], band[-1], PLAIN_POINTS)]
    x0 = form.initial_x(*drive.triple_pole_start(tuning.sc, tuning.lo, tuning.hi))
    args = (form.key(sizes), partial(form.build, sizes), x0, form.params((grid, [], [])))
    solve(*args, *form.x_bounds(0))  # builds the NLP the first time: the timed solve is warm
    t = time.perf_counter()
    x, stats = solve(*args, *form.x_bounds(0))
    elapsed = time.perf_counter() - t
    evaluation = form.evaluate(x[:2])
    feasible = bool(stats.get("success")) and tuning.meets_constraints(evaluation)
    return elapsed, math.exp(evaluation.objective), feasible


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


def six_starts(body: dict[str, Any]) -> dict[str, Any]:
    """The request with its 6 starts asked for: every one is solved (the strategy before
    issue 17, which the default now shortens when the scan shows the rest cannot win)."""
    return body | {"options": body["options"] | {"starts": 6}}


def baselines(bodies: list[dict[str, Any]]) -> dict[str, Any]:
    plain_ipopt_drive(bodies[0])  # builds the plain NLP
    rows = []
    for body in bodies:
        t_ours, ours = timed_tune(body)
        t_six, six = timed_tune(six_starts(body))
        if ours.status != "optimal" or ours.objective is None or six.objective is None:
            continue
        ke = ours.objective.value
        assert ke is not None and six.objective.value is not None
        t_plain, ke_plain, plain_feasible = plain_ipopt_drive(body)
        t_slsqp, ke_slsqp, feasible = slsqp_drive(body)
        t_multi, ke_multi, multi_feasible = slsqp_drive(body, tuner_starts(body))
        t_grid, ke_grid = grid_drive(body)
        rows.append(
            {
                "tuner_s": t_ours,
                "tuner_optimisation_s": t_ours - ours.solver.verify_time,
                "six_starts_s": t_six,
                "six_starts_optimisation_s": t_six - six.solver.verify_time,
                "six_over_tuner_K_E": six.objective.value / ke,
                "plain_s": t_plain,
                "plain_over_tuner_K_E": ke_plain / ke if plain_feasible else None,
                "slsqp_s": t_slsqp,
                "grid_s": t_grid,
                "slsqp_over_tuner_K_E": ke_slsqp / ke if feasible else None,
                "grid_over_tuner_K_E": ke_grid / ke,
                "slsqp_feasible": feasible,
                "multistart_s": t_multi,
                "multistart_over_tuner_K_E": ke_multi / ke if multi_feasible else None,
            }
        )
    ok = [r for r in rows if r["slsqp_over_tuner_K_E"] is not None]
    multi = [r for r in rows if r["multistart_over_tuner_K_E"] is not None]
    plain = [r for r in rows if r["plain_over_tuner_K_E"] is not None]

    def median(key: str) -> float:
        return statistics.median(r[key] for r in rows)

    return {
        "problems": len(rows),
        "tuner_median_s": median("tuner_s"),
        "tuner_optimisation_median_s": median("tuner_optimisation_s"),
        # the same tunes with all 6 starts solved, interleaved with the default ones
        "six_starts_median_s": median("six_starts_s"),
        "six_starts_optimisation_median_s": median("six_starts_optimisation_s"),
        "six_starts_time_ratio_median": statistics.median(
            r["six_starts_s"] / r["tuner_s"] for r in rows
        ),
        "six_starts_optimisation_ratio_median": statistics.median(
            r["six_starts_optimisation_s"] / r["tuner_optimisation_s"] for r in rows
        ),
        "six_over_tuner_K_E_min": min(r["six_over_tuner_K_E"] for r in rows),
        "six_over_tuner_K_E_max": max(r["six_over_tuner_K_E"] for r in rows),
        # one IPOPT solve with M on 300 fixed frequencies: tuner / plain
        "plain_median_s": median("plain_s"),
        "tuner_over_plain_time_median": statistics.median(
            r["tuner_s"] / r["plain_s"] for r in rows
        ),
        "tuner_optimisation_over_plain_time_median": statistics.median(
            r["tuner_optimisation_s"] / r["plain_s"] for r in rows
        ),
        "plain_feasible": len(plain),
        "plain_K_E_ratio_min": min((r["plain_over_tuner_K_E"] for r in plain), default=None),
        "plain_K_E_ratio_median": statistics.median(r["plain_over_tuner_K_E"] for r in plain)
        if plain
        else None,
        "slsqp_median_s": median("slsqp_s"),
        "grid_median_s": median("grid_s"),
        "slsqp_time_ratio_median": statistics.median(r["slsqp_s"] / r["tuner_s"] for r in rows),
        "grid_time_ratio_median": statistics.median(r["grid_s"] / r["tuner_s"] for r in rows),
        "slsqp_feasible": len(ok),
        "slsqp_K_E_ratio_min": min((r["slsqp_over_tuner_K_E"] for r in ok), default=None),
        "slsqp_K_E_ratio_median": statistics.median(r["slsqp_over_tuner_K_E"] for r in ok)
        if ok
        else None,
        "grid_K_E_ratio_min": min(r["grid_over_tuner_K_E"] for r in rows),
        # SLSQP from each of the tuner's own starts: the same global strategy, equal work
        "multistart_time_ratio_median": statistics.median(
            r["multistart_s"] / r["tuner_s"] for r in rows
        ),
        # ... against the tuner's optimisation alone (SLSQP verifies nothing)
        "multistart_over_optimisation_time_median": statistics.median(
            r["multistart_s"] / r["tuner_optimisation_s"] for r in rows
        ),
        "multistart_feasible": len(multi),
        "multistart_K_E_ratio_min": min(
            (r["multistart_over_tuner_K_E"] for r in multi), default=None
        ),
        "multistart_K_E_ratio_median": statistics.median(
            r["multistart_over_tuner_K_E"] for r in multi
        )
        if multi
        else None,
    }


def slsqp_unstable(body: dict[str, Any]) -> tuple[float, float, bool]:
    """(time, ISE, feasible) of SLSQP on the unstable object's formulation: log-gains in the
    box, the exact ISE (Lyapunov), Liénard–Chipart rows for eta, M on 200 fixed frequencies;
    from the article's design, the tuner's first start."""
    request = tuner.TuneRequest.model_validate(body)
    system = request.system
    assert isinstance(system, UnstableObjectSystem)
    obj = u.object_of(system)
    box = unstable_tuning.default_bounds(system, dict(request.bounds))
    _, start = unstable_tuning._paper(obj, system, request, box)
    names = list(start)
    eta, M_d = request.constraints.eta, request.constraints.M_d
    grid = np.logspace(-3, 3, 200) / system.a0 ** (1.0 / 3.0)
    limits = u.Limits(
        lo={n: b[0] for n, b in box.items()}, hi={n: b[1] for n, b in box.items()}, M_d=M_d, eta=eta
    )

    def gains(x: np.ndarray) -> dict[str, float]:
        return {n: math.exp(v) for n, v in zip(names, x, strict=True)}

    def objective(x: np.ndarray) -> float:
        value = float(u.ise(u.loop_of(obj, gains(x))))
        return math.log(value) if value > 0 else 50.0

    def constraints(x: np.ndarray) -> np.ndarray:
        loop = u.loop_of(obj, gains(x))
        rows = [float(v) for v in lienard_chipart(poly_shift(loop.den, eta))]
        w0 = abs(loop.num[-1] / loop.den[-1])
        s = 1j * grid
        gain = np.abs(np.polyval(loop.num, s) / np.polyval(loop.den, s)) / w0
        return np.concatenate([np.sign(rows) * np.log1p(np.abs(rows)), M_d - gain])

    bounds = [(math.log(max(box[n][0], 1e-12 * box[n][1])), math.log(box[n][1])) for n in names]
    elapsed, res = slsqp(objective, constraints, np.log([start[n] for n in names]), bounds)
    design = u.evaluate(obj, gains(res.x))
    return elapsed, design.ise, limits.met_by(design)


def slsqp_tracking(body: dict[str, Any]) -> tuple[float, float, bool]:
    """(time, objective, feasible) of SLSQP over K on the tracking formulation (the same
    simulated error and exact M as the tuner's), from the article's K of eq. 15."""
    request = tuner.TuneRequest.model_validate(body)
    system = request.system
    assert isinstance(system, DigitalTrackingSystem)
    plant = tracking_tuning.plant_of(system)
    K_cr, _ = tr.critical_gain(plant)
    search = tracking_tuning._Search(request, system, plant)
    K0 = tr.paper_values(plant, m_d_of(request.constraints))["K_max_eq15"]
    elapsed, res = slsqp(
        lambda x: search.objective(float(x[0])),
        lambda x: np.array([-search.violation(float(x[0]))]),
        np.array([K0]),
        [(1e-6 * K_cr, K_cr * (1 - 1e-9))],
    )
    K = float(res.x[0])
    return elapsed, search.objective(K), search.violation(K) <= 1e-9


def system_baseline(
    bodies: list[dict[str, Any]], baseline: Any, objective_name: str
) -> dict[str, Any]:
    """The tuner (optimisation only, and with verification) against SLSQP, same problems."""
    rows = []
    for body in bodies:
        t_ours, ours = timed_tune(body)
        if ours.status != "optimal" or ours.objective is None or ours.objective.value is None:
            continue
        t_slsqp, value, feasible = baseline(body)
        rows.append(
            {
                "tuner_s": t_ours,
                "tuner_optimisation_s": ours.solver.solve_time,
                "slsqp_s": t_slsqp,
                "ratio": value / ours.objective.value if feasible else None,
            }
        )
    ok = [r["ratio"] for r in rows if r["ratio"] is not None]
    return {
        "objective": objective_name,
        "problems": len(rows),
        "tuner_median_s": statistics.median(r["tuner_s"] for r in rows),
        "tuner_optimisation_median_s": statistics.median(r["tuner_optimisation_s"] for r in rows),
        "slsqp_median_s": statistics.median(r["slsqp_s"] for r in rows),
        "slsqp_time_ratio_median": statistics.median(r["slsqp_s"] / r["tuner_s"] for r in rows),
        "slsqp_feasible": len(ok),
        "slsqp_objective_ratio_min": min(ok, default=None),
        "slsqp_objective_ratio_median": statistics.median(ok) if ok else None,
    }


class _FixedBand(DriveFormulation):
    """The band objective on a fixed grid of frequencies (the exchange still adds any
    frequency where the grid misses the worst K_E)."""

    points = 10

    def initial_sets(self, x0: np.ndarray) -> tuple[list[float], ...]:
        m, _, tracked = super().initial_sets(x0)
        return (m, [float(w) for w in np.geomspace(self.w_lo, self.w_hi, self.points)], tracked)


def band_scaling(body: dict[str, Any]) -> dict[str, float]:
    """Warm solve time of the drive's band objective with 10 ... 1000 fixed frequencies,
    against the exchange (which starts from the band's two ends)."""
    request = tuner.TuneRequest.model_validate(body)
    system = request.system
    assert isinstance(system, DriveSystem)
    sc = drive.scaled(system)
    box = drive.default_bounds(system)
    lo, hi = sc.gains_to_x(box["k"][0], box["k1"][0]), sc.gains_to_x(box["k"][1], box["k1"][1])
    args = ("efficiency_band", request.constraints.eta, request.constraints.M_d, lo, hi)
    omega = (body["objective"]["omega_lo"], body["objective"]["omega_hi"])
    out = {}
    for points in (0, 10, 30, 100, 300, 1000):
        form = DriveFormulation(sc, *args, omega)
        if points:
            form = _FixedBand(sc, *args, omega)
            form.points = points
        x0 = form.initial_x(*drive.triple_pole_start(sc, lo, hi))
        exchange(form, x0, time.monotonic() + 60)  # builds the NLPs of this size
        t = time.perf_counter()
        exchange(form, x0, time.monotonic() + 60)
        out["exchange" if points == 0 else str(points)] = time.perf_counter() - t
    return out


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
        # the suite's load test, heavier: concurrent clients on tune, analyze and jobs
        out["load_16_clients"] = run_load(url, clients=16, rounds=3)
    return out


def _health_probe(url: str, done: threading.Event, times: list[float]) -> None:
    with httpx.Client(base_url=url, timeout=10) as c:
        while not done.is_set():
            t = time.perf_counter()
            c.get("/v1/health")
            times.append(time.perf_counter() - t)
            time.sleep(0.02)


def concurrency(bodies: list[dict[str, Any]]) -> dict[str, Any]:
    """POST /v1/tune throughput of one client and of two at once, each sending the same
    problems in turn, with the synchronous requests in the server's threads (the baseline:
    the design before issue 17) and in its worker processes (one per core), and /v1/health
    meanwhile."""
    from api.app import create_app
    from api.settings import Settings
    from tests.api.servers import serving

    out: dict[str, Any] = {}
    for name, processes in (("threads", 0), ("processes", None)):
        settings = Settings(sync_workers=processes)
        with (
            tempfile.TemporaryDirectory() as d,
            serving(create_app(Path(d), workers=0, settings=settings)) as url,
        ):

            def client(_: int) -> None:
                with httpx.Client(base_url=url, timeout=120) as c:
                    for body in bodies:
                        assert c.post("/v1/tune", json=body).status_code == 200

            # warm: every process has built its NLPs (which process gets a request is the
            # pool's choice, so the problems go round three times)
            for _ in range(3):
                with ThreadPoolExecutor(2) as pool:
                    list(pool.map(client, range(2)))
            rates: dict[int, list[float]] = {1: [], 2: []}
            health: dict[int, list[float]] = {1: [], 2: []}
            # one pass takes a second or two: the passes alternate, and the medians count
            for _, clients in itertools.product(range(CONCURRENCY_PASSES), (1, 2)):
                done = threading.Event()
                with ThreadPoolExecutor(clients + 1) as pool:
                    prober = pool.submit(_health_probe, url, done, health[clients])
                    t0 = time.perf_counter()
                    list(pool.map(client, range(clients)))
                    elapsed = time.perf_counter() - t0
                    done.set()
                    prober.result()
                rates[clients].append(clients * len(bodies) / elapsed)
            for clients in (1, 2):
                out[f"{name}_{clients}_clients"] = {
                    "tunes_per_s": statistics.median(rates[clients]),
                    "passes_tunes_per_s": rates[clients],
                    "health_p99_s": percentile(health[clients], 99),
                }
        out[f"{name}_ratio_2_to_1"] = (
            out[f"{name}_2_clients"]["tunes_per_s"] / out[f"{name}_1_clients"]["tunes_per_s"]
        )
    return out


# the README's Dask set-up: its workers keep freed memory as tuner's own processes do
DASK_WORKER_ENV = {
    "MALLOC_TRIM_THRESHOLD_": heap.TRIM_THRESHOLD,
    "MALLOC_MMAP_THRESHOLD_": heap.MMAP_THRESHOLD,
}


def throughput(bodies: list[dict[str, Any]], dask: bool) -> dict[str, float]:
    from api.app import create_app
    from tests.api.servers import serving

    def finish(url: str, requests: list[dict[str, Any]]) -> None:
        job = httpx.post(f"{url}/v1/jobs", json={"requests": requests}, timeout=60).json()
        while httpx.get(f"{url}/v1/jobs/{job['id']}").json()["state"] != "done":
            time.sleep(0.05)

    def run(app_factory: Any) -> float:
        with tempfile.TemporaryDirectory() as d, serving(app_factory(Path(d))) as url:
            finish(url, bodies)  # workers started and their solver caches warm
            rates = []
            for _ in range(THROUGHPUT_PASSES):  # a pass takes seconds: the median counts
                t = time.perf_counter()
                finish(url, bodies)
                rates.append(len(bodies) / (time.perf_counter() - t))
            return statistics.median(rates)

    out = {"local_workers_per_s": run(lambda d: create_app(d, workers=2))}
    if dask:
        from dask import config as dask_config
        from distributed import LocalCluster

        # the README's Dask set-up: the workers keep freed memory as tuner's own processes
        # do (tuner.heap), over the nanny's 64 KB trim threshold. The nanny also writes its
        # variables into this process's environment, where the later passes' workers would
        # inherit them: restored after.
        nanny = "distributed.nanny.pre-spawn-environ"
        settings = {f"{nanny}.{k}": v for k, v in DASK_WORKER_ENV.items()}
        with (
            mock.patch.dict(os.environ),
            dask_config.set(settings),
            LocalCluster(n_workers=2, threads_per_worker=1, processes=True) as cluster,
        ):
            out["dask_per_s"] = run(lambda d: create_app(d, dask=cluster.scheduler_address))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer problems")
    parser.add_argument("--drive", action="store_true", help="only the drive's parts")
    args = parser.parse_args()
    n = 8 if args.quick else 20
    rng = random.Random(5)
    drives = [random_drive(rng) for _ in range(n)]
    small = [b | {"options": {"series": False, "verify": False, "starts": 1}} for b in drives]
    results: dict[str, Any] = {"machine": {"python": sys.version.split()[0], "cpus": 2}}
    one_start = [b | {"options": {"series": False, "starts": 1}} for b in drives]
    if args.drive:
        results["latency"] = {
            "drive": latency(drives),
            "drive_six_starts": latency([six_starts(b) for b in drives]),
            "drive_one_start": latency(one_start),
        }
        results["drive_baselines"] = baselines(drives)
        results["throughput"] = throughput(small * (5 if args.quick else 10), dask=False)
        results["throughput_default_options"] = throughput(drives * 2, dask=False)
        DRIVE_OUT.write_text(json.dumps(results, indent=2) + "\n")
        print(json.dumps(results, indent=2))
        return
    results["latency"] = {
        "drive": latency(drives),
        "drive_one_start": latency(one_start),
        "unstable_object": latency([UNSTABLE] * max(3, n // 4)),
        "digital_tracking_l30": latency([tracking(30)] * max(3, n // 4)),
        "optimised_filter": latency([OPTIMISED_FILTER] * 3),
    }
    results["cold_s"] = {
        "drive": cold(drives[0]),
        "unstable_object": cold(UNSTABLE),
        "digital_tracking": cold(tracking(30)),
    }
    results["drive_baselines"] = baselines(drives)
    results["unstable_baselines"] = system_baseline(
        unstable_problems(n // 4), slsqp_unstable, "ise"
    )
    results["tracking_baselines"] = system_baseline(
        [tracking(l) for l in (10, 30)], slsqp_tracking, "max error, ramp"
    )
    band = random_drive(rng)
    omega = band["objective"]["omega"]
    band["objective"] = {"name": "efficiency_band", "omega_lo": omega / 5, "omega_hi": omega}
    results["band_scaling_s"] = band_scaling(band)
    results["tracking_scaling_s"] = {  # warm: the median of three after a first run
        str(l): latency([tracking(l)] * 3)["median_s"] for l in (10, 30, 100, 300)
    }
    results["http"] = http(drives[: max(8, n // 2)], workers=2)
    results["concurrency"] = concurrency(drives)
    results["throughput"] = throughput(small * (5 if args.quick else 10), dask=True)
    results["throughput_default_options"] = throughput(drives * 2, dask=False)
    OUT.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
