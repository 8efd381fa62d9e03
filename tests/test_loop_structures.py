"""The loop family's other controller structures, each against an independent computation:
a fixed-order controller of degrees (1, 1) with integral action is the PI, one of (2, 2) the
PID with a tuned filter (the same controller in other coordinates); a lead-lag against a
brute force over (T, alpha) with k on the Ms boundary (the exact ISE of the delay-free loop
from a Lyapunov equation); a 2-DOF PID's set-point weights, the feedback gains held, against
scipy's minimisers on the exact ISE and on the exact IAE (partial fractions, split at the
error's zeros), and its feedback loop unchanged by them; analyses of given gains against the
exact ISE; bad requests refused with 422."""

from __future__ import annotations

import itertools
from typing import Any

import control as ct
import numpy as np
import pytest
from fastapi.testclient import TestClient
from numpy.testing import assert_allclose
from scipy.linalg import solve_continuous_lyapunov
from scipy.optimize import brentq, minimize, minimize_scalar
from scipy.signal import residue

import tuner
from api.app import app

FOPDT = {"num": [1.0], "den": [1.0, 1.0], "delay": 1.0}
LAG3 = [1.0, 3.0, 3.0, 1.0]  # (s + 1)^3
IE = {"objective": {"name": "ie"}}


def _tune(request: dict[str, Any], verify: bool = True) -> tuner.TuneResult:
    """A tune (the wall-time budget only guards: a shared machine is not to time out a
    test), verified optimal; ``verify`` False for a PID-family reference (tests/test_loop.py
    verifies those)."""
    options = {"max_wall_time": 60.0, "series": False, "verify": verify}
    result = tuner.tune(tuner.TuneRequest.model_validate(request | {"options": options}))
    assert result.status == "optimal", result.message
    if not verify:
        return result
    assert result.verification is not None and result.verification.passed
    assert result.verification.optimality is not None and result.verification.optimality.passed
    assert result.objective is not None and result.objective.value is not None
    return result


def _load_iae(controller: dict[str, Any]) -> dict[str, Any]:
    return {
        "system": {"type": "loop", "plant": FOPDT, "controller": controller},
        "objective": {"name": "iae", "input": "load"},
        "constraints": {"Ms": 1.4},
    }


def _value(result: tuner.TuneResult) -> float:
    assert result.objective is not None and result.objective.value is not None
    return result.objective.value


# --- fixed order: the PID family in other coordinates ------------------------------------


def test_fixed_order_1_1_with_integral_action_is_the_pi_optimum() -> None:
    # (n1·s + n0)/s = kp + ki/s: the same problem, so the same optimum
    fixed = _tune(_load_iae({"form": "fixed", "degrees": [1, 1], "integral": True}))
    pi = _tune(_load_iae({"form": "pi"}), verify=False)
    assert_allclose(_value(fixed), _value(pi), rtol=1e-6)
    assert_allclose([fixed.gains["n1"], fixed.gains["n0"]], [pi.gains["kp"], pi.gains["ki"]], 1e-4)


def test_fixed_order_2_2_with_integral_action_is_at_least_the_pid() -> None:
    # (n2·s² + n1·s + n0)/(s·(s + d1)) holds every PID with a filter (d1 = 1/Tf), and its
    # default box holds the PID's (d1 <= 100/τ where Tf >= τ/100): as good, here the same.
    # The IE of the load step (1/lim s·C(s) = d1/n0, exactly 1/ki) keeps it fast
    fixed = _tune(_load_iae({"form": "fixed", "degrees": [2, 2], "integral": True}) | IE)
    pid = _tune(_load_iae({"form": "pid"}) | IE, verify=False)
    assert _value(fixed) <= _value(pid) * (1 + 1e-6)
    g = pid.gains
    d1 = 1 / g["Tf"]
    as_fixed = [g["kp"] + g["kd"] * d1, g["kp"] * d1 + g["ki"], g["ki"] * d1, d1]
    measured = [fixed.gains[n] for n in ("n2", "n1", "n0", "d1")]
    assert_allclose(measured, as_fixed, rtol=1e-3)
    assert_allclose(_value(fixed), _value(pid), rtol=1e-5)


# --- independent exact objectives of delay-free loops ------------------------------------


def _ise(num: np.ndarray, den: np.ndarray) -> float:
    """∫y² of the impulse response of num/den (strictly proper, stable): C·P·C' with
    A·P + P·A' + B·B' = 0 of a state-space realisation."""
    sys = ct.ss(ct.tf(list(num), list(den)))
    P = solve_continuous_lyapunov(sys.A, -sys.B @ sys.B.T)
    return float((sys.C @ P @ sys.C.T)[0, 0])


