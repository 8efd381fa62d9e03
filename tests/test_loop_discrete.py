"""The loop family under a digital controller (``controller.T``): the sampled plant against
python-control's c2d and z^-l and against the continuous step response, the unit-circle Ms
against python-control on a dense grid, a PI optimum against a brute force on an independent
simulation, the continuous optimum approached as T falls, the controller and closed loop as
discrete python-control systems, and bad periods refused with a 422."""

from __future__ import annotations

import json
import math
from typing import Any

import control as ct
import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.optimize import brentq, minimize_scalar
from scipy.signal import lfilter

import tuner
from api.app import app
from tuner.systems.loop import FAMILY
from tuner.systems.loop.models import LoopSystem
from tuner.systems.loop.plant import Plant
from tuner.systems.loop.sampled import DigitalController, SampledLoop, sampled_plant

FOTD = {"num": [1.0], "den": [1.0, 1.0], "delay": 1.0}  # e^{-s}/(s + 1), τ = 2 s
MS = 1.4


def _request(plant: dict[str, Any], controller: dict[str, Any], **options: Any) -> dict[str, Any]:
    return {
        "system": {"type": "loop", "plant": plant, "controller": controller},
        "objective": {"name": "iae", "input": "load"},
        "constraints": {"Ms": MS},
        "options": {"series": False, **options},
    }


def _tune(request: dict[str, Any]) -> tuner.TuneResult:
    return tuner.tune(tuner.TuneRequest.model_validate(request))


def _assert_verified_optimum(result: tuner.TuneResult) -> None:
    assert result.status == "optimal", result.message
    v = result.verification
    assert v is not None and v.passed
    assert v.optimality is not None and v.optimality.passed, v.optimality


# --- the sampled plant ------------------------------------------------------------------------


@pytest.mark.parametrize("den", [[1.0, 1.0], [1.0, 3.0, 3.0, 1.0], [1.0, 0.0], [1.0, -1.0]])
def test_the_sampled_plant_is_control_c2d_times_z_to_the_minus_l(den: list[float]) -> None:
    T, l = 0.1, 7
    plant = Plant((1.0,), tuple(den), l * T)
    z = np.exp(1j * np.linspace(0.01, math.pi, 40))
    expected = ct.c2d(ct.tf([1.0], den), T, method="zoh")(z) * z ** (-l)
    got = sampled_plant(plant, T).response(z)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("delay", [0.03, 0.25, 0.7, 1.05])
def test_a_fractional_delay_gives_the_continuous_step_response_at_the_samples(
    delay: float,
) -> None:
    """The held unit step is a true step, so the sampled plant's step response must be the
    continuous plant's, delayed, at t = kT (the modified z-transform exactly, no Padé)."""
    T, N = 0.1, 60
    den = [1.0, 3.0, 3.0, 1.0]
    sp = sampled_plant(Plant((1.0,), tuple(den), delay), T)
    # the recursion x_(k+1) = Φ x_k + Γ0 v_(k-l) + Γ1 v_(k-l-1), y = C x, for v = 1 (k >= 0)
    x, y = np.zeros(len(sp.C)), []
    for k in range(N):
        y.append(float(sp.C @ x))
        x = sp.Phi @ x + sp.Gamma0 * (k - sp.l >= 0) + sp.Gamma1 * (k - sp.l - 1 >= 0)
    # python-control's continuous step response on a grid of 0.01 s, which holds every
    # t = kT - delay of these delays
    h = 0.01
    fine = ct.step_response(ct.tf([1.0], den), T=h * np.arange(round(N * T / h) + 1)).outputs
    t = T * np.arange(N) - delay
    expected = np.where(t > 0, fine[np.clip(np.round(t / h).astype(int), 0, None)], 0.0)
    np.testing.assert_allclose(y, expected, atol=1e-12)


# --- the frequency domain --------------------------------------------------------------------


