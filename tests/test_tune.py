"""Tuning the drive: independent checks of every optimum, global optimality, infeasibility."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

import tuner
from tests import independent as ref
from tuner.systems.drive.loop import default_bounds


def request(**kw: Any) -> tuner.TuneRequest:
    system = {"type": "drive", "tau": 0.05, "tau_m": 0.2, "r_over_s": 1.0} | kw.pop("system", {})
    body = {
        "system": system,
        "objective": kw.pop("objective", {"name": "efficiency", "omega": 10.0}),
        "constraints": kw.pop("constraints", {"M_d": 1.3, "eta": 1.0}),
    } | kw
    return tuner.TuneRequest.model_validate(body)


def check_optimal(req: tuner.TuneRequest, result: tuner.TuneResult) -> None:
    """Every constraint by an independent computation, and the claimed K_E."""
    assert result.status == "optimal", result.message
    assert result.success and result.gains is not None and result.objective is not None
    s, c = req.system, req.constraints
    alpha, beta = s.r_over_s * result.gains["k"], s.r_over_s * result.gains["k1"]
    assert ref.degree(s.tau, s.tau_m, s.tau_p, alpha, beta) > c.eta
    assert ref.dense_M(s.tau, s.tau_m, s.tau_p, alpha, beta) <= c.M_d * (1 + 1e-3)
    omega = result.objective.omega
    assert omega is not None
    ke = ref.efficiency_lag(s.tau, s.tau_m, s.tau_p, alpha, beta, omega)
    assert_allclose(result.objective.value, ke, rtol=1e-9)
    assert result.verification is not None and result.verification.passed
    simulated = result.verification.efficiency
    assert simulated is not None and abs(simulated - ke) <= 1e-2 * ke


def test_reference_drive() -> None:
    req = request()
    result = tuner.tune(req)
    check_optimal(req, result)
    active = {c.name for c in result.constraints if c.active}
    assert "oscillation index M" in active  # K_E falls with the gains: the optimum sits on M
    assert result.solver.starts_agreed >= 1


# A handful of drives, the service against a brute-force grid of (k, k1)
CASES = [
    dict(system={"tau": 0.05, "tau_m": 0.2}, omega=10.0, M_d=1.3, eta=1.0),
    dict(system={"tau": 0.01, "tau_m": 0.5, "r_over_s": 3.0}, omega=30.0, M_d=1.2, eta=0.5),
    dict(system={"tau": 0.1, "tau_m": 0.05, "tau_p": 0.002}, omega=5.0, M_d=1.5, eta=2.0),
    dict(
        system={"tau": 0.02, "tau_m": 1.0, "r_over_s": 0.3, "tau_p": 0.002},
        omega=2.0,
        M_d=1.2,
        eta=3.0,
    ),
]


@pytest.mark.parametrize("case", CASES)
def test_global_optimum_against_brute_force(case: dict[str, Any]) -> None:
    req = request(
        system=case["system"],
        objective={"name": "efficiency", "omega": case["omega"]},
        constraints={"M_d": case["M_d"], "eta": case["eta"]},
        bounds={"k": [0, 2000], "k1": [-0.99 / case["system"].get("r_over_s", 1.0), 100]},
    )
    result = tuner.tune(req)
    check_optimal(req, result)
    s = req.system
    best, _ = ref.brute_force(
        s.tau,
        s.tau_m,
        s.tau_p,
        s.r_over_s,
        case["omega"],
        case["M_d"],
        case["eta"],
        tuple(req.bounds["k"]),
        tuple(req.bounds["k1"]),
    )
    assert result.objective is not None and result.objective.value is not None
    assert result.objective.value <= best * (1 + 1e-3)


def test_band_objective_is_the_worst_case_over_the_band() -> None:
    req = request(objective={"name": "efficiency_band", "omega_lo": 2.0, "omega_hi": 20.0})
    result = tuner.tune(req)
    check_optimal(req, result)
    assert result.gains is not None and result.objective is not None
    alpha, beta = result.gains["k"], result.gains["k1"]
    w = np.geomspace(2.0, 20.0, 20001)
    worst = max(ref.efficiency_lag(0.05, 0.2, 0.0, alpha, beta, float(x)) for x in w[::20])
    assert result.objective.value >= worst * (1 - 1e-9)
    assert_allclose(result.objective.value, worst, rtol=1e-4)


def test_band_optimum_against_brute_force() -> None:
    req = request(
        system={"tau": 0.02, "tau_m": 0.3, "r_over_s": 2.0, "tau_p": 0.002},
        objective={"name": "efficiency_band", "omega_lo": 1.0, "omega_hi": 30.0},
        constraints={"M_d": 1.25, "eta": 2.0},
        bounds={"k": [0, 500], "k1": [-0.49, 50]},
    )
    result = tuner.tune(req)
    check_optimal(req, result)
    best, _ = ref.brute_force(
        0.02, 0.3, 0.002, 2.0, 0.0, 1.25, 2.0, (0, 500), (-0.49, 50), n=60, band=(1.0, 30.0)
    )
    assert result.objective is not None and result.objective.value is not None
    assert result.objective.value <= best * (1 + 1e-3)


# Random band drives (one of a stress of 150 random drives, 2026-12-25; case 21 of
# bench.drive_optimality --band --seed 77): each start's first solves ended beside the
# optimum, and a re-solve with the band's worst frequency added, IPOPT from its default
# barrier, left for another local optimum, answered "optimal" (K_E 2.033 where 1.028
# exists; 1.0233 where 1.0104 does)
BAND_REGRESSIONS = [
    ((0.0672771, 0.0665717, 0.110554), (6.373252, 31.866261), 1.423584, 0.405460, 1.079),
    ((0.0202022, 0.3710005, 1.329586), (7.454354, 37.271768), 1.237138, 0.515570, 1.0107),
]


@pytest.mark.parametrize(("drive", "band", "M_d", "eta", "grid"), BAND_REGRESSIONS)
def test_band_exchange_keeps_to_the_optimum_nearby(
    drive: tuple[float, float, float],
    band: tuple[float, float],
    M_d: float,
    eta: float,
    grid: float,
) -> None:
    tau, tau_m, r_over_s = drive
    req = request(
        system={"tau": tau, "tau_m": tau_m, "r_over_s": r_over_s, "tau_p": 0.002},
        objective={"name": "efficiency_band", "omega_lo": band[0], "omega_hi": band[1]},
        constraints={"M_d": M_d, "eta": eta},
    )
    result = tuner.tune(req)
    check_optimal(req, result)
    box = default_bounds(req.system)
    best, _ = ref.brute_force(
        tau, tau_m, 0.002, r_over_s, 0.0, M_d, eta, box["k"], box["k1"], n=60, band=band
    )
    assert best == pytest.approx(grid, rel=2e-3)  # (the grid itself, as measured)
    assert result.objective is not None and result.objective.value is not None
    assert result.objective.value <= best * (1 + 1e-3)


def test_program_units() -> None:
    req = request(system={"a": 0.1, "i12": 4.0, "R3": 0.05})  # q_P0 = 8 rad
    result = tuner.tune(req)
    check_optimal(req, result)
    o = result.objective
    assert o is not None and o.value is not None and o.error_amplitude is not None
    assert o.error_amplitude_open_loop is not None and o.error_amplitude_program_units is not None
    assert_allclose(o.error_amplitude, o.value * o.error_amplitude_open_loop)
    assert_allclose(o.error_amplitude_program_units, o.error_amplitude * 0.05 / 4.0)
    w = 10.0  # eq. 14 with q_P0 = 8
    psi0 = (
        8
        * 0.2
        * w
        * math.sqrt(1 + (0.05 * w) ** 2)
        / math.sqrt((1 - 0.05 * 0.2 * w**2) ** 2 + (0.2 * w) ** 2)
    )
    assert_allclose(o.error_amplitude_open_loop, psi0)


def test_unreachable_stability_degree_is_infeasible() -> None:
    # the three poles sum to -1/tau: no gains give them all Re <= -1/(3 tau) = -1.67
    result = tuner.tune(
        request(system={"tau": 0.2, "tau_m": 0.5}, constraints={"M_d": 1.3, "eta": 5.0})
    )
    assert result.status == "infeasible"
    assert "stability degree" in result.message
    assert result.gains is not None  # the best compromise: the largest degree there is
    assert "mean of the poles at -1.66667" in result.message
    assert result.constraints[0].name == "stability degree"
    assert 1.6 < (result.constraints[0].value or 0) < 1.66667


def test_M_d_below_one_is_infeasible() -> None:
    result = tuner.tune(request(constraints={"M_d": 0.9, "eta": 0.0}))
    assert result.status == "infeasible"
    assert "M <= M_d" in result.message and "|Φ(0)| = 1" in result.message


def test_bounds_without_a_stable_point_are_infeasible() -> None:
    result = tuner.tune(request(bounds={"k": [-10, -1], "k1": [0, 5]}))
    assert result.status == "infeasible"
    assert "stable" in result.message
    best, _ = ref.brute_force(0.05, 0.2, 0.0, 1.0, 10.0, 1.3, 1.0, (-10, -1), (0, 5), n=40, zooms=0)
    assert best == math.inf


drives = st.fixed_dictionaries(
    {
        "tau": st.floats(0.005, 0.2),
        "tau_m": st.floats(0.02, 1.0),
        "r_over_s": st.floats(0.1, 10.0),
        "tau_p": st.sampled_from([0.0, 0.002]),
    }
)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(drives, st.floats(1.0, 50.0), st.floats(1.1, 1.6), st.floats(0.0, 5.0))
def test_random_drives(system: dict[str, float], omega: float, M_d: float, eta: float) -> None:
    req = request(
        system=system,
        objective={"name": "efficiency", "omega": omega},
        constraints={"M_d": M_d, "eta": eta},
    )
    result = tuner.tune(req)
    assert result.status in ("optimal", "infeasible"), result.message
    if result.status == "optimal":
        check_optimal(req, result)
    else:  # no grid point of the default box may meet the constraints
        s = req.system
        bounds = default_bounds(s)
        best, where = ref.brute_force(
            s.tau,
            s.tau_m,
            s.tau_p,
            s.r_over_s,
            omega,
            M_d,
            eta,
            bounds["k"],
            bounds["k1"],
            n=60,
            zooms=0,
        )
        assert best == math.inf, f"feasible point {where} missed: {result.message}"


def test_unattainable_M_agrees_with_brute_force() -> None:
    # with eta = 3 1/s this drive cannot get M below ~1.12: both the service and a grid say so
    req = request(
        system={"tau": 0.02, "tau_m": 1.0, "r_over_s": 0.3, "tau_p": 0.002},
        objective={"name": "efficiency", "omega": 2.0},
        constraints={"M_d": 1.1, "eta": 3.0},
        bounds={"k": [0, 2000], "k1": [-3.3, 100]},
    )
    result = tuner.tune(req)
    assert result.status == "infeasible" and "M <= M_d" in result.message
    best, _ = ref.brute_force(0.02, 1.0, 0.002, 0.3, 2.0, 1.1, 3.0, (0, 2000), (-3.3, 100))
    assert best == math.inf


@pytest.mark.parametrize("M_d", [2.5, 5.0, 10.0])
def test_sharp_resonances_are_held_at_their_peak(M_d: float) -> None:
    # a large M_d allows lightly damped poles, whose narrow peak slips between any fixed
    # frequencies: the tracked-peak constraints must still hold M to M_d
    req = request(
        system={"tau": 0.0108, "tau_m": 0.149, "r_over_s": 0.531},
        objective={"name": "efficiency", "omega": 3.78},
        constraints={"M_d": M_d, "eta": 1.85},
    )
    result = tuner.tune(req)
    check_optimal(req, result)
    m = next(c for c in result.constraints if c.name == "oscillation index M")
    assert m.active


def test_nlps_are_built_once_and_reused() -> None:
    req = request(system={"tau": 0.03, "tau_m": 0.4})
    tuner.tune(req)
    built = tuner.solver.nlp_cache_size()
    other = request(
        system={"tau": 0.07, "tau_m": 0.1, "r_over_s": 4.0}, constraints={"M_d": 1.25, "eta": 0.5}
    )
    for r in (req, req, other):
        assert tuner.tune(r).status == "optimal"
    # new numbers are new parameters, not new NLPs (the exchange may need a new set size)
    assert tuner.solver.nlp_cache_size() <= built + 2


# Random drives (bench.run's random_drive, seeds 5 and 31): on the first two, the default
# starts stop early; on the fourth and fifth the scan rates every start about as well as the
# first end, and all are solved. The third is the README's batch drive, whose better basin
# only starts rated ~5x worse on the first scan reached (the default ended 0.48 % worse at a
# gap of 2x); on the sixth the first scan's grid stepped over the part of a thin feasible
# band where the optimum lies, and the default ended 1.78x worse than the grid (K_E 0.929).
DEFAULT_STARTS_CASES = [
    (dict(tau=0.005565, tau_m=0.1236, r_over_s=7.704), 12.66, 1.55, 0.2264, True),
    (dict(tau=0.01603, tau_m=0.1314, r_over_s=2.566), 1.25, 1.588, 0.04573, True),
    (dict(tau=0.02, tau_m=0.2, r_over_s=1.0), 5.0, 1.5, 0.0, True),
    (dict(tau=0.04976, tau_m=0.3642, r_over_s=3.894), 39.92, 1.47, 1.845, False),
    (dict(tau=0.07433, tau_m=0.8217, r_over_s=1.823), 21.82, 1.153, 0.8691, False),
    (dict(tau=0.01641, tau_m=0.09166, r_over_s=0.6855), 40.23, 1.442, 1.678, True),
]


@pytest.mark.parametrize(("system", "omega", "M_d", "eta", "stops_early"), DEFAULT_STARTS_CASES)
def test_default_starts_find_the_brute_force_optimum(
    system: dict[str, float], omega: float, M_d: float, eta: float, stops_early: bool
) -> None:
    """The default start strategy (it stops early where the scan shows the other starts
    cannot win) reaches the optimum of all six starts and of the brute-force grid."""
    kw: dict[str, Any] = dict(
        system=system,
        objective={"name": "efficiency", "omega": omega},
        constraints={"M_d": M_d, "eta": eta},
    )
    req = request(**kw, options={"series": False})
    result = tuner.tune(req)
    check_optimal(req, result)
    assert (result.solver.starts < 6) == stops_early
    every = tuner.tune(request(**kw, options={"series": False, "verify": False, "starts": 6}))
    assert every.solver.starts == 6 and every.objective is not None
    assert result.objective is not None and result.objective.value is not None
    assert result.objective.value <= every.objective.value * (1 + 1e-6)
    s = req.system
    bounds = default_bounds(s)
    best, _ = ref.brute_force(
        s.tau, s.tau_m, s.tau_p, s.r_over_s, omega, M_d, eta, bounds["k"], bounds["k1"]
    )
    assert result.objective.value <= best * (1 + 1e-3)
