"""The loop's step responses and criteria (tuner.systems.loop.simulation) against independent
computations: SciPy's solve_ivp by the method of steps for the delay, python-control's
responses and a Lyapunov equation for rational loops, closed forms (the first delay interval,
IE = 1/ki of a load step, the integrals of a damped sine), and its own CasADi function
against finite differences."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import casadi as ca
import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import quad, solve_ivp
from scipy.linalg import solve_continuous_lyapunov

from tuner.systems.loop import simulation as sim
from tuner.systems.loop.plant import Controller, Plant

INPUTS = ("load", "setpoint")


def foptd(T: float, L: float) -> Plant:
    return Plant((1.0,), (T, 1.0), L)


# The Åström–Hägglund benchmark plants with stabilising gains. SIMC (Skogestad 2003, the
# half rule for the lags, tau_c = theta) for the first seven; e^{-s}/(s - 1), beyond the reach
# of a PI (L/T = 1), under a PID found by hand, and e^{-s/2}/(s - 1) under a PI by hand.
# Stability is checked below: the reference's error dies out (poles for the rational loops).
DELAYED = {
    "e^-s/(0.1s+1)": (foptd(0.1, 1.0), Controller(kp=0.05, ki=0.5)),
    "e^-s/(s+1)": (foptd(1.0, 1.0), Controller(kp=0.5, ki=0.5)),
    "e^-s/(10s+1)": (foptd(10.0, 1.0), Controller(kp=5.0, ki=0.625)),
    "e^-s/(s+1)^2": (Plant((1.0,), (1.0, 2.0, 1.0), 1.0), Controller(1.0, 0.5, 0.5, 0.1)),
    "e^-s/s": (Plant((1.0,), (1.0, 0.0), 1.0), Controller(kp=0.5, ki=0.0625)),
    "e^-s/(s-1)": (Plant((1.0,), (1.0, -1.0), 1.0), Controller(1.3, 0.1, 0.6, 0.05)),
    "e^-s/2/(s-1)": (Plant((1.0,), (1.0, -1.0), 0.5), Controller(kp=1.5, ki=0.2)),
}
# a stiff loop: a derivative filter twenty times faster than the delay (L = 0.021, Tf = 0.001)
STIFF = (Plant((3.07,), (1.0, -1.0), 0.021), Controller(0.6, 0.6, 0.06, 0.001))
RATIONAL = {
    "1/(s+1)^4 PI": (Plant((1.0,), (1.0, 4.0, 6.0, 4.0, 1.0)), Controller(kp=0.3, ki=0.2)),
    "1/(s+1)^4 PID": (Plant((1.0,), (1.0, 4.0, 6.0, 4.0, 1.0)), Controller(1.0, 0.4, 1.0, 0.1)),
    "(1-2s)/(s+1)^3": (Plant((-2.0, 1.0), (1.0, 3.0, 3.0, 1.0)), Controller(kp=0.3, ki=0.2)),
    # a direct feedthrough: with the PID's own, an algebraic loop
    "(s+2)/(s+1) PID": (Plant((1.0, 2.0), (1.0, 1.0)), Controller(0.5, 1.0, 0.1, 0.1)),
    "1/(s(s+1)) PD": (Plant((1.0,), (1.0, 1.0, 0.0)), Controller(kp=1.0, kd=0.5, Tf=0.1)),
}


# ---------------------------------------------------------------------------------------
# independent references


def method_of_steps(
    plant: Plant, c: Controller, input: str, horizon: float
) -> tuple[Callable[[float], float], dict[str, float]]:
    """e(t) and the criteria by solve_ivp (DOP853), interval by interval [jL, (j+1)L]: the
    plant input on one interval is the controller output of the one before, from its dense
    output. The plant is python-control's realisation; ∫e, ∫e², ∫|e|, ∫t|e| are states."""
    A, B, C, D = (
        np.asarray(m, dtype=float) for m in ct.ssdata(ct.tf2ss(list(plant.num), list(plant.den)))
    )
    n, L, Dd = len(A), plant.delay, float(D[0, 0])
    g, Tf = (c.kd / c.Tf, c.Tf) if c.kd else (0.0, 1.0)
    r = 1.0 if input == "setpoint" else 0.0
    sols: list[Any] = []

    def error(y: np.ndarray, w: float) -> float:
        return r - float(C[0] @ y[:n]) - Dd * w

    def control(y: np.ndarray, w: float) -> float:
        e = error(y, w)
        return c.kp * e + c.ki * y[n] + g * (e - y[n + 1])

    def plant_input(j: int, t: float) -> float:
        if j == 0:  # before t = L: at rest
            return 0.0
        past = t - L
        w = plant_input(j - 1, past) if Dd else 0.0
        return control(sols[j - 1].sol(past), w) + (1.0 - r)

    def rhs(j: int) -> Callable[[float, np.ndarray], np.ndarray]:
        def f(t: float, y: np.ndarray) -> np.ndarray:
            w = plant_input(j, t)
            e = error(y, w)
            return np.r_[
                A @ y[:n] + B[:, 0] * w, e, (e - y[n + 1]) / Tf, e, e * e, abs(e), t * abs(e)
            ]

        return f

    y = np.zeros(n + 6)
    for j in range(math.ceil(horizon / L - 1e-9)):
        span = (j * L, min((j + 1) * L, horizon))
        sol = solve_ivp(rhs(j), span, y, method="DOP853", rtol=1e-11, atol=1e-13, dense_output=True)
        sols.append(sol)
        y = sol.y[:, -1]

    def e_at(t: float) -> float:
        j = min(int(t // L), len(sols) - 1)
        return error(sols[j].sol(t), plant_input(j, t))

    ie, ise, iae, itae = y[n + 2 :]
    return e_at, {"ie": abs(ie), "ise": ise, "iae": iae, "itae": itae}


def pid_tf(c: Controller) -> Any:
    s = ct.tf("s")
    out = c.kp + c.ki / s if c.ki else ct.tf(c.kp, 1)
    return out + c.kd * s / (c.Tf * s + 1) if c.kd else out


def closed_loop(plant: Plant, c: Controller, input: str) -> tuple[Any, Any]:
    """python-control's transfer functions from the step to e and to u (no delay)."""
    P, C = ct.tf(plant.num, plant.den), pid_tf(c)
    if input == "load":
        return -ct.feedback(P, C), -ct.feedback(P, C) * C
    return ct.feedback(1, P * C), ct.feedback(C, P)


def lyapunov_ise(plant: Plant, c: Controller, input: str) -> float:
    """∫e² of the step response from a Lyapunov equation: e's transform E(s)/s, the pole of
    the integral action at 0 cancelled by hand, realised by python-control."""
    lag = np.array([c.Tf, 1.0]) if c.kd else np.array([1.0])
    Nc = np.polyadd(np.polymul([c.kp, c.ki], lag), [c.kd, 0.0, 0.0])
    characteristic = np.polyadd(
        np.polymul(plant.den, np.polymul([1.0, 0.0], lag)), np.polymul(plant.num, Nc)
    )
    top = -np.polymul(plant.num, lag) if input == "load" else np.polymul(plant.den, lag)
    A, B, C, _ = (np.asarray(m) for m in ct.ssdata(ct.tf2ss(top, characteristic)))
    return float((C @ solve_continuous_lyapunov(A, -B @ B.T) @ C.T).item())


def breakpoint_free(r: sim.Response, L: float) -> np.ndarray:
    """The samples away from the multiples of the delay."""
    return np.abs(r.t / L - np.round(r.t / L)) > 1e-9


# ---------------------------------------------------------------------------------------
# closed forms


@pytest.mark.parametrize("input", INPUTS)
@pytest.mark.parametrize(("T", "L", "kp"), [(1.0, 1.0, 0.7), (0.3, 2.0, 1.5)])
def test_the_first_delay_interval_is_exact(input: str, T: float, L: float, kp: float) -> None:
    """e^{-sL}/(Ts + 1) under a P controller: until the fed-back output arrives (t <= 2L), the
    plant sees a constant input (1 for the load, kp for the set point)."""
    r = sim.response(foptd(T, L), Controller(kp=kp), input, 3 * L, L / 8)
    before, during = r.t <= L, (r.t >= L) & (r.t <= 2 * L)
    if input == "load":
        assert np.all(r.e[before] == 0.0)
        exact = -(1.0 - np.exp(-(r.t[during] - L) / T))
    else:
        assert_allclose(r.e[before], 1.0, atol=1e-15)
        assert_allclose(r.u[before], kp, atol=1e-15)
        exact = 1.0 - kp * (1.0 - np.exp(-(r.t[during] - L) / T))
    assert_allclose(r.e[during], exact, atol=1e-13)


def test_the_criteria_of_a_damped_sine() -> None:
    """e = e^{-at}·sin(wt) changes sign at every k·pi/w; ∫|e| over [0, K·pi/w] is the series
    sum_k e^{-a·k·pi/w}·w·(1 + e^{-a·pi/w})/(a² + w²)."""
    a, w, K = 0.3, 2.0, 12
    horizon = K * math.pi / w
    lobe = w * (1 + math.exp(-a * math.pi / w)) / (a * a + w * w)
    iae = lobe * sum(math.exp(-a * k * math.pi / w) for k in range(K))
    ie = w * (1 - math.exp(-a * horizon)) / (a * a + w * w)
    ise = quad(lambda t: (math.exp(-a * t) * math.sin(w * t)) ** 2, 0, horizon, limit=200)[0]
    pieces = [(k * math.pi / w, (k + 1) * math.pi / w) for k in range(K)]
    itae = sum(quad(lambda t: t * math.exp(-a * t) * abs(math.sin(w * t)), *p)[0] for p in pieces)
    exact = {"iae": iae, "ise": ise, "itae": itae, "ie": ie}
    errors = {}
    for samples in (400, 800):  # the crossings fall between the samples
        t = np.linspace(0.0, horizon, samples + 1)
        e = np.exp(-a * t) * np.sin(w * t)
        de = np.exp(-a * t) * (w * np.cos(w * t) - a * np.sin(w * t))
        hermite, linear = sim.objectives(t, e, de), sim.objectives(t, e)
        for name, value in exact.items():
            assert_allclose(hermite[name], value, rtol=1e-6)
            assert_allclose(linear[name], value, rtol=2e-3)
        errors[samples] = [abs(hermite[k] / exact[k] - 1) for k in exact]
    # fourth order: twice the samples, a sixteenth of the error
    assert all(12 < c / f < 20 for c, f in zip(errors[400], errors[800], strict=True))


@pytest.mark.parametrize(
    ("root", "a", "b"), [(0.2, 0.5, -0.4), (0.5, -0.5, 0.5), (0.85, 0.4, 0.4), (0.35, -0.3, -0.45)]
)
def test_a_sign_change_within_an_interval_is_located(root: float, a: float, b: float) -> None:
    """One interval whose error is the cubic (τ - root)(1 + aτ + bτ²) in τ = (t - t0)/h: its
    ends' values and slopes give it back, and its criteria are the cubic's, split at the root."""
    t0, h = 2.0, 0.5
    p = np.polymul([1.0, -root], [b, a, 1.0])
    ends = np.array([0.0, 1.0])
    J = sim.objectives(t0 + h * ends, np.polyval(p, ends), np.polyval(np.polyder(p), ends) / h)

    def integral(q: np.ndarray, lo: float, hi: float) -> float:
        Q = np.polyint(q)
        return float(np.polyval(Q, hi) - np.polyval(Q, lo))

    weighted = np.polyadd(t0 * p, h * np.polymul([1.0, 0.0], p))  # t·e = (t0 + h·τ)·e
    exact = {
        "iae": h * (abs(integral(p, 0, root)) + abs(integral(p, root, 1))),
        "itae": h * (abs(integral(weighted, 0, root)) + abs(integral(weighted, root, 1))),
        "ise": h * integral(np.polymul(p, p), 0, 1),
        "ie": h * abs(integral(p, 0, 1)),
    }
    for name, value in exact.items():
        assert_allclose(J[name], value, rtol=1e-12)


# ---------------------------------------------------------------------------------------
# without a delay: python-control and a Lyapunov equation


@pytest.mark.parametrize("input", INPUTS)
@pytest.mark.parametrize("name", list(RATIONAL))
def test_rational_loops_against_python_control(name: str, input: str) -> None:
    plant, c = RATIONAL[name]
    to_e, to_u = closed_loop(plant, c, input)
    assert np.all(ct.poles(to_e).real < 0)
    r = sim.response(plant, c, input, 30.0, 0.05)
    scale = float(np.max(np.abs(r.e)))
    assert_allclose(r.e, ct.step_response(to_e, T=r.t).outputs, atol=1e-10 * scale)
    u = ct.step_response(to_u, T=r.t).outputs
    assert_allclose(r.u, u, atol=1e-10 * float(np.max(np.abs(u))))
    with warnings.catch_warnings():  # (the impulse of a feedthrough at 0 is left out: t > 0)
        warnings.simplefilter("ignore")
        de = ct.impulse_response(to_e, T=r.t).outputs
    assert_allclose(r.de[1:], de[1:], atol=1e-9 * float(np.max(np.abs(de[1:]))))


@pytest.mark.parametrize("input", INPUTS)
@pytest.mark.parametrize("name", [n for n in RATIONAL if RATIONAL[n][1].ki])
def test_rational_ise_and_ie_against_exact_values(name: str, input: str) -> None:
    plant, c = RATIONAL[name]
    g = sim.grid(plant, c, input)
    r = sim.response(plant, c, input, g.horizon, g.step)
    J = sim.objectives(r.t, r.e, r.de)
    # the samples are exact; the quadrature between them is what grid()'s rtol = 1e-4 bounds
    assert_allclose(J["ise"], lyapunov_ise(plant, c, input), rtol=1e-4)
    if input == "load":
        assert_allclose(J["ie"], 1.0 / c.ki, rtol=1e-4)


# ---------------------------------------------------------------------------------------
# with a delay: the method of steps


@pytest.fixture(scope="module")
def references() -> dict[
    tuple[str, str], tuple[sim.Grid, Callable[[float], float], dict[str, float]]
]:
    out = {}
    for name, (plant, c) in DELAYED.items():
        for input in INPUTS:
            g = sim.grid(plant, c, input)
            out[name, input] = (g, *method_of_steps(plant, c, input, g.horizon))
    return out


@pytest.mark.parametrize("input", INPUTS)
@pytest.mark.parametrize("name", list(DELAYED))
def test_delay_loops_against_the_method_of_steps(
    name: str, input: str, references: dict[Any, Any]
) -> None:
    plant, c = DELAYED[name]
    g, e_at, exact = references[name, input]
    r = sim.response_on(plant, c, input, g)
    assert g.delay_steps * g.step == pytest.approx(plant.delay, rel=1e-12)
    keep = breakpoint_free(r, plant.delay)
    reference = np.array([e_at(t) for t in r.t[keep]])
    scale = float(np.max(np.abs(reference)))
    assert np.max(np.abs(reference[r.t[keep] > 0.9 * g.horizon])) < 1e-5 * scale  # stable
    assert_allclose(r.e[keep], reference, atol=1e-4 * scale)
    J = sim.objectives(r.t, r.e, r.de)
    for k in ("iae", "ise", "itae"):
        assert_allclose(J[k], exact[k], rtol=1e-4)  # the 0.5 % asked, with a margin of 50
    assert_allclose(J["ie"], exact["ie"], atol=1e-4 * exact["iae"])
    if input == "load":
        assert_allclose(J["ie"], 1.0 / c.ki, rtol=1e-4)


def test_a_graded_grid_resolves_a_stiff_loop_as_the_method_of_steps_does() -> None:
    """The set point's derivative kick (Tf = L/21) on eight delays at L/64, the rest at L/4:
    the criteria as the method of steps gives them, where L/4 throughout is 10 % off."""
    plant, c = STIFF
    g = sim.Grid(plant.delay / 4, 4 * 96, 4, 32, 16)
    e_at, exact = method_of_steps(plant, c, "setpoint", g.horizon)
    r = sim.response_on(plant, c, "setpoint", g)
    keep = breakpoint_free(r, plant.delay)
    reference = np.array([e_at(t) for t in r.t[keep]])
    assert_allclose(r.e[keep], reference, atol=1e-5 * float(np.max(np.abs(reference))))
    J = sim.objectives(r.t, r.e, r.de)
    uniform = sim.response(plant, c, "setpoint", g.horizon, g.step)
    coarse = sim.objectives(uniform.t, uniform.e, uniform.de)
    for k in ("iae", "ise", "itae"):
        assert_allclose(J[k], exact[k], rtol=1e-5)
        assert abs(coarse[k] / exact[k] - 1) > 1e-2


@pytest.mark.parametrize("input", INPUTS)
def test_the_grid_of_a_stiff_loop_refines_its_first_delays(input: str) -> None:
    """Uniform steps fine enough for the kick would be 2^17 over the horizon; the graded
    grid takes a few percent of that, and its criteria are those of that fine grid."""
    plant, c = STIFF
    g = sim.grid(plant, c, input, 25.0)
    step = plant.delay / 128
    assert g.count < 0.1 * g.horizon / step
    if input == "setpoint":
        assert g.head and g.refine > 1
    r = sim.response_on(plant, c, input, g)
    J = sim.objectives(r.t, r.e, r.de)
    fine = sim.response(plant, c, input, g.horizon, step)
    reference = sim.objectives(fine.t, fine.e, fine.de)
    for k in ("iae", "ise", "itae"):
        assert_allclose(J[k], reference[k], rtol=1e-4)


def test_fourth_order_in_the_step() -> None:
    plant, c = DELAYED["e^-s/(s+1)^2"]
    values = []
    for m in (4, 8, 16, 32):
        r = sim.response(plant, c, "setpoint", 30.0, plant.delay / m)
        values.append(sim.objectives(r.t, r.e, r.de))
    for k in sim.OBJECTIVES:
        d = np.abs(np.diff([v[k] for v in values]))
        assert np.all((d[1:] / d[:-1] > 1 / 24) & (d[1:] / d[:-1] < 1 / 10)), (k, d)


def test_a_direct_feedthrough_with_a_delay_carries_the_jumps() -> None:
    """(s + 2)/(s + 1)·e^{-s/2}: P(∞) = 1 passes the load's step, and each jump of u one delay
    later, straight to e."""
    plant, c = Plant((1.0, 2.0), (1.0, 1.0), 0.5), Controller(kp=0.4, ki=0.8)
    horizon = 3.0
    e_at, exact = method_of_steps(plant, c, "load", horizon)
    r = sim.response(plant, c, "load", horizon, plant.delay / 16)
    at = np.flatnonzero(np.diff(r.t) == 0)  # the breakpoints, each twice
    assert_allclose(r.t[at], plant.delay * np.arange(1, len(at) + 1))
    # at L, e jumps by -P(∞)·1 (the load); u with it by kp times that, and at 2L e by
    # -P(∞) times the jump of u: each delay multiplies the jump by -kp·P(∞)
    feedthrough = plant.num[0] / plant.den[0]
    jumps = -feedthrough * (-c.kp * feedthrough) ** np.arange(len(at))
    assert len(at) == 5
    assert_allclose(r.e[at + 1] - r.e[at], jumps, atol=1e-12)
    keep = breakpoint_free(r, plant.delay)
    assert_allclose(r.e[keep], [e_at(t) for t in r.t[keep]], atol=1e-7)
    J = sim.objectives(r.t, r.e, r.de)
    for k in sim.OBJECTIVES:
        assert_allclose(J[k], exact[k], rtol=1e-6)


# ---------------------------------------------------------------------------------------
# the CasADi function: the numeric values, finite differences


STRUCTURES = [
    ("e^-s/(s+1)", DELAYED["e^-s/(s+1)"][0], Controller(kp=0.5, ki=0.5), sim.Grid(0.125, 192, 8)),
    ("e^-s/(s-1) PID", *DELAYED["e^-s/(s-1)"], sim.Grid(1 / 16, 640, 16)),
    ("e^-s/s PD", DELAYED["e^-s/s"][0], Controller(kp=0.5, kd=0.2, Tf=0.1), sim.Grid(0.1, 300, 10)),
    ("e^-s/(s+1) P", DELAYED["e^-s/(s+1)"][0], Controller(kp=0.7), sim.Grid(0.25, 64, 4)),
    (
        "(s+2)/(s+1)e^-s/2",
        Plant((1.0, 2.0), (1.0, 1.0), 0.5),
        Controller(0.4, 0.8),
        sim.Grid(1 / 32, 384, 16),
    ),
    ("1/(s+1)^4 PID", *RATIONAL["1/(s+1)^4 PID"], sim.Grid(0.05, 600, 0)),
    ("(s+2)/(s+1) PID", *RATIONAL["(s+2)/(s+1) PID"], sim.Grid(0.05, 300, 0)),
    ("stiff PID, graded", *STIFF, sim.Grid(0.021 / 4, 1024, 4, 64, 8)),
    # a refined delay of 768 steps, unrolled in parts of 384 (simulation.CHUNK_PART)
    ("stiff PID, graded, a long refined delay", *STIFF, sim.Grid(0.021 / 16, 1536, 16, 64, 48)),
    ("e^-s/(s+1)^2 PID, graded", *DELAYED["e^-s/(s+1)^2"], sim.Grid(1 / 8, 240, 8, 16, 4)),
    (
        "(s+2)/(s+1)e^-s/2, graded",
        Plant((1.0, 2.0), (1.0, 1.0), 0.5),
        Controller(0.4, 0.8),
        sim.Grid(1 / 32, 384, 16, 32, 2),
    ),
]


@pytest.mark.parametrize("input", INPUTS)
@pytest.mark.parametrize(("name", "plant", "c", "g"), STRUCTURES, ids=[s[0] for s in STRUCTURES])
def test_the_casadi_function_is_the_numeric_simulation(
    name: str, plant: Plant, c: Controller, g: sim.Grid, input: str
) -> None:
    r = sim.response_on(plant, c, input, g)
    J = sim.objectives(r.t, r.e, r.de)
    tail = float(np.max(np.abs(r.e[r.t >= 0.9 * g.horizon])))
    scale = float(np.max(np.abs(r.e)))
    form = sim.form_of(c)
    for objective in sim.OBJECTIVES:
        f = sim.objective_function(sim.Structure.of(plant, form, input, objective, g))
        out = f(**sim.arguments(plant, c, form, g))
        assert_allclose(float(out["value"]), J[objective], rtol=1e-9, atol=1e-13)
        # (small values near the end: to a rounding error of the response's size)
        assert_allclose(float(out["e_final"]), abs(r.e[-1]), rtol=1e-9, atol=1e-11 * scale)
        assert_allclose(float(out["e_tail"]), tail, rtol=1e-9, atol=1e-11 * scale)


@pytest.mark.parametrize("objective", sim.OBJECTIVES)
@pytest.mark.parametrize("index", [1, 5], ids=["delay PID", "rational PID"])
def test_the_gradient_is_a_finite_difference_of_the_simulation(index: int, objective: str) -> None:
    _, plant, c, g = STRUCTURES[index]
    input = "load"
    form = sim.form_of(c)
    f = sim.objective_function(sim.Structure.of(plant, form, input, objective, g))
    x = ca.MX.sym("x", len(sim.GAINS[form]))
    data = sim.arguments(plant, c, form, g)
    value = f(x, data["num"], data["den"], data["step"])[0]
    gradient = np.array(ca.Function("g", [x], [ca.gradient(value, x)])(data["gains"])).ravel()

    def simulated(gains: np.ndarray) -> float:
        controller = Controller(**dict(zip(sim.GAINS[form], gains, strict=True)))
        r = sim.response(plant, controller, input, g.horizon, g.step)
        return sim.objectives(r.t, r.e, r.de)[objective]

    for i, gain in enumerate(data["gains"]):
        step = np.zeros_like(data["gains"])
        step[i] = 1e-5 * gain
        fd = (simulated(data["gains"] + step) - simulated(data["gains"] - step)) / (2 * step[i])
        assert_allclose(
            gradient[i], fd, rtol=1e-5, atol=1e-7 * abs(simulated(data["gains"])) / gain
        )


def test_the_iae_stays_smooth_when_a_crossing_passes_a_sample() -> None:
    """Along kp, a sign change of e moves across a sample: there the IAE's gradient keeps
    its value (C¹), where a trapezoid of |e| would jump by 2h·|∂e/∂kp|."""
    plant, ki, g = foptd(1.0, 1.0), 0.5, sim.Grid(0.125, 192, 8)

    def samples(kp: float) -> np.ndarray:
        r = sim.response(plant, Controller(kp=kp, ki=ki), "load", g.horizon, g.step)
        return r.e[breakpoint_free(r, plant.delay)]

    lo, hi = 0.5, 0.6
    k = int(np.flatnonzero(np.sign(samples(lo)) != np.sign(samples(hi)))[0])
    for _ in range(50):  # where e at that sample is 0
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if np.sign(samples(mid)[k]) == np.sign(samples(lo)[k]) else (lo, mid)
    f = sim.objective_function(sim.Structure.of(plant, "pi", "load", "iae", g))
    x = ca.MX.sym("x", 2)
    data = sim.arguments(plant, Controller(kp=lo, ki=ki), "pi", g)
    value = f(x, data["num"], data["den"], data["step"])[0]
    gradient = ca.Function("g", [x], [ca.gradient(value, x)])
    before, after = (float(gradient([kp, ki])[0]) for kp in (lo - 1e-6, hi + 1e-6))
    slope = (samples(hi + 1e-6)[k] - samples(lo - 1e-6)[k]) / (hi - lo + 2e-6)  # ∂e/∂kp there
    assert abs(after - before) < 1e-3 * 2 * g.step * abs(slope)


def test_a_structure_is_built_once() -> None:
    _, plant, c, g = STRUCTURES[0]
    key = sim.Structure.of(plant, "pi", "load", "iae", g)
    assert sim.objective_function(key) is sim.objective_function(
        sim.Structure(1, "pi", "load", "iae", 192, 8)
    )
    # another plant of the same order and delay steps: the same function, other data
    other = Plant((2.0,), (3.0, 1.0), 0.5)
    data = sim.arguments(other, c, "pi", sim.Grid(0.5 / 8, 192, 8))
    r = sim.response(other, c, "load", 192 * 0.5 / 8, 0.5 / 8)
    assert_allclose(
        float(sim.objective_function(key)(**data)["value"]),
        sim.objectives(r.t, r.e, r.de)["iae"],
        rtol=1e-9,
    )


# ---------------------------------------------------------------------------------------
# the grid, and what is refused


@pytest.mark.parametrize("name", ["e^-s/(0.1s+1)", "e^-s/(10s+1)", "e^-s/s"])
def test_the_grid_fits_the_delay_and_the_response(name: str, references: dict[Any, Any]) -> None:
    plant, c = DELAYED[name]
    g, e_at, _ = references[name, "load"]
    assert g.steps % g.delay_steps == 0
    assert g.step * g.delay_steps == pytest.approx(plant.delay, rel=1e-12)
    peak = max(abs(e_at(t)) for t in np.linspace(0, g.horizon, 400))
    assert max(abs(e_at(t)) for t in np.linspace(0.9 * g.horizon, g.horizon, 50)) < 1e-5 * peak
    own = sim.grid(plant, c, "load", horizon=7.5)  # the caller's, up to whole delays
    assert own.horizon == pytest.approx(8.0)


def test_unstable_loops_are_refused_by_the_grid() -> None:
    with pytest.raises(ValueError, match="unstable"):
        sim.grid(foptd(1.0, 1.0), Controller(kp=3.0, ki=0.5), "load")  # beyond the ultimate gain
    with pytest.raises(ValueError, match="unstable"):
        sim.grid(RATIONAL["1/(s+1)^4 PI"][0], Controller(kp=8.0, ki=1.0), "setpoint")


def test_what_is_refused() -> None:
    plant = foptd(1.0, 1.0)
    with pytest.raises(ValueError, match="Tf"):
        sim.response(plant, Controller(kp=1.0, ki=0.5, kd=0.3), "load", 10.0, 0.1)
    with pytest.raises(ValueError, match="whole number of steps"):
        sim.response(plant, Controller(kp=1.0), "load", 10.0, 0.3)
    with pytest.raises(ValueError, match="algebraic loop"):  # 1 + C(∞)·P(∞) = 1 + (-1)·1
        sim.response(Plant((1.0, 2.0), (1.0, 1.0)), Controller(kp=-1.0), "load", 10.0, 0.1)
    with pytest.raises(ValueError, match="whole number of delays"):
        sim.objective_function(sim.Structure(1, "pi", "load", "iae", 100, 8))