def test_ms_on_the_unit_circle_against_python_control_on_a_dense_grid() -> None:
    T = 0.1
    gains = {"kp": 0.5, "ki": 0.6, "kd": 0.2}
    system = LoopSystem.model_validate(
        {"type": "loop", "plant": FOTD, "controller": {"form": "pid", "T": T, "Tf": 0.05}}
    )
    loop = SampledLoop(
        sampled_plant(system.plant.plant(), T), DigitalController(0.5, 0.6, 0.2, 0.05, T)
    )
    (ms, w_peak), *_ = loop.peaks("S")
    # python-control: C(z)·c2d(P)·z^-10 closed by feedback, |S| on 200 000 points up to π/T
    C = FAMILY.controller(system, gains)
    G = ct.c2d(ct.tf([1.0], [1.0, 1.0]), T, method="zoh") * ct.tf([1.0], [1.0] + [0.0] * 10, dt=T)
    S = ct.feedback(ct.tf([1.0], [1.0], dt=T), C * G)
    w = np.linspace(1e-4, math.pi / T, 200_000)
    num, den = (np.asarray(c[0][0]) for c in (S.num, S.den))
    z = np.exp(1j * w * T)
    dense = np.abs(np.polyval(num, z) / np.polyval(den, z))
    assert ms >= dense.max() * (1 - 1e-12)  # refined: never below the dense grid
    assert ms == pytest.approx(dense.max(), rel=1e-7)  # measured: 1.0e-9 (the grid's step)
    assert w_peak == pytest.approx(w[np.argmax(dense)], rel=1e-3)


# --- the optimum -----------------------------------------------------------------------------


def _independent_iae(kp: float, ki: float, T: float, horizon: float) -> float:
    """The IAE of the load step between the samples, by a simulation of its own: the
    discrete loop by python-control for the held input v_k, then the continuous plant
    e^{-s}/(s + 1) stepped at h = T/64 (c2d of it) with that input held and delayed by
    1 s = 640·h, its |e| integrated by the trapezoid rule."""
    sub = 64
    N = round(horizon / T)
    G = ct.c2d(ct.tf([1.0], [1.0, 1.0]), T, method="zoh") * ct.tf([1.0], [1.0] + [0.0] * 10, dt=T)
    z = ct.tf([1.0, 0.0], [1.0], dt=T)
    C = kp + ki * T * z / (z - 1)
    v = ct.forced_response(ct.feedback(1, C * G), T=T * np.arange(N), U=np.ones(N)).outputs
    held = np.r_[np.zeros(10 * sub), np.repeat(v, sub)][: N * sub]  # v(t - 1) on the fine grid
    fine = ct.c2d(ct.tf([1.0], [1.0, 1.0]), T / sub, method="zoh")  # b/(z - a), exact for held u
    y = lfilter(fine.num[0][0], fine.den[0][0], held)
    return float(np.trapezoid(np.abs(y), dx=T / sub))


def _ms(kp: float, ki: float, T: float) -> float:
    """max|S| on the unit circle from python-control's transfer functions: a dense grid, then
    a bounded search around its largest point."""
    G = ct.c2d(ct.tf([1.0], [1.0, 1.0]), T, method="zoh") * ct.tf([1.0], [1.0] + [0.0] * 10, dt=T)
    z = ct.tf([1.0, 0.0], [1.0], dt=T)
    S = ct.feedback(ct.tf([1.0], [1.0], dt=T), (kp + ki * T * z / (z - 1)) * G)
    num, den = (np.asarray(c[0][0]) for c in (S.num, S.den))

    def size(w: np.ndarray) -> np.ndarray:
        x = np.exp(1j * w * T)
        return np.asarray(np.abs(np.polyval(num, x) / np.polyval(den, x)))

    w = np.linspace(1e-3, math.pi / T, 4000)
    i = int(np.argmax(size(w)))
    res = minimize_scalar(
        lambda x: -float(size(np.array([x]))[0]),
        bounds=(w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)]),
        method="bounded",
        options={"xatol": 1e-12},
    )
    return -float(res.fun)