def _largest_sensitivity(N: np.ndarray, D: np.ndarray, Nc: np.ndarray, Dc: np.ndarray) -> float:
    """max |1/(1 + C·P)| on a dense grid, refined by a bounded scalar search."""

    def s_of(w: float | np.ndarray) -> Any:
        s = 1j * np.asarray(w)
        return np.abs(
            1 / (1 + np.polyval(Nc, s) * np.polyval(N, s) / (np.polyval(Dc, s) * np.polyval(D, s)))
        )

    w = np.logspace(-2, 2, 1600)  # the loops here peak near 1 rad/s
    k = int(np.argmax(s_of(w)))
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]
    best = minimize_scalar(lambda x: -s_of(x), bounds=(lo, hi), method="bounded")
    return float(max(-best.fun, s_of(w[k])))


# --- lead-lag: a brute force over (T, alpha), k on the Ms boundary ------------------------

INTEGRATING = np.array([1.0, 2.0, 1.0, 0.0])  # s·(s + 1)², its set-point error settles


def _lead_lag_ise(k: float, T: float, alpha: float) -> float:
    """The set-point ISE of 1/(s(s+1)²) under k(Ts + 1)/(αTs + 1): E/s = D'·Dc/(D·Dc + N·Nc)
    with D = s·D'."""
    Nc, Dc = np.array([k * T, k]), np.array([alpha * T, 1.0])
    char = np.polyadd(np.polymul(INTEGRATING, Dc), Nc)
    if np.any(np.roots(char).real >= 0):
        return np.inf
    return _ise(np.polymul(INTEGRATING[:-1], Dc), char)


def _lead_lag_brute_force(ms: float, k_max: float, alpha_min: float) -> float:
    """For each (T, alpha) of a grid, the least ISE over k up to the Ms boundary (Brent's
    root finder for the boundary, golden section below it); Nelder–Mead from the grid's best
    cell over (log T, log alpha), alpha held in its box."""

    def best_k(T: float, alpha: float) -> float:
        def excess(k: float) -> float:
            Nc, Dc = np.array([k * T, k]), np.array([alpha * T, 1.0])
            return _largest_sensitivity(np.array([1.0]), INTEGRATING, Nc, Dc) - ms

        top, k = k_max, 1e-2
        while k < k_max and excess(k * 1.5) < 0:
            k *= 1.5
        if k < k_max:
            top = brentq(excess, k, min(1.5 * k, k_max), xtol=1e-12, rtol=1e-12)
        found = minimize_scalar(
            lambda v: _lead_lag_ise(v, T, alpha),
            bounds=(1e-3, top),
            method="bounded",
            options={"xatol": 1e-10},
        )
        return float(found.fun)

    cells = [
        (best_k(T, a), np.log(T), np.log(a))
        for T in np.geomspace(0.3, 10.0, 6)
        for a in np.geomspace(alpha_min, 1.0, 4)
    ]
    _, logT, loga = min(cells)

    def of(v: np.ndarray) -> float:
        return best_k(float(np.exp(v[0])), float(max(np.exp(v[1]), alpha_min)))

    found = minimize(
        of, [logT, loga], method="Nelder-Mead", options={"xatol": 1e-7, "fatol": 1e-12}
    )
    return float(found.fun)


def test_lead_lag_on_an_integrating_plant_agrees_with_a_brute_force() -> None:
    request = {
        "system": {
            "type": "loop",
            "plant": {"num": [1.0], "den": INTEGRATING.tolist()},
            "controller": {"form": "leadlag"},
        },
        "objective": {"name": "ise", "input": "setpoint"},
        "constraints": {"Ms": 1.4},
    }
    result = _tune(request)
    g = result.gains
    assert_allclose(_value(result), _lead_lag_ise(g["k"], g["T"], g["alpha"]), rtol=1e-5)
    brute = _lead_lag_brute_force(1.4, k_max=100.0, alpha_min=0.05)
    assert _value(result) <= brute * (1 + 1e-6)
    assert_allclose(_value(result), brute, rtol=1e-4)
    assert any(c.name == "Ms" and c.active for c in result.constraints)


# --- 2-DOF PID: the set-point weights with the feedback held ------------------------------


def _setpoint_error(
    kp: float, ki: float, kd: float, Tf: float, b: float, c: float
) -> tuple[np.ndarray, np.ndarray]:
    """E_r(s)/s of 1/(s+1)³ under u = kp(b·r - y) + ki/s·(r - y) + kd·s/(Tf·s + 1)·(c·r - y):
    E_r = (D·Dc + N·(Ny - Nr))/(D·Dc + N·Ny), both numerators over Dc = s·(Tf·s + 1)."""
    lag = [Tf, 1.0] if kd else [1.0]
    Dc = np.polymul([1.0, 0.0], lag)

    def numerator(p: float, d: float) -> np.ndarray:
        out = np.polyadd(np.polymul([p], Dc), np.polymul([ki], lag))
        return np.polyadd(out, [d, 0.0, 0.0]) if kd else out

    Ny, Nr = numerator(kp, kd), numerator(kp * b, kd * c)
    char = np.polyadd(np.polymul(LAG3, Dc), Ny)
    error, rest = np.polydiv(np.polyadd(np.polymul(LAG3, Dc), np.polysub(Ny, Nr)), [1.0, 0.0])
    assert abs(rest[-1]) < 1e-12  # Dc and Ny - Nr share the factor s
    return error, char


