"""The optimality check: on closed-form problems, on every family's optima, and on perturbed
answers (which it must reject), and the three defects of the audit as regressions."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from pydantic import ValidationError

import tuner
from tests import independent as ref
from tests.examples import BEARING, TRACKING
from tuner.optimality import KKT_TOL, Piece, Problem, check_optimality
from tuner.systems.drive.loop import default_bounds as drive_bounds
from tuner.systems.drive.verification import Claims, drive_optimality
from tuner.systems.tracking import plant as tr
from tuner.systems.tracking.models import Reference
from tuner.systems.tracking.tuning import default_horizon, plant_of
from tuner.systems.tracking.verification import (
    TrackingClaims,
    tracking_loop,
    tracking_optimality,
    tracking_step,
)
from tuner.systems.unstable.loops import Object
from tuner.systems.unstable.tuning import default_bounds as unstable_bounds
from tuner.systems.unstable.verification import UnstableClaims, unstable_optimality

# --- the check itself, on problems with closed-form optima ------------------------------------


def quadratic(x0: list[float], box: float = 10.0) -> Problem:
    """min (x - 2)^2 + (y - 1)^2 subject to x + y <= 2: the optimum (1.5, 0.5) has the
    multiplier 1 = -dJ*/d(limit), J*(b) = (3 - b)^2 / 2."""
    x = np.array(x0)

    def f(v: np.ndarray) -> float:
        return float((v[0] - 2) ** 2 + (v[1] - 1) ** 2)

    line = Piece("x + y", lambda v: float(v[0] + v[1]), 2.0, True, 1.0, 1e-9)
    return Problem(
        names=("x", "y"),
        x=x,
        lower=np.full(2, -box),
        upper=np.full(2, box),
        sizes=np.ones(2),
        objective=f,
        pieces=(f,),
        constraints=(line,),
        admissible=lambda v: bool(v[0] + v[1] <= 2.0 + 1e-12),
    )


def test_the_constrained_optimum_passes_with_its_multiplier() -> None:
    check, report = check_optimality(quadratic([1.5, 0.5]), ["x + y"])
    assert check.passed and report.passed
    assert report.active == ["x + y"]
    assert_allclose(report.multipliers["x + y"], 1.0, rtol=1e-6)
    assert report.probe_improvement is not None and report.probe_improvement < 0


@pytest.mark.parametrize("point", [[1.0, 1.0], [0.5, 0.5], [1.9, 0.1]])
def test_other_points_fail(point: list[float]) -> None:
    """On the line but not at the optimum, and inside (no active constraint)."""
    check, report = check_optimality(quadratic(point))
    assert not check.passed and not report.passed


def test_the_largest_error_of_a_step_is_no_objective() -> None:
    """It is the step's height at t = 0 for every K (the output starts at rest)."""
    body = {
        "system": TRACKING | {"feedforward": "none"},
        "objective": {"name": "tracking_error", "reference": {"type": "step"}, "measure": "max"},
    }
    with pytest.raises(ValidationError, match="whatever K"):
        tuner.TuneRequest.model_validate(body)


def test_a_bound_is_a_constraint_too() -> None:
    """With the box x, y <= 0.2 the optimum is the corner (0.2, 0.2): J = 3.24 + 0.64."""
    check, report = check_optimality(quadratic([0.2, 0.2], box=0.2))
    assert check.passed, report.detail
    assert set(report.active) == {"x upper bound", "y upper bound"}
    # dJ/d(x_max) = 2 (x - 2) = -3.6 per unit of x: the multiplier 3.6
    assert_allclose(report.multipliers["x upper bound"], 3.6, rtol=1e-5)


def test_a_largest_of_objective_passes_at_its_kink() -> None:
    """min max(x - 1, 1 - x, y^2): the optimum (1, 0) is a kink of two pieces."""
    pieces = (lambda v: float(v[0] - 1), lambda v: float(1 - v[0]))

    def f(v: np.ndarray) -> float:
        return max(abs(v[0] - 1), float(v[1] ** 2)) + 1.0

    problem = Problem(
        names=("x", "y"),
        x=np.array([1.0, 0.0]),
        lower=np.full(2, -5.0),
        upper=np.full(2, 5.0),
        sizes=np.ones(2),
        objective=f,
        pieces=tuple(lambda v, p=p: p(v) + 1.0 + float(v[1] ** 2) for p in pieces),
        constraints=(),
        admissible=lambda v: True,
    )
    check, _ = check_optimality(problem)
    assert check.passed
    moved = replace(problem, x=np.array([1.2, 0.0]), pieces=pieces[:1])
    assert not check_optimality(moved)[0].passed