def test_the_pi_optimum_agrees_with_a_brute_force_on_an_independent_simulation() -> None:
    """For each kp the ki where Ms reaches 1.4 (Brent's method on the python-control Ms),
    then golden-section search over kp of the independent IAE; the tuner's optimum must be
    at least as good and agree."""
    T, horizon = 0.1, 40.0
    result = _tune(_request(FOTD, {"form": "pi", "T": T}))
    _assert_verified_optimum(result)
    assert result.gains is not None and result.objective is not None
    assert any(c.name == "Ms" and c.active for c in result.constraints)

    def ki_on_boundary(kp: float) -> float:
        return float(brentq(lambda ki: _ms(kp, ki, T) - MS, 0.05, 1.2, xtol=1e-12))

    best = minimize_scalar(
        lambda kp: _independent_iae(kp, ki_on_boundary(kp), T, horizon),
        bounds=(0.2, 0.45),
        method="bounded",
        options={"xatol": 1e-4},
    )
    brute = float(best.fun)
    value = result.objective.value
    print(f"tuner {value:.9g} at {result.gains}, brute force {brute:.9g} at kp {best.x:.6g}")
    assert value is not None
    # measured: the tuner 2.81786468, the brute force 2.81786469 (kp 0.331691 against 0.331711)
    assert value <= brute * (1 + 1e-6)
    assert value == pytest.approx(brute, rel=1e-5)
    assert result.gains["kp"] == pytest.approx(float(best.x), rel=2e-3)


def test_as_t_falls_the_digital_pi_optimum_approaches_the_continuous_one() -> None:
    """The zero-order hold acts like a delay of T/2, so the optimum moves by O(T): at
    e^{-s}/(s + 1), Ms 1.4, measured IAE +5.1 % at T = 0.1, +1.0 % at T = 0.02 (kp -8.9 %,
    -1.9 %)."""
    continuous = _tune(_request(FOTD, {"form": "pi"}, verify=False))
    coarse = _tune(_request(FOTD, {"form": "pi", "T": 0.1}, verify=False))
    fine = _tune(_request(FOTD, {"form": "pi", "T": 0.02}, verify=False))
    J = {}
    for name, r in (("c", continuous), ("coarse", coarse), ("fine", fine)):
        assert r.status == "optimal", r.message
        assert r.objective is not None and r.objective.value is not None
        J[name] = r.objective.value
    assert J["c"] < J["fine"] < J["coarse"]
    assert J["fine"] / J["c"] - 1 < 0.015
    assert (J["fine"] - J["c"]) < 0.3 * (J["coarse"] - J["c"])  # O(T): about 0.2
    assert fine.gains is not None and continuous.gains is not None
    for name in ("kp", "ki"):
        assert fine.gains[name] == pytest.approx(continuous.gains[name], rel=0.03)


@pytest.mark.parametrize(
    ("plant", "controller"),
    [
        (FOTD, {"form": "pid", "T": 0.1, "Tf": 0.05}),
        ({"num": [1.0], "den": [1.0, 1.0], "delay": 1.05}, {"form": "pi", "T": 0.1}),
        ({"num": [1.0], "den": [1.0, -1.0], "delay": 0.1}, {"form": "pi", "T": 0.02}),
    ],
    ids=["pid", "fractional delay", "unstable plant"],
)
def test_digital_designs_are_verified_optima(
    plant: dict[str, Any], controller: dict[str, Any]
) -> None:
    request = _request(plant, controller)
    if plant["den"] == [1.0, -1.0]:
        request["constraints"] = {"Ms": 2.0}
    result = _tune(request)
    _assert_verified_optimum(result)
    v = result.verification
    assert v is not None
    names = {c.name for c in v.checks}
    assert {"stability degree", "Ms", "IAE of the load step", "optimality"} <= names


def test_analyze_at_the_tuned_digital_gains_agrees() -> None:
    request = _request(FOTD, {"form": "pi", "T": 0.1})
    result = _tune(request)
    assert result.gains is not None and result.objective is not None
    analysis = tuner.analyze(
        tuner.AnalyzeRequest.model_validate(
            {
                "system": request["system"],
                "gains": result.gains,
                "objective": request["objective"],
                "constraints": request["constraints"],
                "options": {"series": False},
            }
        )
    )
    assert analysis.stable and analysis.verification is not None
    assert analysis.verification.passed
    assert analysis.objective is not None and analysis.objective.value is not None
    assert analysis.objective.value == pytest.approx(result.objective.value, rel=1e-9)
    # the poles are in z: inside the unit circle
    assert max(math.hypot(p.re, p.im) for p in analysis.poles) < 1
    C = result.controller()  # the tuned result's own: C(z) with its period
    assert isinstance(C, ct.TransferFunction) and C.dt == 0.1
    assert result.closed_loop().dt == 0.1