def _weights_request(
    controller: dict[str, Any], gains: dict[str, float], name: str
) -> dict[str, Any]:
    """The feedback gains held by their bounds; the weights tuned."""
    return {
        "system": {"type": "loop", "plant": {"num": [1.0], "den": LAG3}, "controller": controller},
        "objective": {"name": name, "input": "setpoint"},
        "bounds": {n: [v, v] for n, v in gains.items()},
    }


def _iae(num: np.ndarray, den: np.ndarray) -> float:
    """∫|y| of the impulse response of num/den (strictly proper, stable, simple poles),
    exactly: y = Σ r·e^{p·t} by partial fractions, its zeros located by Brent's method on a
    grid's sign changes, and Σ r/p·e^{p·t} between them."""
    r, p, _ = residue(num, den)

    def y(t: float) -> float:
        return float(np.real(np.sum(r * np.exp(p * t))))

    def primitive(t: float) -> float:
        return float(np.real(np.sum(r / p * np.exp(p * t)))) if np.isfinite(t) else 0.0

    t = np.linspace(0.0, 40.0 / float(np.min(-p.real)), 20001)
    v = np.real(np.exp(np.outer(t, p)) @ r)
    crossings = [brentq(y, t[i], t[i + 1], xtol=1e-15) for i in np.flatnonzero(v[:-1] * v[1:] < 0)]
    ends = [0.0, *crossings, np.inf]
    return sum(abs(primitive(b) - primitive(a)) for a, b in itertools.pairwise(ends))


def test_2dof_pi_weight_is_the_least_iae_of_a_scan() -> None:
    kp, ki = 2.0, 0.8
    request = _weights_request({"form": "pi", "b": "tuned"}, {"kp": kp, "ki": ki}, "iae")
    result = _tune(request)

    def iae(b: float) -> float:
        return _iae(*_setpoint_error(kp, ki, 0.0, 0.0, b, 1.0))

    scan = np.linspace(0.0, 1.0, 101)
    coarse = scan[int(np.argmin([iae(b) for b in scan]))]
    best = minimize_scalar(
        iae, bounds=(coarse - 0.01, coarse + 0.01), method="bounded", options={"xatol": 1e-9}
    )
    assert 0.05 < best.x < 0.95  # an interior optimum, not the box's edge
    assert_allclose(result.gains["b"], best.x, rtol=1e-3)
    # the tuner's objective is its simulation's, to about 1e-5
    assert_allclose(_value(result), best.fun, rtol=5e-5)
    assert _value(result) <= iae(result.gains["b"]) * (1 + 5e-5)


def test_2dof_pid_weights_are_the_least_exact_ise() -> None:
    kp, ki, kd, Tf = 2.0, 0.8, 1.5, 0.1
    controller = {"form": "pid", "Tf": Tf, "b": "tuned", "c": "tuned"}
    request = _weights_request(controller, {"kp": kp, "ki": ki, "kd": kd}, "ise")
    request["bounds"] |= {"b": [0.0, 3.0], "c": [0.0, 3.0]}  # the weights' optimum lies beyond 1
    result = _tune(request)

    def ise(v: np.ndarray) -> float:
        return _ise(*_setpoint_error(kp, ki, kd, Tf, float(v[0]), float(v[1])))

    best = minimize(ise, [1.0, 1.0], method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-14})
    assert np.all((best.x > 0.05) & (best.x < 2.95))
    assert_allclose([result.gains["b"], result.gains["c"]], best.x, rtol=1e-3)
    assert_allclose(_value(result), best.fun, rtol=5e-5)
    # the weights leave the feedback loop alone: its load response is the 1-DOF PID's
    one_dof = tuner.analyze(
        tuner.AnalyzeRequest.model_validate(
            {
                "system": {
                    "type": "loop",
                    "plant": {"num": [1.0], "den": LAG3},
                    "controller": {"form": "pid", "Tf": Tf},
                },
                "gains": {"kp": kp, "ki": ki, "kd": kd},
            }
        )
    )
    assert result.verification is not None and one_dof.verification is not None
    assert result.verification.load is not None and one_dof.verification.load is not None
    assert_allclose(
        result.verification.load.peak_error, one_dof.verification.load.peak_error, rtol=1e-9
    )
    assert_allclose(result.verification.M, one_dof.verification.M, rtol=1e-9)