def kinked(x0: float) -> Problem:
    """min |x - 1 - 3e-5| + y^2 + 1: a kink 3e-5 from x0 = 1, far on the scale of a
    finite-difference step and within Goldstein's sampling radius."""

    def f(v: np.ndarray) -> float:
        return abs(float(v[0]) - 1 - 3e-5) + float(v[1] ** 2) + 1.0

    return Problem(
        names=("x", "y"),
        x=np.array([x0, 0.0]),
        lower=np.full(2, -5.0),
        upper=np.full(2, 5.0),
        sizes=np.ones(2),
        objective=f,
        pieces=(f,),
        constraints=(),
        admissible=lambda v: True,
    )


def test_a_kink_beside_the_gains_passes_goldstein_s_test_and_a_point_further_off_fails() -> None:
    """The gradient at x = 1 is (-1, 0), not 0; the gradients sampled 1e-4 either way along
    it are (-1, 0) and (1, 0) (to the forward differences' 1e-6), whose hull holds 0. At
    x = 1.01 they are all (1, 0)."""
    check, report = check_optimality(kinked(1.0))
    assert check.passed, report.detail
    assert report.kkt_residual is not None and report.kkt_residual < 2e-6
    assert "Goldstein" in report.detail
    assert not check_optimality(kinked(1.01))[0].passed


# --- the families' optima, and perturbed answers ----------------------------------------------


def drive_claims(req: tuner.TuneRequest, result: tuner.TuneResult) -> Claims:
    bounds = drive_bounds(req.system) | dict(req.bounds)
    assert result.objective is not None
    return Claims(
        efficiency=result.objective.value,
        omega=result.objective.omega,
        M=1.0,
        stability_degree=1.0,
        M_d=req.constraints.M_d,
        eta=req.constraints.eta,
        optimal_within=bounds,
        margin=2e-5 / req.system.tau if req.constraints.eta == 0 else 0.0,
    )


drives = st.fixed_dictionaries(
    {
        "tau": st.floats(0.005, 0.2),
        "tau_m": st.floats(0.02, 1.0),
        "r_over_s": st.floats(0.1, 10.0),
        "tau_p": st.sampled_from([0.0, 0.002]),
    }
)