# --- python-control objects ------------------------------------------------------------------


def test_the_controller_and_the_closed_loop_are_discrete_with_the_period() -> None:
    T, gains = 0.1, {"kp": 0.5, "ki": 0.6, "kd": 0.2}
    system = LoopSystem.model_validate(
        {"type": "loop", "plant": FOTD, "controller": {"form": "pid", "T": T, "Tf": 0.05}}
    )
    C = FAMILY.controller(system, gains)
    assert isinstance(C, ct.TransferFunction) and C.dt == T
    z = np.exp(1j * np.array([0.3, 1.0, 3.0]))
    backward = 0.5 + 0.6 * T * z / (z - 1) + 0.2 * (z - 1) / ((0.05 + T) * z - 0.05)
    np.testing.assert_allclose(C(z), backward, rtol=1e-12)
    loop = FAMILY.closed_loop(system, gains, None)
    assert loop.dt == T
    assert np.max(np.abs(ct.poles(loop))) < 1
    assert float(np.real(ct.dcgain(loop))) == pytest.approx(1.0, rel=1e-9)  # integral action


# --- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("T", "said"),
    [
        (0.0, "greater than 0"),
        (-0.1, "greater than 0"),
        (float("nan"), "finite"),
        (float("inf"), "finite"),
        (200.0, "sampling period must lie within"),  # 100 τ: the plant settles in a period
        (1e-6, "sampling period must lie within"),
    ],
)
def test_bad_periods_get_a_422(T: float, said: str) -> None:
    request = _request(FOTD, {"form": "pi", "T": T})
    response = TestClient(app).post(
        "/v1/tune", content=json.dumps(request), headers={"content-type": "application/json"}
    )
    assert response.status_code == 422, response.text
    assert "controller" in response.text and said in response.text


def test_a_biproper_plant_under_a_digital_controller_gets_a_422() -> None:
    plant = {"num": [1.0, 2.0], "den": [1.0, 1.0], "delay": 0.5}
    response = TestClient(app).post("/v1/tune", json=_request(plant, {"form": "pi", "T": 0.1}))
    assert response.status_code == 422, response.text
    assert "strictly proper" in response.text


def test_a_robust_digital_request_is_solved_on_the_digital_formulas() -> None:
    """The core's robust solve takes the family's evaluator: the digital one (the gain 25 %
    higher binds, so the optimum is the nominal one's gains over 1.25, the same loop)."""

    def fotd(K: float) -> dict[str, Any]:
        return {
            "type": "loop",
            "plant": {"num": [K], "den": [1.0, 1.0], "delay": 1.0},
            "controller": {"form": "pi", "T": 0.1},
        }

    nominal = _tune(_request(FOTD, {"form": "pi", "T": 0.1}, verify=False))
    robust = tuner.tune(
        system=fotd(1.0),
        scenarios=[fotd(1.25)],
        objective={"name": "iae", "input": "load", "aggregate": "worst"},
        constraints={"Ms": MS},
        options={"series": False},
    )
    assert robust.status == "optimal", robust.message
    assert robust.verification is not None and robust.verification.passed
    assert robust.gains is not None and nominal.gains is not None
    for name in ("kp", "ki"):
        assert robust.gains[name] * 1.25 == pytest.approx(nominal.gains[name], rel=1e-4)


@pytest.mark.parametrize(
    "controller",
    [
        {"form": "leadlag", "T": 0.1},
        {"form": "pid", "Tf": 0.05, "b": 0.5, "T": 0.1},
        {"form": "fixed", "degrees": [1, 2], "T": 0.1},
    ],
)
def test_a_digital_controller_outside_the_unweighted_pid_family_gets_a_422(
    controller: dict[str, Any],
) -> None:
    response = TestClient(app).post("/v1/tune", json=_request(FOTD, controller))
    assert response.status_code == 422, response.text
    assert "controller.T" in response.text and "PID family" in response.text