def test_2dof_closed_loop_is_the_set_point_weighted_loop() -> None:
    # the family's python-control closed loop: C_r·P/(1 + C·P), its step 1 - e(t)
    controller = {"form": "pid", "Tf": 0.1, "b": 0.4, "c": 0.2}
    system = tuner.systems.loop.LoopSystem.model_validate(
        {"type": "loop", "plant": {"num": [1.0], "den": LAG3}, "controller": controller}
    )
    gains = {"kp": 2.0, "ki": 0.8, "kd": 1.5}
    T_r = tuner.systems.loop.FAMILY.closed_loop(system, gains, None)
    t = np.linspace(0.0, 30.0, 601)
    error = ct.impulse_response(ct.tf(*_setpoint_error(2.0, 0.8, 1.5, 0.1, 0.4, 0.2)), t)
    assert_allclose(ct.step_response(T_r, t).outputs, 1 - error.outputs, atol=1e-9)


@pytest.mark.parametrize(
    ("controller", "gains", "exact"),
    [
        (
            {"form": "pid", "Tf": 0.1, "b": 0.4, "c": 0.0},
            {"kp": 2.0, "ki": 0.8, "kd": 1.5},
            lambda: _ise(*_setpoint_error(2.0, 0.8, 1.5, 0.1, 0.4, 0.0)),
        ),
        (
            {"form": "fixed", "degrees": [1, 1], "integral": True},
            {"n1": 2.0, "n0": 0.8},
            lambda: _ise(*_setpoint_error(2.0, 0.8, 0.0, 0.0, 1.0, 1.0)),
        ),
    ],
)
def test_analysis_of_given_gains_has_the_exact_ise(
    controller: dict[str, Any], gains: dict[str, float], exact: Any
) -> None:
    result = tuner.analyze(
        tuner.AnalyzeRequest.model_validate(
            {
                "system": {
                    "type": "loop",
                    "plant": {"num": [1.0], "den": LAG3},
                    "controller": controller,
                },
                "gains": gains,
                "objective": {"name": "ise", "input": "setpoint"},
            }
        )
    )
    assert result.stable and result.verification is not None and result.verification.passed
    assert result.objective is not None and result.objective.value is not None
    assert_allclose(result.objective.value, exact(), rtol=1e-5)


# --- bad requests ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("controller", "objective", "bounds", "said"),
    [
        ({"form": "pd", "b": 0.5}, None, {}, "controller.b"),
        ({"form": "pi", "c": 0.5}, None, {}, "controller.c"),
        ({"form": "pid", "b": 1.5e1}, None, {}, "b"),
        ({"form": "pid", "b": "tune"}, None, {}, "b"),
        ({"form": "leadlag", "Tf": 0.1}, None, {}, "controller.Tf"),
        ({"form": "pi", "integral": True}, None, {}, "controller.integral"),
        ({"form": "fixed"}, None, {}, "controller.degrees"),
        ({"form": "pid", "degrees": [1, 1]}, None, {}, "controller.degrees"),
        ({"form": "fixed", "degrees": [3, 2]}, None, {}, "improper"),
        ({"form": "fixed", "degrees": [0, 5]}, None, {}, "degrees"),
        ({"form": "fixed", "degrees": [1, 1], "poles": 2}, None, {}, "poles"),
        ({"form": "leadlag"}, None, {}, "controller.integral: true"),
        ({"form": "fixed", "degrees": [1, 1]}, {"name": "ie"}, {}, "integral action"),
        ({"form": "pi", "b": "tuned"}, None, {}, "set-point objective"),
        ({"form": "leadlag", "integral": True}, None, {"kp": [0, 1]}, "unknown gain"),
        ({"form": "leadlag", "integral": True}, None, {"T": [0, 1]}, "bounds.T: must be > 0"),
    ],
)
def test_bad_structures_are_refused_with_422(
    controller: dict[str, Any], objective: dict[str, Any] | None, bounds: dict[str, Any], said: str
) -> None:
    request = _load_iae(controller) | {"bounds": bounds}
    if objective is not None:
        request["objective"] = objective
    response = TestClient(app).post("/v1/tune", json=request)
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    assert said in response.text


def test_an_improper_lead_lag_is_refused_for_analysis() -> None:
    request = {
        "system": {"type": "loop", "plant": FOPDT, "controller": {"form": "leadlag"}},
        "gains": {"k": 1.0, "T": 1.0, "alpha": 0.0},
    }
    response = TestClient(app).post("/v1/analyze", json=request)
    assert response.status_code == 422, response.text
    assert "gains.alpha: must be > 0" in response.text