@settings(
    max_examples=10,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(drives, st.floats(1.0, 50.0), st.floats(1.1, 1.6), st.floats(0.0, 5.0), st.floats(0.9, 0.99))
def test_drive_optima_pass_and_perturbed_answers_fail(
    system: dict[str, float], omega: float, M_d: float, eta: float, shrink: float
) -> None:
    req = tuner.TuneRequest.model_validate(
        {
            "system": {"type": "drive", **system},
            "objective": {"name": "efficiency", "omega": omega},
            "constraints": {"M_d": M_d, "eta": eta},
            "options": {"series": False},
        }
    )
    result = tuner.tune(req)
    assert result.status in ("optimal", "infeasible"), result.message
    if result.status != "optimal":
        return
    assert result.verification is not None and result.verification.optimality is not None
    assert result.verification.optimality.passed
    assert result.gains is not None
    claims = drive_claims(req, result)
    # less feedback: k and k1 + s/r shrunk together (the slow pole stays where it was); on a
    # flat optimum (K_E hardly depends on a tiny k) that may cost nothing, and then the moved
    # gains are as optimal as the tuned ones
    s_over_r = 1.0 / req.system.r_over_s
    moved = {
        "k": result.gains["k"] * shrink,
        "k1": (result.gains["k1"] + s_over_r) * shrink - s_over_r,
    }
    s = req.system
    worse = ref.efficiency_lag(
        s.tau, s.tau_m, s.tau_p, s.r_over_s * moved["k"], s.r_over_s * moved["k1"], omega
    )
    assume(worse > result.objective.value * (1 + 1e-6))  # type: ignore[union-attr]
    check, _ = drive_optimality(req.system, moved, claims)
    assert not check.passed, check.detail


def bearing(loops: int) -> dict[str, Any]:
    return BEARING | {"loops": loops}


@pytest.mark.parametrize(("loops", "name"), [(2, "ise"), (3, "ise"), (2, "itae")])
def test_unstable_optima_pass_and_perturbed_answers_fail(loops: int, name: str) -> None:
    req = tuner.TuneRequest.model_validate(
        {
            "system": bearing(loops),
            "objective": {"name": name},
            "constraints": {"M_d": 1.2, "eta": 100.0},
            "bounds": {"k_nd": [0, 32], "k_n": [0, 32]},
            "options": {"series": False},
        }
    )
    result = tuner.tune(req)
    assert result.status == "optimal", result.message
    v = result.verification
    assert v is not None and v.optimality is not None and v.optimality.passed
    assert result.gains is not None
    bounds = unstable_bounds(req.system, dict(req.bounds))
    claims = UnstableClaims(
        ise=1.0,
        M=1.0,
        stability_degree=1.0,
        static_gain=1.0,
        M_d=1.2,
        eta=100.0,
        objective=name,
        optimal_within=bounds,
    )
    obj = Object(5e-8, 1e-5, -0.005, 5e-6, 1e4)
    moved = result.gains | {"k_dif": result.gains["k_dif"] * 1.05}
    check, _ = unstable_optimality(obj, moved, claims)
    assert not check.passed, check.detail


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(*ref.LEVITATED, st.floats(0.05, 0.5))
def test_random_unstable_optima_pass_and_perturbed_answers_fail(
    m: float, k_x: float, L: float, R: float, k_oc: float, loops: int, degree: float
) -> None:
    a0 = m * L / (k_x * R)
    t0 = a0 ** (1 / 3)
    system = {
        "type": "unstable_object",
        "a0": a0,
        "a1": m / k_x,
        "a2": -L / R,
        "k_oy": 1 / k_x,
        "k_oc": k_oc,
        "loops": loops,
    }
    req = tuner.TuneRequest.model_validate(
        {
            "system": system,
            "objective": {"name": "ise"},
            "constraints": {"M_d": 1.3, "eta": degree / t0},
            "bounds": {"k_nd": [0.1, 32], "k_n": [0.1, 32]},
            "options": {"series": False},
        }
    )
    result = tuner.tune(req)
    if result.status != "optimal":  # a weakness of the unstable object's search of its own
        return
    v = result.verification
    assert v is not None and v.optimality is not None and v.optimality.passed
    assert result.gains is not None
    claims = UnstableClaims(
        ise=1.0,
        M=1.0,
        stability_degree=1.0,
        static_gain=1.0,
        M_d=1.3,
        eta=degree / t0,
        objective="ise",
        optimal_within=unstable_bounds(req.system, dict(req.bounds)),
    )
    obj = Object(a0, m / k_x, -L / R, 1 / k_x, k_oc)
    moved = result.gains | {"T_nd": result.gains["T_nd"] * 1.05}
    check, _ = unstable_optimality(obj, moved, claims)
    assert not check.passed, check.detail


TRACKING_CASES = [
    ("velocity", {"type": "ramp", "rate": 30.0}, "max", 1.21),
    ("none", {"type": "ramp", "rate": 30.0}, "ise", 1.3),
    ("acceleration", {"type": "parabola", "acceleration": 30.0}, "max", 6.5),
]


@pytest.mark.parametrize(("feedforward", "reference", "measure", "M_d"), TRACKING_CASES)
def test_tracking_optima_pass_and_perturbed_answers_fail(
    feedforward: str, reference: dict[str, Any], measure: str, M_d: float
) -> None:
    req = tuner.TuneRequest.model_validate(
        {
            "system": TRACKING | {"feedforward": feedforward},
            "objective": {"name": "tracking_error", "reference": reference, "measure": measure},
            "constraints": {"M_d": M_d},
            "options": {"series": False},
        }
    )
    result = tuner.tune(req)
    assert result.status == "optimal", result.message
    v = result.verification
    assert v is not None and v.optimality is not None and v.optimality.passed
    assert result.gains is not None
    plant = plant_of(req.system)
    K_cr, _ = tr.critical_gain(plant)
    claims = TrackingClaims(
        K_cr=K_cr,
        M=1.0,
        M_d=M_d,
        objective=1.0,
        reference=Reference.model_validate(reference),
        measure=measure,
        feedforward=feedforward,
        optimal_within={"K": (0.0, K_cr)},
    )
    K = 0.9 * result.gains["K"]
    horizon = default_horizon(req.system)
    filt = tr.feedforward(feedforward, plant, K)
    poles = tr.closed_loop_poles(plant, K)
    check, _ = tracking_optimality(plant, K, filt, claims, horizon, poles)
    assert not check.passed, check.detail


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.floats(0.005, 0.2),
    st.floats(0.005, 0.2),
    st.floats(0.005, 0.05),
    st.integers(0, 20),
    st.sampled_from(["none", "velocity", "acceleration"]),
    st.sampled_from(["ise", "max"]),
    st.sampled_from([{"type": "ramp", "rate": 2.0}, {"type": "parabola", "acceleration": 3.0}]),
    st.floats(1.1, 1.6),
)
def test_random_tracking_optima_pass_and_perturbed_answers_fail(
    T1: float,
    T2: float,
    T: float,
    l: int,
    feedforward: str,
    measure: str,
    reference: dict[str, Any],
    M_d: float,
) -> None:
    system = {"type": "digital_tracking", "T1": T1, "T2": T2, "T": T, "l": l}
    req = tuner.TuneRequest.model_validate(
        {
            "system": system | {"feedforward": feedforward},
            "objective": {"name": "tracking_error", "reference": reference, "measure": measure},
            "constraints": {"M_d": M_d},
            "options": {"series": False},
        }
    )
    result = tuner.tune(req)
    assert result.status in ("optimal", "infeasible"), result.message
    if result.status != "optimal":
        return
    v = result.verification
    assert v is not None and v.optimality is not None and v.optimality.passed
    assert result.gains is not None
    plant = plant_of(req.system)
    K_cr, _ = tr.critical_gain(plant)
    claims = TrackingClaims(
        K_cr=K_cr,
        M=1.0,
        M_d=M_d,
        objective=1.0,
        reference=Reference.model_validate(reference),
        measure=measure,
        feedforward=feedforward,
        optimal_within={"K": (0.0, K_cr)},
    )
    K = 0.9 * result.gains["K"]
    horizon = default_horizon(req.system)
    filt = tr.feedforward(feedforward, plant, K)
    check, _ = tracking_optimality(plant, K, filt, claims, horizon, tr.closed_loop_poles(plant, K))
    # an objective nearly flat in K (an ideal feed-forward leaves little to the loop) is as
    # good 10 % off: e.g. T1 = T2 = 0.125, l = 0, acceleration, ramp ISE 5.3e-6 worse, a
    # first-order gain of 1e-4 per unit, within KKT_TOL. Where the objective is a quadratic
    # in K, its relative slope at 0.9·K is about 18 times the relative loss: the check must
    # reject the gains where that slope is more than ten times KKT_TOL
    perturbed = tuner.analyze(
        req.model_dump(include={"system", "objective", "options"}) | {"gains": {"K": K}}
    )
    assert perturbed.objective is not None and result.objective is not None
    worse = perturbed.objective.value / result.objective.value - 1
    if worse > 10 * KKT_TOL / 18:
        assert not check.passed, check.detail


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.floats(-4.0, -3.0), st.floats(-1.0, 2.0), st.floats(-1.0, 1.0), st.floats(1.05, 1.6))
def test_small_eta_times_tau_is_met_not_exceeded(
    log_eta_tau: float, log_rho: float, log_omega: float, M_d: float
) -> None:
    """eta*tau from 1e-4 to 1e-3: an active stability degree is eta to 1e-4 (a double pole on
    the line sits ~sqrt of the solver's tolerance off it), not eta plus a margin of the
    order of 1e-5/tau, which would be 1 % to 10 % of eta here."""
    tau = 0.02
    eta = 10**log_eta_tau / tau
    tau_m = tau * 10**log_rho
    req = tuner.TuneRequest.model_validate(
        {
            "system": {"type": "drive", "tau": tau, "tau_m": tau_m, "r_over_s": 1.0},
            "objective": {"name": "efficiency", "omega": 10**log_omega / tau_m},
            "constraints": {"M_d": M_d, "eta": eta},
            "options": {"series": False},
        }
    )
    result = tuner.tune(req)
    assert result.status == "optimal", result.message
    degree = next(c for c in result.constraints if c.name == "stability degree")
    assert degree.value is not None and degree.value > eta
    if degree.active:
        assert degree.value <= eta * (1 + 1e-4)


# --- the audit's defects ----------------------------------------------------------------------

AUDIT_TRACKING: dict[str, Any] = {
    "system": {
        "type": "digital_tracking",
        "T1": 0.01346741936185483,
        "T2": 0.09524344198403967,
        "T": 0.006380332459080752,
        "l": 94,
        "feedforward": "none",
    },
    "objective": {
        "name": "tracking_error",
        "reference": {"type": "ramp", "rate": 23.24239682382635},
        "measure": "ise",
    },
    "constraints": {"M_d": 1.2820897724446492},
    "options": {"series": False},
}


def test_the_tracking_optimum_is_where_M_reaches_M_d() -> None:
    """The ISE falls with K over the admissible range, so the optimum is the K where M = M_d:
    located here on python-control's loop (a dense grid of the unit circle), not the tuner's."""
    req = tuner.TuneRequest.model_validate(AUDIT_TRACKING)
    result = tuner.tune(req)
    assert result.status == "optimal", result.message
    assert result.gains is not None and result.objective is not None
    plant = plant_of(req.system)
    M_d = req.constraints.M_d
    theta = np.linspace(1e-6, math.pi, 400_000)

    def M(K: float) -> float:
        return float(np.max(np.abs(tracking_loop(plant, K, (0.0, 0.0))(np.exp(1j * theta)))))

    lo, hi = 0.9, 1.1  # M(lo) < M_d < M(hi)
    assert M(lo) < M_d < M(hi)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if M(mid) <= M_d else (lo, mid)
    assert_allclose(result.gains["K"], lo, rtol=1e-6)
    horizon = default_horizon(req.system)
    ref_ramp = Reference(type="ramp", rate=23.24239682382635)

    def ise(K: float) -> float:
        t, r, y = tracking_step(plant, K, (0.0, 0.0), ref_ramp, horizon)
        return float(np.trapezoid((r - y) ** 2, t))

    assert_allclose(result.objective.value, ise(lo), rtol=1e-2)  # 20 against 25 steps a period
    assert ise(0.781226250782478) > 1.5 * ise(lo)  # the audit's wrong answer, 66 % worse
    assert "oscillation index M" in result.verification.optimality.active  # type: ignore[union-attr]


@pytest.mark.parametrize(
    "case",
    [  # eta*tau from 1.8e-4 to 2.6e-4, the stability degree active at the optimum
        {
            "tau": 0.0186199859,
            "tau_m": 0.5663528996,
            "omega": 2.2187084989,
            "M_d": 1.0651575123,
            "eta": 0.0137790663,
        },
        {
            "tau": 0.1121658671,
            "tau_m": 2.5772202951,
            "omega": 1.5616250957,
            "M_d": 1.1552281593,
            "eta": 0.0013859755,
        },
    ],
)
def test_a_small_eta_is_met_not_exceeded(case: dict[str, float]) -> None:
    """The degree is eta to a hair (no margin of 1e-5/tau on top), and K_E no worse than a
    brute force over the gains whose degree is eta or more."""
    req = tuner.TuneRequest.model_validate(
        {
            "system": {
                "type": "drive",
                "tau": case["tau"],
                "tau_m": case["tau_m"],
                "r_over_s": 1.0,
            },
            "objective": {"name": "efficiency", "omega": case["omega"]},
            "constraints": {"M_d": case["M_d"], "eta": case["eta"]},
            "options": {"series": False},
        }
    )
    result = tuner.tune(req)
    assert result.status == "optimal", result.message
    degree = next(c for c in result.constraints if c.name == "stability degree")
    assert degree.active and degree.value is not None
    assert case["eta"] <= degree.value <= case["eta"] * (1 + 1e-6)
    assert result.gains is not None and result.objective is not None
    k, k1 = result.gains["k"], result.gains["k1"]
    span = ((0.0, 3 * k), (-1.0, -1.0 + 3 * (1 + k1)))
    best, _ = ref.brute_force(
        case["tau"], case["tau_m"], 0.0, 1.0, case["omega"], case["M_d"], case["eta"], *span
    )
    assert result.objective.value <= best * (1 + 1e-9)


def test_an_unconverged_result_says_where_its_gains_come_from() -> None:
    """The three-loop bearing at eta = 0 (a solver weakness of its own): whatever the
    status, a message that names gains names the ones returned."""
    req = tuner.TuneRequest.model_validate(
        {
            "system": bearing(3),
            "objective": {"name": "ise"},
            "constraints": {"M_d": 1.2, "eta": 0.0},
            "bounds": {"k_nd": [0, 32], "k_n": [0, 32]},
            "options": {"series": False},
        }
    )
    result = tuner.tune(req)
    assert result.paper is not None and result.gains is not None
    if result.status == "optimal":
        return
    said_article = result.message.split("the gains are ")[1].startswith("the article's design:")
    assert said_article == (result.gains == result.paper.gains)
